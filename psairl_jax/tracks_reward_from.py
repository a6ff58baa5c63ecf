"""`python -m psairl_jax.run --scenario tracks --reward-from TRACKS_RUN --agents M`: PS-PPO from
scratch on the fish's learned reward, in the recording's arena, at another group size.

The source is a finished tracks run (`--scenario tracks`): its config.json (the tracks settings,
the job, the PS-AIRL config), demos.npz, the PS-AIRL model of its first seed (ps_airl/seed<S>/ckpt)
and results.json (the fitted Vicsek rule of that seed). The recording is read again, with the run's
own settings, from the path results.json names (or `--data FILE` when it has moved): the arena,
its start frames and the held-out part come from it.

The reward is the source's g scaled by 1 / std of g over its demonstrations (reward_from.REWARD
says why g and not f). PS-PPO keeps the source's PPO settings (those PS-AIRL trained its policy
with) and, by default, its budget in agent-steps.

Start frames for M agents (`group_starts`): M = the recording's N uses the recorded frames as they
are; another M draws each frame's agents without replacement from the individuals of ceil(M / N)
recorded frames spread evenly over the part (real positions, headings, speeds and turning rates,
but no recorded group structure).

Scored, from the held-out start frames (resampled the same way at another M), beside the fitted
Vicsek rule, random actions and the source's PS-AIRL policy run at M (a shared policy runs at any
N): the swarm statistics of the tracks job (tracks.stats); at the recording's N also their 1-D
Wasserstein distances to the held-out recording, divided by random's (random = 1, lower is better).
At another N there is no recording of that group to compare with, so results.json gives the
statistics' means beside the recording's (at its own N) and no distance. `learned_reward` gives
g's view of every method's rollouts against the demonstrations (exploit.spread): a policy far
above the demonstrations on g while its statistics are far from the recording's is exploiting g.
Axes: F start frames, N recorded individuals, M agents here.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.errors import UsageError
from psairl_jax.swarm_stats import STATISTICS

CHECK_EPISODES = 4  # rollouts per method for g's view of it


class TracksSource(NamedTuple):
    """A finished tracks run: directory, tracks settings (dict), job dict, PS-AIRL TrainConfig,
    the first seed, the recording's path, the first seed's fitted Vicsek rule and the data's info."""

    path: str
    options: dict
    job: dict
    config: object
    seed: int
    data_path: str
    vicsek_fit: dict
    data_info: dict  # results.json's data_info (v_max, omega_max, ...): the rebuilt arena is checked against it


def _refuse(path: str, why: str):
    raise UsageError(f"--reward-from {path} {why}")


def is_tracks_run(path: str) -> bool:
    """Whether `path` holds a tracks run's config.json (one with a "tracks" part)."""
    try:
        with open(os.path.join(path, "config.json"), encoding="utf-8") as f:
            return "tracks" in json.load(f)
    except (OSError, ValueError, TypeError):
        return False


def read_tracks_source(path: str, neighbours: int | None, data: str | None = None) -> TracksSource:
    """The tracks run in `path`, checked: UsageError (one sentence) for a directory that holds no
    finished tracks PS-AIRL run, another K than --neighbours, or a recording that cannot be found."""
    from psairl_jax.train import TrainConfig

    try:
        with open(os.path.join(path, "config.json"), encoding="utf-8") as f:
            saved = json.load(f)
        with open(os.path.join(path, "results.json"), encoding="utf-8") as f:
            results = json.load(f)
    except (OSError, ValueError):
        _refuse(path, "holds no finished tracks run (config.json and results.json)")
    if not all(isinstance(saved.get(k), dict) for k in ("tracks", "job", "ps_airl")):
        _refuse(path, "holds a config.json without the tracks run's tracks, job and ps_airl parts")
    try:
        cfg = TrainConfig.from_dict(saved["ps_airl"])
        cfg.validate()
    except (TypeError, ValueError, KeyError) as e:
        _refuse(path, f"holds an unreadable PS-AIRL config ({' '.join(str(e).split())})")
    if cfg.airl is None or "ps-airl" not in saved["job"].get("algos", []):
        _refuse(path, "holds a tracks run without PS-AIRL, so no learned reward")
    if neighbours is not None and neighbours != cfg.n_neighbours:
        _refuse(
            path,
            f"holds a reward over observations of K = {cfg.n_neighbours} neighbours, so --neighbours "
            f"{neighbours} would not fit it",
        )
    try:
        seed = int(results["seeds"][0])
        fit = results["per_seed"][0]["vicsek_fit"]
        recorded = results["data"]
    except (KeyError, IndexError, TypeError, ValueError):
        _refuse(path, "holds a results.json without its seeds, data path and fitted Vicsek rule")
    rule = ("align_radius", "noise", "align_rate", "wall_range")
    if not isinstance(fit, dict) or not all(isinstance(fit.get(k), (int, float)) for k in rule):
        _refuse(path, "holds a results.json whose fitted Vicsek rule lacks " + ", ".join(rule))
    data_path = data or recorded
    if not isinstance(data_path, str) or not os.path.isfile(data_path):
        _refuse(path, f"was trained on the recording {data_path}, which is not a file here; pass --data FILE")
    info = results.get("data_info") if isinstance(results.get("data_info"), dict) else {}
    return TracksSource(path, saved["tracks"], saved["job"], cfg, seed, data_path, fit, info)


def options_from_dict(d: dict):
    """TracksOptions from its to_dict() form (lists back to tuples, a None radius factor to inf)."""
    from psairl_jax.tracks.options import TracksOptions

    fields = {f.name for f in dataclasses.fields(TracksOptions)}
    kept = {k: v for k, v in d.items() if k in fields}  # settings added since take their defaults
    for k, v in kept.items():
        if isinstance(v, list):
            kept[k] = tuple(math.inf if (k == "vicsek_radius_factors" and x is None) else x for x in v)
    return TracksOptions(**kept)


def group_starts(starts, m: int, key) -> np.ndarray:
    """Start frames [F, m, 5] for m agents from recorded frames starts [F, N, 5]: unchanged for m = N;
    otherwise frame f's agents are drawn without replacement from the individuals of frames f,
    f + F/c, ..., f + (c-1) F/c (mod F), c = ceil(m / N)."""
    s = np.asarray(starts, np.float32)
    f, n = s.shape[:2]
    if m == n:
        return s
    c = math.ceil(m / n)
    frames = (np.arange(f)[:, None] + (np.arange(c)[None] * f) // c) % f  # [F, c]
    pool = s[frames].reshape(f, c * n, s.shape[-1])  # [F, c N, 5]
    keys = jax.random.split(key, f)
    pick = np.stack([np.asarray(jax.random.permutation(k, c * n))[:m] for k in keys])  # [F, m]
    return np.take_along_axis(pool, pick[..., None], axis=1)


def ppo_config(scfg, agents: int, budget: int | None):
    """The source's PS-AIRL config as PS-PPO (its PPO settings, no discriminator) at `agents`,
    `budget` agent-steps (default: the source's)."""
    from psairl_jax.config import with_budget
    from psairl_jax.defaults import envs_for

    steps = budget or scfg.n_iterations * scfg.agent_steps_per_iteration
    cfg = dataclasses.replace(scfg, airl=None, n_agents=agents, n_envs=envs_for(agents))
    return with_budget(cfg, steps)


def _arena_at(env, params, test_params, m: int, key):
    """(env, training params, held-out params) of the arena with m agents (`group_starts`)."""
    if m == env.n_agents:
        return env, params, test_params
    k_train, k_test = jax.random.split(key)
    env_m = dataclasses.replace(env, n_agents=m, cell_capacity=m)
    return (
        env_m,
        params.replace(starts=jnp.asarray(group_starts(params.starts, m, k_train))),
        test_params.replace(starts=jnp.asarray(group_starts(test_params.starts, m, k_test))),
    )


def _restore_policy(source: TracksSource, airl_trainer):
    """The source's PS-AIRL runner (its first seed's finished checkpoint)."""
    from psairl_jax.checkpoint import Checkpointer, CheckpointError

    where = os.path.join(source.path, "ps_airl", f"seed{source.seed}", "ckpt")
    if not os.path.isdir(where):
        _refuse(source.path, f"holds no PS-AIRL model of seed {source.seed} (no {where})")
    try:
        with Checkpointer(where) as ck:
            step = ck.latest_step()
            if step is None or step < source.config.n_iterations:
                _refuse(source.path, f"holds an unfinished PS-AIRL run of seed {source.seed}")
            runner, _, _ = ck.restore(jax.eval_shape(airl_trainer.init, jax.random.key(0)))
    except CheckpointError as e:
        _refuse(source.path, f"holds a PS-AIRL checkpoint that does not fit its config ({str(e).rstrip('.')})")
    return runner


def load_expert(source: TracksSource, env, params):
    """The source's demonstrations as discriminator inputs (train.Expert: masked rows left out)."""
    from psairl_jax import demos as demos_io
    from psairl_jax.train import expert_from_demos

    try:
        demos = demos_io.load_demos(os.path.join(source.path, "demos.npz"), obs_size=env.obs_size)
    except demos_io.DemosError as e:
        _refuse(source.path, f"holds demonstrations that cannot be used ({str(e).rstrip('.')})")
    return expert_from_demos(demos, params)


def load_arena(source: TracksSource):
    """(TracksOptions, TracksData, env, params, held-out params) of the source's recording, rebuilt
    with the run's own settings; UsageError when the recording no longer gives the run's arena."""
    from psairl_jax.tracks import TracksError
    from psairl_jax.tracks_pipeline import build_arena, prepare_tracks

    try:
        options = options_from_dict(source.options)
        data = prepare_tracks(source.data_path, options)
    except (TracksError, TypeError, ValueError) as e:
        _refuse(source.path, f"cannot read its recording again ({' '.join(str(e).split()).rstrip('.')})")
    if data.n_agents != source.config.n_agents:
        _refuse(
            source.path,
            f"was trained on {source.config.n_agents} individuals, but {source.data_path} gives {data.n_agents}",
        )
    env, params, test_params = build_arena(data, source.config.n_neighbours, options.episode_steps)
    recorded = source.data_info
    for name, value in (("v_max", float(params.v_max)), ("omega_max", float(params.omega_max))):
        if name in recorded and not math.isclose(value, float(recorded[name]), rel_tol=1e-6):
            _refuse(
                source.path,
                f"was trained on a recording with {name} {float(recorded[name]):.6g}, but {source.data_path} gives "
                f"{value:.6g}: not the same recording",
            )
    return options, data, env, params, test_params


def run_tracks_reward_from(
    source: TracksSource,
    out: str,
    *,
    agents: int,
    seed: int = 0,
    budget: int | None = None,
    eval_seeds: int = 5,
    eval_episodes: int = 10,
    checkpoint_every: int = 1,
    resume: bool = False,
    log=print,
) -> dict:
    """Train PS-PPO on the source's scaled g with `agents` fish in its arena and score it (module
    docstring); writes config.json, ppo_on_g/ (checkpoints, metrics.jsonl), learning_curve.png,
    summary.md and results.json (last) into `out`; returns the results."""
    from psairl_jax import exploit
    from psairl_jax.config import job_keys
    from psairl_jax.evaluate import expert_act, random_act
    from psairl_jax.io import atomic_write, write_json
    from psairl_jax.learned_reward import REWARD, g_scale, learned_reward, reward_params
    from psairl_jax.loop import train_run
    from psairl_jax.tracks.data import track_positions
    from psairl_jax.tracks_pipeline import compare_statistics, rollout_positions, statistics
    from psairl_jax.train import Trainer

    timings: dict[str, float] = {}
    t = time.perf_counter()
    options, data, env0, params0, test0 = load_arena(source)
    scfg = source.config
    airl_trainer = Trainer(scfg, env0, params0)
    source_runner = _restore_policy(source, airl_trainer)
    expert = load_expert(source, env0, params0)
    disc = source_runner.disc_params
    scale = g_scale(airl_trainer, disc, expert.obs, expert.actions)
    keys = job_keys(seed)
    env, params, test_params = _arena_at(env0, params0, test0, agents, keys.demos)
    pcfg = ppo_config(scfg, agents, budget)
    trainer = Trainer(pcfg, env, params, reward_fn=functools.partial(learned_reward, airl_trainer))
    timings["data"] = time.perf_counter() - t

    os.makedirs(out, exist_ok=True)
    settings = {
        "reward_from": os.path.abspath(source.path),
        "reward": REWARD,
        "reward_scale": scale,
        "source_agents": scfg.n_agents,
        "source_seed": source.seed,
        "data": os.path.abspath(source.data_path),
        "agents": agents,
        "seed": seed,
    }
    write_json(os.path.join(out, "config.json"), {"reward_from": settings, "ppo": pcfg.to_dict()})

    t = time.perf_counter()
    log(f"[ppo on learned g] {pcfg.n_iterations} iterations of {pcfg.agent_steps_per_iteration} agent-steps")
    runner, _, history, tm = train_run(
        trainer,
        keys.airl,
        disc_params=reward_params(disc, scale, 0.0),
        ckpt_dir=os.path.join(out, "ppo_on_g", "ckpt"),
        resume=resume,
        log_path=os.path.join(out, "ppo_on_g", "metrics.jsonl"),
        checkpoint_every=checkpoint_every,
        on_chunk=lambda it, s, row: log(
            f"[ppo on learned g] iteration {it}/{pcfg.n_iterations}: scaled g per agent-step "
            f"{row.get('true_reward', math.nan):.3f}"
        ),
    )
    timings["ppo_train"] = time.perf_counter() - t
    timings["ppo_compile"] = tm["compile_s"]

    t = time.perf_counter()
    dt = data.clean.dt
    steps = options.eval_steps or options.episode_steps
    k_starts, k_roll = jax.random.split(keys.eval)
    starts = jax.random.randint(k_starts, (eval_seeds * eval_episodes,), 0, test_params.starts.shape[0])
    det = bool(source.job.get("eval_deterministic", False))  # as the source's tracks job scored its policies
    rule = ("align_radius", "noise", "align_rate", "wall_range")
    vic = test_params.replace(**{k: source.vicsek_fit[k] for k in rule})
    acts = {
        "ppo_on_learned_g": trainer.act_fn(runner.params, runner.norm, det),
        "ps_airl": trainer.act_fn({"policy": source_runner.params["policy"]}, source_runner.norm, det),
        "vicsek": expert_act(env, vic),
        "random": random_act(env, test_params),
    }
    stats, learned = {}, {}
    g_fn = lambda o, u: scale * airl_trainer.reward_g(disc, o, u)  # noqa: E731
    g_demos = np.asarray(jax.jit(g_fn)(expert.obs, expert.actions), np.float64)
    for i, (name, act) in enumerate(acts.items()):
        p = vic if name == "vicsek" else test_params
        pos = jax.jit(functools.partial(rollout_positions, env, p, act, n_steps=steps))(k_roll, starts)
        stats[name] = statistics(list(np.asarray(pos, np.float64)), dt)
        g, _ = exploit.rollout_g(g_fn, env, p, act, jax.random.fold_in(keys.reward_map, i), CHECK_EPISODES)
        learned[name] = exploit.spread(g, g_demos)
    recorded = statistics([track_positions(data.test)], dt)
    timings["evaluate"] = time.perf_counter() - t

    results: dict = {
        "scenario": "tracks",
        "data": settings["data"],
        "agents": agents,
        "recorded_agents": data.n_agents,
        "seed": seed,
        "reward_from": settings,
        "statistics_means": {
            m: {k: (float(np.mean(v)) if np.size(v) else None) for k, v in st.items()}
            for m, st in {**stats, "recording": recorded}.items()
        },
        "learned_reward": learned,
        "distances": None,
        "normalised_distances": None,
        "mean_normalised_distance": None,
        "dropped_statistics": [],
    }
    if agents == data.n_agents:  # a group of the recording's size: how far from the recording
        distances, normalised, mean_norm, dropped = compare_statistics(recorded, stats)
        results.update(
            distances=distances,
            normalised_distances=normalised,
            mean_normalised_distance=mean_norm,
            dropped_statistics=dropped,
        )
    results["exploited"] = exploited(learned, results["mean_normalised_distance"])
    timings["total"] = sum(v for k, v in timings.items() if not k.endswith("compile"))
    results["timings_s"] = timings
    results["config"] = {"reward_from": settings, "ppo": pcfg.to_dict(), "ps_airl": scfg.to_dict()}
    _learning_curve(out, history, results)
    atomic_write(os.path.join(out, "summary.md"), summary_markdown(results))
    write_json(os.path.join(out, "results.json"), results)
    return results


def exploited(learned: dict, distance: dict | None) -> bool | None:
    """Whether PS-PPO exploits g: g rates its rollouts above the PS-AIRL policy's (a larger shift over
    the demonstrations) while they are farther from the recording (a larger mean normalised
    distance). None where there is no recording of the group size to measure the distance on."""
    if distance is None:
        return None
    ppo, ref = "ppo_on_learned_g", "ps_airl"
    shifts = learned[ppo]["shift"], learned[ref]["shift"]
    if None in shifts:
        return None
    return bool(shifts[0] > shifts[1] and distance[ppo] > distance[ref])


def _learning_curve(out: str, history: list[dict], results: dict) -> None:
    from psairl_jax.plots import plot_learning_curves

    if not history:
        return
    x = np.array([h["agent_steps"] for h in history])
    plot_learning_curves(
        os.path.join(out, "learning_curve.png"),
        {"PS-PPO on learned g": (x, np.array([h["true_reward"] for h in history]))},
        xlabel="agent-steps",
        ylabel="scaled g per agent-step",
        hlines={"demonstrations": results["learned_reward"]["ps_airl"]["demos_mean"]},
        title=f"tracks, N = {results['agents']} (recorded N = {results['recorded_agents']})",
    )


LABELS = {
    "ppo_on_learned_g": "PS-PPO on learned g",
    "ps_airl": "PS-AIRL policy (transferred)",
    "vicsek": "Vicsek (fitted)",
    "random": "Random",
    "recording": "Recording",
}


def summary_markdown(results: dict) -> str:
    """The statistics at the new group size (distances at the recording's), and g's view, as tables."""
    s = results["reward_from"]
    means = results["statistics_means"]
    n, n0 = results["agents"], results["recorded_agents"]
    num = lambda v, f=".3f": "n/a" if v is None else format(v, f)  # noqa: E731
    lines = [
        f"# tracks: PS-PPO on the learned reward g of {s['reward_from']}",
        "",
        f"Learned from {n0} recorded individuals ({s['data']}); trained here with N = {n} in the same arena.",
        "",
        "| Policy | " + " | ".join(k.replace("_", " ") for k in STATISTICS) + " | g shift (demo stds) |",
        "|---|" + "---:|" * (len(STATISTICS) + 1),
    ]
    for m, label in LABELS.items():
        row = [num(means[m].get(k)) for k in STATISTICS]
        shift = "" if m == "recording" else num(results["learned_reward"][m]["shift"], "+.2f")
        lines.append(f"| {label}{f' (N = {n0})' if m == 'recording' else ''} | " + " | ".join(row) + f" | {shift} |")
    lines += ["", "Means over the rollouts' (or the held-out recording's) values of each statistic."]
    if results["mean_normalised_distance"] is not None:
        d = results["mean_normalised_distance"]
        lines += [
            "",
            "Mean normalised distance to the held-out recording (random = 1, lower is better): "
            + ", ".join(f"{LABELS[m]} {d[m]:.3f}" for m in d),
        ]
        if results["exploited"]:
            g = results["learned_reward"]
            lines += [
                "",
                f"Warning: g rates PS-PPO's rollouts above the PS-AIRL policy's ("
                f"{g['ppo_on_learned_g']['shift']:+.2f} against {g['ps_airl']['shift']:+.2f} demonstration stds) "
                f"while they are farther from the recording ({d['ppo_on_learned_g']:.3f} against "
                f"{d['ps_airl']:.3f}): PS-PPO exploits this g, so a policy trained on it is not the fish's.",
            ]
    else:
        lines += ["", f"No recording of {n} individuals to compare with: the distances are given at N = {n0} only."]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in results["timings_s"].items())]
    return "\n".join(lines) + "\n"


def check_args(job, args, out: str, max_iterations: int) -> None:
    """`run.check_job` for a tracks --reward-from: the recording re-read into the run's arena, the
    model restored, the PS-PPO config built, and a --resume compared with the run's settings."""
    from psairl_jax.config import job_keys
    from psairl_jax.learned_reward import check_budget_and_resume
    from psairl_jax.train import Trainer

    source = read_tracks_source(args.reward_from, job.neighbours, args.data)
    _, _, env0, params0, test0 = load_arena(source)
    _restore_policy(source, Trainer(source.config, env0, params0))
    load_expert(source, env0, params0)
    frames = min(int(test0.starts.shape[0]), int(params0.starts.shape[0]))
    if math.ceil(job.agents / env0.n_agents) > frames:  # group_starts draws from that many distinct frames
        raise UsageError(
            f"--agents {job.agents} needs more start frames than the recording has ({frames} of "
            f"{env0.n_agents} individuals): at most {frames * env0.n_agents} agents"
        )
    pcfg = ppo_config(source.config, job.agents, job.budget)
    try:
        pcfg.validate()
        env, params, _ = _arena_at(env0, params0, test0, job.agents, job_keys(job.seed).demos)
        Trainer(pcfg, env, params)
    except (TypeError, ValueError) as e:
        raise UsageError(f"invalid training settings for --reward-from: {e}") from None
    now = {"reward_from": os.path.abspath(args.reward_from), "agents": job.agents, "seed": job.seed}
    check_budget_and_resume(pcfg, max_iterations, out, args.resume, now)
