"""PS-AIRL on real tracked swarms: tracks -> demonstrations -> PS-AIRL / BC / fitted Vicsek / random
-> rollouts in the data's arena -> distributional comparison with the held-out data, over seeds.

    run_tracks(data_path, out, job, options=TracksOptions(...)) -> results dict (also out/results.json,
    out/summary.md, PNGs)

Stages (all in the data's units: body lengths, or pixels without a body length, and seconds):
1. load_tracks + clean_tracks (gaps of <= `max_gap` frames filled, individuals tracked in fewer than
   `min_tracked` of the frames dropped, every `subsample`-th frame kept, so dt = subsample / fps);
   split in time, the last `holdout` (30 %) held out. Missing detections stay: see tracks.data.
2. Each part -> per-individual unicycle frames (x, y, phi, v, omega) and transitions, valid where
   the individual is tracked at t and t + 1 and at least `skip_first` (2) frames into its run of
   detections (tracks.part_kinematics).
3. Action box from the training part: v_max = the `speed_percentile` (99th) percentile of the valid
   speeds, omega_max = the `omega_percentile` (99th) percentile of |omega|; actions are clipped to it.
4. Arena (envs/arena.py): the convex hull of setup_points['border'], else the bounding box + 5 % of
   every position. The training part is cut into episodes of `episode_steps` steps (windows spread
   evenly over it); their invalid transitions are masked (Demonstrations.mask), so the
   discriminator, the BC warm start and BC never see them. Meta: scenario "arena", source "tracks".
5. For each of `seeds` seeds (job.seed, job.seed + 1, ...): PS-AIRL (defaults.default_airl_config
   with TRACKS_AIRL_DEFAULTS, then the job's overrides; budget `job.budget` agent-steps, default
   DEFAULT_ITERATIONS iterations), BC (bc.clone_demos with defaults.BC_TRACKS), a Vicsek-style
   rule fitted to the training part (fit_vicsek) and random actions, each rolled out for
   `eval_steps` steps from held-out start frames (job.eval_seeds x job.eval_episodes episodes).
6. Scores per seed: speed, turning rate, nearest-neighbour distance, polarisation and milling of the
   rollouts against the held-out data (tracks.stats.masked_statistics: only what was observed) by
   1-D Wasserstein distance, each divided by the random policy's (random = 1, lower is better),
   averaged per method; and the turning-side accuracy over `turn_horizon` seconds (tracks.turning).
   results.json holds the mean and std over seeds of each, and the verdict (tracks.report).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax import demos as demos_io
from psairl_jax import normalizer, swarm_stats
from psairl_jax.bc import clone_demos
from psairl_jax.defaults import (  # noqa: F401  (TRACKS_AIRL_DEFAULTS re-exported: the job's settings)
    BC_TRACKS,
    TRACKS_AIRL_DEFAULTS,
    TRACKS_ITERATIONS,
    default_airl_config,
)
from psairl_jax.engine.config import with_budget
from psairl_jax.engine.loop import ResumeError
from psairl_jax.engine.program import TrainConfig, Trainer, expert_from_demos
from psairl_jax.engine.runs import fit
from psairl_jax.envs.arena import Arena, ArenaParams
from psairl_jax.evaluate import expert_act, random_act
from psairl_jax.io import atomic_write, write_json
from psairl_jax.tracks import TracksError, segment_frames  # noqa: F401  (re-exported)
from psairl_jax.tracks.data import (  # noqa: F401  (re-exported: the job's data side)
    TracksData,
    build_arena,
    episode_windows,
    park_absent,
    prepare_tracks,
    track_positions,
    tracks_demos,
)
from psairl_jax.tracks.options import TracksOptions
from psairl_jax.tracks.report import METHOD_LABELS, STAT_LABELS, build_results, summary_markdown
from psairl_jax.tracks.report import write_plots as _plots
from psairl_jax.tracks.stats import pooled_statistics
from psairl_jax.tracks.turning import make_turn_scorer
from psairl_jax.tracks.zones import learned_reward_zones

__all__ = ["METHOD_LABELS", "METRIC", "STAT_LABELS", "TracksOptions", "run_tracks", "summary_markdown"]

METRIC = "mean_normalised_wasserstein"
# the tracks job's PS-AIRL settings and budget in iterations (defaults.TRACKS_AIRL_DEFAULTS,
# defaults.TRACKS_ITERATIONS: what measured them is written there)
DEFAULT_ITERATIONS = TRACKS_ITERATIONS


# --------------------------------------------------------------------------------------------------
# Learners in the arena
# --------------------------------------------------------------------------------------------------


def airl_config_for(job, n_agents: int, n_neighbours: int) -> TrainConfig:
    """defaults.default_airl_config for the arena, then TRACKS_AIRL_DEFAULTS, then job.airl_overrides;
    the budget is job.budget agent-steps when given, else n_iterations from the overrides, else
    DEFAULT_ITERATIONS."""
    from psairl_jax.config import apply_overrides

    overrides = {**TRACKS_AIRL_DEFAULTS, **dict(job.airl_overrides)}
    cfg = apply_overrides(default_airl_config("arena", n_agents, n_neighbours, 1), overrides)
    if job.budget is not None:
        return with_budget(cfg, job.budget)
    return dataclasses.replace(cfg, n_iterations=int(overrides.get("n_iterations", DEFAULT_ITERATIONS)))


def rollout_positions(env: Arena, params: ArenaParams, act, key, starts, n_steps: int) -> jax.Array:
    """Positions [E, n_steps + 1, N, 2] of rollouts of act(key, obs, state) from the start frames
    params.starts[starts] (starts [E] int)."""

    def one(i, k):
        state = env.state_from_array(params.starts[i])
        obs = env.observe(state, params)

        def body(carry, k_t):
            obs, state = carry
            k_act, k_step = jax.random.split(k_t)
            obs, state, _, _ = env.step_env(k_step, state, act(k_act, obs, state), params)
            return (obs, state), state.pos

        _, pos = jax.lax.scan(body, (obs, state), jax.random.split(k, n_steps))
        return jnp.concatenate([state.pos[None], pos], axis=0)

    starts = jnp.asarray(starts, jnp.int32)
    return jax.vmap(one)(starts, jax.random.split(key, starts.shape[0]))


@functools.partial(jax.jit, static_argnames=("env", "rule", "n_steps"))
def rule_rollouts(env: Arena, params: ArenaParams, key, starts, *, rule: str, n_steps: int) -> jax.Array:
    """rollout_positions of the arena's Vicsek rule ("vicsek") or of random actions ("random"); jitted
    with traced params, so every seed and grid point reuses one program."""
    act = expert_act(env, params) if rule == "vicsek" else random_act(env, params)
    return rollout_positions(env, params, act, key, starts, n_steps)


@functools.partial(jax.jit, static_argnames=("env", "n_steps"))
def _grid_rollouts(env: Arena, params: ArenaParams, cols, key, starts, *, n_steps: int) -> jax.Array:
    def run(r, eta, rate, wall):
        p = params.replace(align_radius=r, noise=eta, align_rate=rate, wall_range=wall)
        return rollout_positions(env, p, expert_act(env, p), key, starts, n_steps)

    return jax.vmap(run)(*cols)


def random_starts(key, params: ArenaParams, n: int) -> jax.Array:
    """[n] start-frame indices drawn uniformly from params.starts."""
    return jax.random.randint(key, (n,), 0, params.starts.shape[0])


def statistics(trajectories, dt: float) -> dict[str, np.ndarray]:
    """Pooled swarm statistics of a list of trajectories [T, N, 2] (tracks.stats.pooled_statistics)."""
    return pooled_statistics(trajectories, dt)


def compare_statistics(real: dict, sims: dict) -> tuple[dict, dict, dict, list]:
    """swarm_stats.compare on the statistics every sample has values for (others are listed as dropped)."""
    usable = [k for k in real if real[k].size and all(s[k].size for s in sims.values())]
    dropped = [k for k in real if k not in usable]
    if not usable:
        raise TracksError("No swarm statistic could be computed for both the data and every method.")
    d, n, m = swarm_stats.compare({k: real[k] for k in usable}, {a: {k: s[k] for k in usable} for a, s in sims.items()})
    return d, n, m, dropped


def fit_vicsek(
    env: Arena,
    params: ArenaParams,
    train_stats: dict,
    dt: float,
    median_nn: float,
    key,
    options: TracksOptions,
    n_steps: int,
) -> dict:
    """Fit the Vicsek baseline by a grid search on the training part (no held-out data is used).

    Speed: the median training speed (params.expert_speed). Grid: radius (options.
    vicsek_radius_factors x the median nearest-neighbour distance; inf = everyone) x noise x
    align_rate x wall_range (options.vicsek_wall_factors x the median nearest-neighbour distance;
    0 = no wall avoidance). Each grid point is rolled out from the same training start frames with
    the same keys and scored like the evaluation: the mean over statistics of
    W1(Vicsek, training data) / W1(random, training data). All grid points run as one vmapped
    program. Returns {"align_radius", "noise", "align_rate", "wall_range", "expert_speed", "score",
    "median_nn_distance", "grid"}.
    """
    big = 10.0 * float(params.world_size)  # larger than the arena: everyone aligns with everyone
    grid = [
        (big if math.isinf(f) else f * median_nn, float(eta), float(rate), float(wf) * median_nn)
        for f in options.vicsek_radius_factors
        for eta in options.vicsek_noises
        for rate in options.vicsek_align_rates
        for wf in options.vicsek_wall_factors
    ]
    cols = [jnp.array([g[i] for g in grid], jnp.float32) for i in range(4)]
    k_s, k_v, k_r = jax.random.split(key, 3)
    starts = random_starts(k_s, params, options.vicsek_fit_episodes)
    pos = np.asarray(_grid_rollouts(env, params, cols, k_v, starts, n_steps=n_steps), np.float64)  # [G, E, T+1, N, 2]
    rand = rule_rollouts(env, params, k_r, starts, rule="random", n_steps=n_steps)
    sims = {"random": statistics(list(np.asarray(rand, np.float64)), dt)}
    for i in range(len(grid)):
        sims[str(i)] = statistics(list(pos[i]), dt)
    _, _, mean, _ = compare_statistics(train_stats, sims)
    scores = [mean[str(i)] for i in range(len(grid))]
    best = int(np.nanargmin(scores))
    names = ("align_radius", "noise", "align_rate", "wall_range")
    return {
        **dict(zip(names, grid[best], strict=True)),
        "expert_speed": float(params.expert_speed),
        "score": float(scores[best]),
        "median_nn_distance": float(median_nn),
        "grid": [dict(zip(names, g, strict=True), score=float(sc)) for g, sc in zip(grid, scores, strict=True)],
    }


# --------------------------------------------------------------------------------------------------
# The job
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Job:
    """What every seed shares: data, arena, demonstrations, compiled evaluations."""

    job: object
    options: TracksOptions
    out: str
    data: TracksData
    env: Arena
    params: ArenaParams
    test_params: ArenaParams
    demos: demos_io.Demonstrations
    cfg: TrainConfig
    real_stats: dict
    train_stats: dict
    turn_pairs: object
    policy_rollout: object  # (policy params, normaliser state, key, starts) -> positions
    turning: object  # tracks.turning.TurnScorer at --turn-horizon and options.field_horizons
    log_std: object  # policy params -> the policy's log std [2] (a state-independent Gaussian)


def _shared(data_path, out, job, options: TracksOptions) -> _Job:
    data = prepare_tracks(data_path, options)
    env, params, test_params = build_arena(data, job.neighbours, options.episode_steps)
    demos = tracks_demos(
        data,
        env,
        params,
        episode_steps=options.episode_steps,
        seed=job.seed,
        max_episodes=job.demos,
        mirror=options.mirror,
    )
    cfg = airl_config_for(job, data.n_agents, job.neighbours)
    dt = data.clean.dt
    replay = park_absent(data.test.frames, data.test.present, test_params)
    pol = Trainer(cfg, env, params)
    horizons = sorted({options.turn_horizon, *options.field_horizons})
    turning = make_turn_scorer(
        env, test_params, data.test, replay, dt, horizons, options.turn_pairs, lambda p, n: pol.act_fn(p, n, True)
    )
    pairs = turning.pairs[options.turn_horizon]
    log_std = jax.jit(lambda p: pol.policy_apply(p["policy"], jnp.zeros((1, env.obs_size)))[1][0])
    eval_steps = options.eval_steps or options.episode_steps
    policy_rollout = jax.jit(
        lambda p, nrm, k, s: rollout_positions(
            env, test_params, pol.act_fn(p, nrm, job.eval_deterministic), k, s, eval_steps
        )
    )
    return _Job(
        job,
        options,
        out,
        data,
        env,
        params,
        test_params,
        demos,
        cfg,
        statistics([track_positions(data.test)], dt),
        statistics([track_positions(data.train)], dt),
        pairs,
        policy_rollout,
        turning,
        log_std,
    )


def _seed_run(s: _Job, seed: int, *, resume: bool, progress: bool, log) -> tuple:
    """Train, fit and roll out every method with one seed: (per-seed results, first rollouts, statistics,
    (trainer, runner) of PS-AIRL or None, the Vicsek grid)."""
    job, options, env, dt = s.job, s.options, s.env, s.data.clean.dt
    key = jax.random.key(seed)
    _, k_airl, k_bc, k_vic, k_eval, _ = jax.random.split(key, 6)
    timings: dict[str, float] = {}
    policies: dict = {}  # name -> (policy params, observation normaliser state), one compiled rollout for all
    extra: dict = {}
    reward = None
    where = os.path.join(s.out, "ps_airl", f"seed{seed}")
    if "ps-airl" in job.algos:
        t = time.perf_counter()
        trainer = Trainer(s.cfg, env, s.params)
        log(f"[ps-airl seed {seed}] {s.cfg.n_iterations} iterations of {s.cfg.agent_steps_per_iteration} agent-steps")
        runner, _, tm = fit(
            trainer,
            k_airl,
            None,
            expert_from_demos(s.demos, s.params),
            ckpt_dir=os.path.join(where, "ckpt"),
            resume=resume,
            log_path=os.path.join(where, "metrics.jsonl"),
            progress=progress,
            desc=f"ps-airl seed {seed}",
            checkpoint_every=job.checkpoint_every,
        )
        timings["ps_airl_train"] = time.perf_counter() - t
        timings["ps_airl_compile"] = tm["compile_s"]
        extra["ps_airl_agent_steps_per_s"] = tm["agent_steps_per_s"]
        policies["ps_airl"] = ({"policy": runner.params["policy"]}, runner.norm)
        reward = (trainer, runner)
    if "bc" in job.algos:
        t = time.perf_counter()
        log(f"[bc seed {seed}] behavioural cloning")
        bc_params, extra["bc_fit"] = clone_demos(
            k_bc, s.demos, s.params, hidden=s.cfg.ppo.hidden, settings=BC_TRACKS, by_episode=False, clip_actions=True
        )
        # BC learns on raw observations: the untouched normaliser state (mean 0, std 1) is the identity
        policies["bc"] = ({"policy": bc_params}, normalizer.init(env.obs_size) if s.cfg.ppo.normalize_obs else None)
        timings["bc"] = time.perf_counter() - t

    t = time.perf_counter()
    median_nn = float(np.median(s.train_stats["nn_distance"])) if s.train_stats["nn_distance"].size else 1.0
    vicsek = fit_vicsek(env, s.params, s.train_stats, dt, median_nn, k_vic, options, options.episode_steps)
    vic_params = s.test_params.replace(**{k: vicsek[k] for k in ("align_radius", "noise", "align_rate", "wall_range")})
    grid = vicsek.pop("grid")
    timings["vicsek_fit"] = time.perf_counter() - t

    t = time.perf_counter()
    n_eval = job.eval_seeds * job.eval_episodes
    eval_steps = options.eval_steps or options.episode_steps
    k_starts, k_roll = jax.random.split(k_eval)
    # episode 0 starts at the first held-out start frame (plotted); the others at random ones (scored)
    starts = jnp.concatenate([jnp.zeros((1,), jnp.int32), random_starts(k_starts, s.test_params, n_eval)])
    runs = {name: (lambda pn=pn: s.policy_rollout(*pn, k_roll, starts)) for name, pn in policies.items()}
    for name, p in (("vicsek", vic_params), ("random", s.test_params)):
        runs[name] = lambda p=p, name=name: rule_rollouts(env, p, k_roll, starts, rule=name, n_steps=eval_steps)
    first, stats = {}, {}
    for name, run in runs.items():
        pos = np.asarray(run(), np.float64)
        first[name] = pos[0]
        stats[name] = statistics(list(pos[1:]), dt)
    distances, normalised, mean_norm, dropped = compare_statistics(s.real_stats, stats)
    timings["evaluate"] = time.perf_counter() - t

    t = time.perf_counter()
    tz = s.turning
    turns = {name: {h: tz.policy[h](*pn) for h in tz.pairs} for name, pn in policies.items()}
    # the rule's own choice, without its noise
    turns["vicsek"] = {h: tz.rule[h](vic_params.replace(noise=0.0)) for h in tz.pairs}
    # Gaussian policies: AUC from P(turn left); omega's std of one step's turn = omega_max e^log_std dt
    stds = {m: float(s.test_params.omega_max * np.exp(s.log_std(pn[0])[1]) * dt) for m, pn in policies.items()}
    scores = tz.scores(turns, stds)
    side = {name: sc[f"{options.turn_horizon:g}"]["accuracy"] for name, sc in scores.items()}
    timings["turning_side"] = time.perf_counter() - t
    result = {
        "seed": seed,
        "distances": distances,
        "normalised_distances": normalised,
        "mean_normalised_distance": mean_norm,
        "dropped_statistics": dropped,
        "turning_side_accuracy": side,
        "turning_side_scores": scores,  # {method: {horizon s: accuracy, majority, gain, auc}}
        "vicsek_fit": vicsek,
        **extra,
        "timings_s": timings,
    }
    return result, first, stats, reward, grid


def _check_resume(out: str, job, options: TracksOptions) -> None:
    """--resume must continue the same tracks settings (the job's own are checked by the command)."""
    try:
        with open(os.path.join(out, "config.json"), encoding="utf-8") as f:
            saved = json.load(f).get("tracks")
    except (OSError, ValueError, AttributeError):
        return  # nothing (readable) written yet: the run starts from scratch
    now = json.loads(json.dumps(options.to_dict()))
    if isinstance(saved, dict):  # a setting added since the run was started has its default there
        saved = {**json.loads(json.dumps(TracksOptions().to_dict())), **saved}
    if saved is not None and saved != now:
        differ = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        raise ResumeError(
            f"cannot resume {out} with different tracks settings ({', '.join(differ[:4])}); "
            "rerun with the original flags, or use --force to start over"
        )


@contextlib.contextmanager
def _seeds_share_compilations(n_seeds: int):
    """Every seed compiles the same programs (only the keys differ), so through the persistent
    compilation cache (`compile_cache`, which `run` has on unless --no-compile-cache) seeds 2..K load
    PS-AIRL's instead of compiling it again (measured: 28 s -> 5 s for 8 fish). A caller that has no
    cache yet gets the shared one; one that turned it off compiles every seed."""
    if n_seeds >= 2:
        from psairl_jax import compile_cache

        compile_cache.ensure()
    yield


def run_tracks(
    data_path,
    out: str,
    job,
    *,
    resume: bool = False,
    progress: bool = True,
    log=print,
    options: TracksOptions | None = None,
) -> dict:
    """The whole tracks job into directory `out`; returns the results dict (also out/results.json).

    job: pipeline.JobConfig (neighbours, seed = the first seed, algos, budget, demos = most episodes
    used, eval_seeds x eval_episodes = rollouts per method and seed, eval_deterministic,
    airl_overrides, checkpoint_every); job.scenario and job.agents are ignored (N comes from the
    data). Raises TracksError for a bad or unusable data file, before anything is written.
    """
    options = options or TracksOptions()
    if resume:
        _check_resume(out, job, options)
    t0 = time.perf_counter()
    s = _shared(data_path, out, job, options)
    data, demos, cfg = s.data, s.demos, s.cfg
    timings: dict[str, float] = {"data": time.perf_counter() - t0}
    os.makedirs(out, exist_ok=True)
    demos_io.save_demos(os.path.join(out, "demos.npz"), demos)
    write_json(
        os.path.join(out, "config.json"), {"job": job.to_dict(), "tracks": options.to_dict(), "ps_airl": cfg.to_dict()}
    )
    seeds = [(job.seed + i) % 2**32 for i in range(options.seeds)]
    log(
        f"[tracks] {data.n_agents} individuals, {demos.n_episodes} demonstration episodes of {demos.n_steps} steps "
        f"(dt = {data.clean.dt:.4g} s, {1 - demos.mask.mean():.1%} of the transitions masked), arena from "
        f"{data.arena_source}; {len(seeds)} seed(s)"
    )
    per_seed, pooled, zones = [], {}, None
    with _seeds_share_compilations(len(seeds)):
        for i, seed in enumerate(seeds):
            t = time.perf_counter()
            result, first, stats, reward, grid = _seed_run(s, seed, resume=resume, progress=progress, log=log)
            per_seed.append(result)
            for m, st in stats.items():
                for k, v in st.items():
                    pooled.setdefault(m, {}).setdefault(k, []).append(v)
            if i == 0:
                write_json(os.path.join(out, "vicsek_grid.json"), grid)
                tp = time.perf_counter()
                _plots(
                    out,
                    data,
                    s.env,
                    s.test_params,
                    {m: first[m] for m in METHOD_LABELS if m in first},
                    stats,
                    s.real_stats,
                    reward,
                    jax.random.split(jax.random.key(seed), 6)[5],
                )
                timings["plots"] = time.perf_counter() - tp
                if reward is not None:  # the learned reward read as zones (tracks.zones), first seed
                    trainer, runner = reward
                    zones = learned_reward_zones(
                        s.env,
                        s.test_params,
                        functools.partial(trainer.reward_g, runner.disc_params),
                        os.path.join(out, "reward_zones.png"),
                        "body lengths" if data.clean.units == "body_length" else "pixels",
                    )
            timings[f"seed_{seed}"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    results = build_results(s, data_path, seeds, per_seed, pooled, timings, METRIC)
    if zones is not None:
        results["reward_zones"] = zones
    atomic_write(os.path.join(out, "summary.md"), summary_markdown(results))
    write_json(os.path.join(out, "results.json"), results)
    return results
