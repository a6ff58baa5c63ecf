"""PS-AIRL on real tracked swarms: tracks -> demonstrations -> PS-AIRL / BC / fitted Vicsek / random
-> rollouts in the data's arena -> distributional comparison with the held-out data.

    run_tracks(data_path, out, job) -> results dict (also out/results.json, out/summary.md, PNGs)

Stages (all in the data's units: body lengths and seconds):
1. load_tracks + clean_tracks (gaps of <= max_gap frames filled, `subsample`-th frames kept, so
   dt = subsample / fps); split_train_test in time, the last `test_fraction` (30 %) held out.
2. Every clean segment of each part -> unicycle frames (x, y, phi, v, omega) by
   tracks_to_kinematics (states[t] = (x_t, y_t, phi_{t-1}, v_{t-1}), omega_{t-1} the last turn).
   The first `skip_first` (2) frames of a segment are left out as starts and transitions: their
   previous heading / turning rate are conventions of the finite differences, not measurements.
3. Action box from the training part: v_max = the `speed_percentile` (99th) percentile of the
   speeds, omega_max = the `omega_percentile` (99th) percentile of |omega|; actions are clipped
   to it, and v, omega in the observations too (as the env clips them).
4. Arena (envs/arena.py): the convex hull of setup_points['border'], else the bounding box + 5 %
   of every position of the recording (both parts: the tank is the same). Its observation model
   turns data frames into obs (state t) and next_obs (state t + 1). Transitions are cut into
   episodes of `episode_steps` steps (truncated at each end): windows spread evenly over a
   segment so they cover it (overlapping when its length is not a multiple); shorter segments
   give no episode. Demonstrations meta: scenario "arena", source "tracks".
5. Learners: PS-AIRL (pipeline.default_airl_config; budget `job.budget` agent-steps, default
   DEFAULT_ITERATIONS iterations) and BC (bc.train_bc, see train_bc_tracks), trained in the arena
   reset from training frames; a Vicsek-style baseline fitted to the training part
   (`fit_vicsek`); random actions.
6. Every method is rolled out for `eval_steps` steps from held-out start frames
   (job.eval_seeds x job.eval_episodes episodes); speed, turning rate, nearest-neighbour distance,
   polarisation and milling (swarm_stats.all_statistics, NaN dropped) are compared with the
   held-out data by 1-D Wasserstein distances, each divided by the random policy's distance on
   the same statistic (random = 1, lower is better); the metric is their mean per method.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax import demos as demos_io
from psairl_jax import networks, normalizer, swarm_stats
from psairl_jax.envs.arena import Arena, ArenaParams, arena_polygon, make_arena, scalar_params
from psairl_jax.evaluate import expert_act, random_act
from psairl_jax.io import atomic_write, write_json
from psairl_jax.loop import fit
from psairl_jax.tracks import TracksError, clean_tracks, load_tracks, split_train_test, tracks_to_kinematics, wrap_angle
from psairl_jax.train import TrainConfig, Trainer, expert_from_demos

METRIC = "mean_normalised_wasserstein"
STAT_LABELS = {
    "speed": "speed",
    "turning_rate": "turning rate",
    "nn_distance": "NN distance",
    "polarisation": "polarisation",
    "milling": "milling",
}
METHOD_LABELS = {"ps_airl": "PS-AIRL", "bc": "Behavioral cloning", "vicsek": "Vicsek (fitted)", "random": "Random"}
# Default PS-AIRL budget, in iterations (each n_steps x n_envs x N agent-steps): the same number of
# updates whatever the group size; for 8 fish about 1M agent-steps, a few minutes on 2 CPU cores.
DEFAULT_ITERATIONS = 160


@dataclasses.dataclass(frozen=True)
class TracksOptions:
    """Settings of the tracks job that JobConfig does not carry (see the module docstring)."""

    fps: float | None = None  # override the file's frame rate (needed for CSV and plain arrays)
    body_length: float | None = None  # override the file's body length
    subsample: int = 2
    max_gap: int = 5
    smooth: int = 1
    min_valid_fraction: float = 0.8
    test_fraction: float = 0.3
    skip_first: int = 2
    episode_steps: int = 40
    eval_steps: int | None = None  # None: episode_steps
    speed_percentile: float = 99.0
    omega_percentile: float = 99.0
    # Vicsek grid: radii as multiples of the median nearest-neighbour distance (inf: everyone) x noises
    vicsek_radius_factors: tuple = (0.5, 1.0, 2.0, 4.0, math.inf)
    vicsek_noises: tuple = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 2.0 * math.pi)
    vicsek_align_rates: tuple = (0.05, 0.2, 0.5, 1.0)
    vicsek_wall_factors: tuple = (0.0, 1.0)  # wall_range as multiples of the median NN distance
    vicsek_fit_episodes: int = 8

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["vicsek_radius_factors"] = [None if math.isinf(r) else r for r in self.vicsek_radius_factors]
        for k in ("vicsek_noises", "vicsek_align_rates", "vicsek_wall_factors"):
            d[k] = list(d[k])
        return d


# --------------------------------------------------------------------------------------------------
# Data -> frames, arena, demonstrations
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Segment:
    """One clean segment: positions [L, N, 2], frames [L, N, 5] (x, y, phi, v, omega) where frame t
    holds the heading, speed and turning rate of the move that reached p_t, actions [L-1, N, 2]
    (v_t, omega_t) taking frame t to frame t + 1; start: its first row in its part."""

    positions: np.ndarray
    frames: np.ndarray
    actions: np.ndarray
    start: int


def segment_frames(positions, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle frames [L, N, 5] and actions [L-1, N, 2] of a fully valid segment positions [L, N, 2].

    frames[t] = (x_t, y_t, phi_{t-1}, v_{t-1}, omega_{t-1}) from tracks_to_kinematics, completed with
    the last frame (the heading and speed of the last move); omega_{-1} := 0.
    """
    st, ac = tracks_to_kinematics(positions, dt)
    phi_last = wrap_angle(st[-1, :, 2] + ac[-1, :, 1] * dt)
    phi = np.concatenate([st[:, :, 2], phi_last[None]], axis=0)
    v = np.concatenate([st[:, :, 3], ac[-1:, :, 0]], axis=0)
    w = np.concatenate([np.zeros_like(ac[:1, :, 1]), ac[:, :, 1]], axis=0)
    p = np.asarray(positions, dtype=np.float64)
    return np.stack([p[..., 0], p[..., 1], phi, v, w], axis=-1), ac


def part_segments(part, skip_first: int) -> list[Segment]:
    """Segments of a CleanTracks part long enough to give at least one transition after skip_first."""
    out = []
    for s, e in part.segments(min_length=max(3, skip_first + 2)):
        frames, actions = segment_frames(part.positions[s:e], part.dt)
        out.append(Segment(part.positions[s:e], frames, actions, s))
    return out


def episode_windows(n_transitions: int, length: int) -> list[int]:
    """Starts of ceil(n / length) windows of `length` spread evenly over n transitions (none if n < length)."""
    if n_transitions < length:
        return []
    k = math.ceil(n_transitions / length)
    return sorted({int(round(x)) for x in np.linspace(0, n_transitions - length, k)})


@dataclasses.dataclass(frozen=True)
class TracksData:
    """Everything derived from the data file before any learning."""

    clean: object  # CleanTracks
    train: list  # [Segment]
    test: list  # [Segment]
    v_max: float
    omega_max: float
    polygon: np.ndarray  # [P, 2]
    arena_source: str  # "border" | "bounding_box"
    train_starts: np.ndarray  # [F, N, 5]
    test_starts: np.ndarray  # [F', N, 5]
    test_start_index: list  # [(segment, frame)] of each test start

    @property
    def n_agents(self) -> int:
        return self.clean.positions.shape[1]


def _starts(segments: list[Segment], skip: int):
    rows, where = [], []
    for i, seg in enumerate(segments):
        for t in range(skip, seg.frames.shape[0] - 1):
            rows.append(seg.frames[t])
            where.append((i, t))
    return (np.stack(rows).astype(np.float32) if rows else None), where


def prepare_tracks(data_path, options: TracksOptions = TracksOptions()) -> TracksData:
    """Load, clean and split the recording; kinematics, action box and arena. Raises TracksError."""
    tracks = load_tracks(data_path, fps=options.fps, body_length=options.body_length)
    clean = clean_tracks(tracks, max_gap=options.max_gap, smooth=options.smooth, subsample=options.subsample,
                         min_valid_fraction=options.min_valid_fraction)  # fmt: skip
    src = tracks.source
    try:
        train_part, test_part = split_train_test(clean, options.test_fraction)
    except ValueError as e:
        raise TracksError(f"Cannot split the tracks from {src} in time: {e}") from None
    skip = options.skip_first
    train, test = part_segments(train_part, skip), part_segments(test_part, skip)
    need = skip + 2
    if not train:
        raise TracksError(f"Cannot use the tracks from {src}: the training part has no stretch of {need} frames "
                          "where every individual is tracked.")  # fmt: skip
    if not test:
        raise TracksError(f"Cannot use the tracks from {src}: the held-out part has no stretch of {need} frames "
                          "where every individual is tracked.")  # fmt: skip
    acts = np.concatenate([seg.actions[skip:].reshape(-1, 2) for seg in train])
    v_max = float(np.percentile(acts[:, 0], options.speed_percentile))
    omega_max = float(np.percentile(np.abs(acts[:, 1]), options.omega_percentile))
    if not (v_max > 0 and omega_max > 0 and math.isfinite(v_max) and math.isfinite(omega_max)):
        raise TracksError(f"Cannot use the tracks from {src}: the individuals do not move or turn in the training "
                          "part, so no action range can be fitted.")  # fmt: skip
    polygon, arena_source = arena_polygon(clean.setup_points, clean.positions)
    train_starts, _ = _starts(train, skip)
    test_starts, where = _starts(test, skip)
    return TracksData(clean, train, test, v_max, omega_max, polygon, arena_source, train_starts, test_starts, where)


def build_arena(data: TracksData, n_neighbours: int, max_steps: int) -> tuple[Arena, ArenaParams, ArenaParams]:
    """(env, params with training start frames, params with held-out start frames)."""
    speeds = np.concatenate([seg.actions[:, :, 0].ravel() for seg in data.train])
    env, params = make_arena(data.polygon, data.train_starts, dt=data.clean.dt, v_max=data.v_max,
                             omega_max=data.omega_max, n_neighbours=n_neighbours, max_steps=max_steps,
                             expert_speed=float(np.median(speeds)))  # fmt: skip
    _, test_params = make_arena(data.polygon, data.test_starts, dt=data.clean.dt, v_max=data.v_max,
                                omega_max=data.omega_max, n_neighbours=n_neighbours, max_steps=max_steps)  # fmt: skip
    return env, params, params.replace(starts=test_params.starts)


def tracks_demos(data: TracksData, env: Arena, params: ArenaParams, *, episode_steps: int, skip_first: int,
                 seed: int, max_episodes: int | None = None) -> demos_io.Demonstrations:  # fmt: skip
    """Training segments -> Demonstrations [M, episode_steps, N, ...] in the simulated schema."""
    obs, acts, next_obs, states = [], [], [], []
    box = np.array([data.v_max, data.omega_max])
    # one observation call for every frame of every segment (frames are independent), split after
    all_frames = np.concatenate([seg.frames for seg in data.train]).astype(np.float32)
    all_obs = np.asarray(jax.jit(env.observe_frames)(jnp.asarray(all_frames), params))
    ends = np.cumsum([seg.frames.shape[0] for seg in data.train])
    for seg, o in zip(data.train, np.split(all_obs, ends[:-1]), strict=True):  # o [L, N, D]
        n_tr = seg.actions.shape[0] - skip_first
        for w in episode_windows(n_tr, episode_steps):
            t = slice(skip_first + w, skip_first + w + episode_steps)
            t1 = slice(skip_first + w + 1, skip_first + w + episode_steps + 1)
            obs.append(o[t])
            next_obs.append(o[t1])
            a = seg.actions[t]
            acts.append(np.stack([np.clip(a[..., 0], 0.0, box[0]), np.clip(a[..., 1], -box[1], box[1])], -1))
            states.append(seg.frames[t, :, :4])
    if not obs:
        longest = max(seg.actions.shape[0] - skip_first for seg in data.train)
        raise TracksError(
            f"Cannot use the tracks from {data.clean.source}: no fully tracked stretch of the training part gives "
            f"an episode of {episode_steps} steps (the longest gives {longest}); pass fewer episode steps."
        )
    if max_episodes is not None:
        obs, acts, next_obs, states = (x[:max_episodes] for x in (obs, acts, next_obs, states))
    m = len(obs)
    trunc = np.zeros((m, episode_steps), bool)
    trunc[:, -1] = True
    meta = demos_io.make_meta(scenario=env.name, n_agents=env.n_agents, n_neighbours=env.n_neighbours,
                              obs_size=env.obs_size, env_params=scalar_params(params), seed=seed, expert_score=None,
                              source="tracks")  # fmt: skip
    f32 = lambda xs: np.stack(xs).astype(np.float32)  # noqa: E731
    return demos_io.Demonstrations(obs=f32(obs), actions=f32(acts), next_obs=f32(next_obs), states=f32(states),
                                   truncated=trunc, meta=meta)  # fmt: skip


# --------------------------------------------------------------------------------------------------
# Learners in the arena
# --------------------------------------------------------------------------------------------------


class ArenaTrainer(Trainer):
    """A Trainer whose environment is a given arena (Trainer itself builds its env through envs.make)."""

    def __init__(self, config: TrainConfig, env: Arena, env_params: ArenaParams):
        config.validate()
        if (config.n_agents, config.n_neighbours) != (env.n_agents, env.n_neighbours):
            raise ValueError(
                f"the training config is for N={config.n_agents}, K={config.n_neighbours} but the arena has "
                f"N={env.n_agents}, K={env.n_neighbours}"
            )
        self.config = config
        self.env, self.env_params = env, env_params
        self.policy = networks.PolicyNet(config.hidden, 2, config.init_log_std)
        self.value = networks.ValueNet(config.hidden)
        self.disc = networks.Discriminator(config.g_hidden, config.h_hidden)


def airl_config_for(job, n_agents: int, n_neighbours: int) -> TrainConfig:
    """pipeline.default_airl_config for the arena, then job.airl_overrides; the budget is job.budget
    agent-steps when given, else n_iterations from the overrides, else DEFAULT_ITERATIONS."""
    from psairl_jax.pipeline import apply_overrides, default_airl_config

    overrides = dict(job.airl_overrides)
    cfg = apply_overrides(default_airl_config("arena", n_agents, n_neighbours, 1), overrides)
    if job.budget is not None:
        iterations = max(1, math.ceil(job.budget / cfg.agent_steps_per_iteration))
    else:
        iterations = int(overrides.get("n_iterations", DEFAULT_ITERATIONS))
    return dataclasses.replace(cfg, n_iterations=iterations)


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


def random_starts(key, params: ArenaParams, n: int) -> jax.Array:
    """[n] start-frame indices drawn uniformly from params.starts."""
    return jax.random.randint(key, (n,), 0, params.starts.shape[0])


def statistics(trajectories, dt: float) -> dict[str, np.ndarray]:
    """Pooled swarm statistics of a list of trajectories [T, N, 2] (T >= 2), non-finite values dropped."""
    pooled: dict[str, list] = {k: [] for k in swarm_stats.STATISTICS}
    for pos in trajectories:
        if pos.shape[0] < 2:
            continue
        for k, v in swarm_stats.all_statistics(pos, dt).items():
            pooled[k].append(np.asarray(v, np.float64))
    out = {}
    for k, parts in pooled.items():
        a = np.concatenate(parts) if parts else np.zeros(0)
        out[k] = a[np.isfinite(a)]
    return out


def _compare(real: dict, sims: dict) -> tuple[dict, dict, dict, list]:
    """swarm_stats.compare on the statistics every sample has values for (others are listed as dropped)."""
    usable = [k for k in real if real[k].size and all(s[k].size for s in sims.values())]
    dropped = [k for k in real if k not in usable]
    if not usable:
        raise TracksError("No swarm statistic could be computed for both the data and every method.")
    d, n, m = swarm_stats.compare({k: real[k] for k in usable}, {a: {k: s[k] for k in usable} for a, s in sims.items()})
    return d, n, m, dropped


def fit_vicsek(env: Arena, params: ArenaParams, train_stats: dict, dt: float, median_nn: float, key,
               options: TracksOptions, n_steps: int) -> dict:  # fmt: skip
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
    grid = [(big if math.isinf(f) else f * median_nn, float(eta), float(rate), float(wf) * median_nn)
            for f in options.vicsek_radius_factors for eta in options.vicsek_noises
            for rate in options.vicsek_align_rates for wf in options.vicsek_wall_factors]  # fmt: skip
    cols = [jnp.array([g[i] for g in grid], jnp.float32) for i in range(4)]
    k_s, k_v, k_r = jax.random.split(key, 3)
    starts = random_starts(k_s, params, options.vicsek_fit_episodes)

    def run(r, eta, rate, wall):
        p = params.replace(align_radius=r, noise=eta, align_rate=rate, wall_range=wall)
        return rollout_positions(env, p, expert_act(env, p), k_v, starts, n_steps)

    pos = np.asarray(jax.jit(jax.vmap(run))(*cols), np.float64)  # [G, E, T+1, N, 2]
    rand = jax.jit(lambda k: rollout_positions(env, params, random_act(env, params), k, starts, n_steps))(k_r)
    sims = {"random": statistics(list(np.asarray(rand, np.float64)), dt)}
    for i in range(len(grid)):
        sims[str(i)] = statistics(list(pos[i]), dt)
    _, _, mean, _ = _compare(train_stats, sims)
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


def train_bc_tracks(demos, env_params, key, hidden) -> tuple[dict, dict]:
    """Behavioural cloning sized for small tracked data sets: bc.train_bc with minibatches of 256
    and up to 400 epochs, stopping after 20 epochs without a better loss on its 10 % validation split."""
    from psairl_jax.bc import train_bc
    from psairl_jax.rollout import from_env_action

    obs, actions, _ = demos.flat()
    u = np.clip(np.asarray(from_env_action(jnp.asarray(actions), env_params)), -1.0, 1.0)
    params, info = train_bc(key, obs, u, hidden=tuple(hidden), batch_size=256, max_epochs=400, patience=20)
    return params, {"best_val_loss": float(info["best_val_loss"]), "epochs_run": int(info["epochs_run"])}


# --------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------


def _summaries(stats: dict) -> dict:
    return {
        k: {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": int(v.size)} for k, v in stats.items() if v.size
    }


def summary_markdown(results: dict) -> str:
    """The comparison table: normalised W1 per statistic (random = 1) and the mean, then raw W1."""
    stats = list(next(iter(results["distances"].values())))
    methods = [m for m in METHOD_LABELS if m in results["distances"]]
    head = "| Method | " + " | ".join(STAT_LABELS.get(s, s) for s in stats)
    info = results["data_info"]
    lines = [
        f"# Tracks: {os.path.basename(results['data'])} (N = {results['agents']}, {results['demos']} demonstration "
        f"episodes of {info['episode_steps']} steps)",
        "",
        "Wasserstein-1 distance to the held-out data, divided by the random policy's (random = 1, lower is better).",
        "",
        head + " | **mean** |",
        "|---" * (len(stats) + 2) + "|",
    ]
    order = sorted(methods, key=lambda m: results["mean_normalised_distance"][m])
    for m in order:
        cells = " | ".join(f"{results['normalised_distances'][m][s]:.3f}" for s in stats)
        lines.append(f"| {METHOD_LABELS[m]} | {cells} | **{results['mean_normalised_distance'][m]:.3f}** |")
    lines += ["", "Raw Wasserstein-1 distances (units: body lengths, seconds, radians):", "", head + " |",
              "|---" * (len(stats) + 1) + "|"]  # fmt: skip
    for m in order:
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(f"{results['distances'][m][s]:.4g}" for s in stats) + " |")
    vf = results["vicsek_fit"]
    lines += [
        "",
        f"Data: {info['frames']} frames at {info['fps']:g} fps, subsample {info['subsample']} "
        f"(dt = {info['dt']:.4g} s), "
        f"{info['train_frames']} training / {info['test_frames']} held-out frames; arena from {info['arena']}; "
        f"units {info['units']}; v_max = {info['v_max']:.3g} (p{info['speed_percentile']:g} of speed), "
        f"omega_max = {info['omega_max']:.3g} rad/s (p{info['omega_percentile']:g} of |omega|).",
        f"Rollouts: {info['eval_episodes']} episodes of {info['eval_steps']} steps from held-out start frames.",
        f"Vicsek fit (grid search on the training part): speed {vf['expert_speed']:.3g} (median), radius "
        f"{vf['align_radius']:.3g}, noise {vf['noise']:.3g}, align rate {vf['align_rate']:.3g}, wall range "
        f"{vf['wall_range']:.3g} (training-part score {vf['score']:.3f}).",
    ]
    if results.get("dropped_statistics"):
        lines.append(f"Dropped statistics (no values for some method): {', '.join(results['dropped_statistics'])}.")
    lines.append("Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in results["timings_s"].items()))
    return "\n".join(lines) + "\n"


def _plots(out: str, data: TracksData, env: Arena, test_params: ArenaParams, first: dict, stats: dict,
           real_stats: dict, reward: tuple | None, key) -> None:  # fmt: skip
    """trajectories.png (held-out data vs each method from its first start frame), histograms.png,
    reward_map_g.png (the learned reward g over the focal agent's actions on that frame; the
    others act by the deterministic PS-AIRL policy)."""
    from psairl_jax.plots import plot_histograms, plot_reward_map, plot_trajectories_side_by_side

    seg_i, t0 = data.test_start_index[0]
    n_steps = next(iter(first.values())).shape[0] - 1
    real = data.test[seg_i].positions[t0 : t0 + n_steps + 1]
    sims = {METHOD_LABELS[m]: xy for m, xy in first.items()}
    lo, hi = data.polygon.min(axis=0), data.polygon.max(axis=0)
    pad = 0.02 * float(np.max(hi - lo))
    bounds = (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
    plot_trajectories_side_by_side(os.path.join(out, "trajectories.png"), real, sims, bounds,
                                   title="held-out data vs rollouts from its first frame")  # fmt: skip
    hist = {STAT_LABELS[s]: {"real (held out)": real_stats[s], **{METHOD_LABELS[m]: stats[m][s] for m in stats}}
            for s in swarm_stats.STATISTICS}  # fmt: skip
    plot_histograms(os.path.join(out, "histograms.png"), hist, title="held-out data vs rollouts")
    if reward is not None:
        trainer, runner = reward
        from psairl_jax.evaluate import reward_map

        state = env.state_from_array(test_params.starts[0])
        dp = runner.disc_params
        others = trainer.act_fn(runner.params, runner.norm, deterministic=True)
        v, w, vals = reward_map(env, test_params, state, 0, lambda o, u, o2: trainer.reward_g(dp, o, u), others, key)
        plot_reward_map(os.path.join(out, "reward_map_g.png"), v, w, vals, pos=np.asarray(state.pos),
                        heading=np.asarray(state.heading), bounds=bounds, focal=0,
                        title="learned reward g on a held-out frame", label="learned g")  # fmt: skip


# --------------------------------------------------------------------------------------------------
# The job
# --------------------------------------------------------------------------------------------------


def run_tracks(data_path, out: str, job, *, resume: bool = False, progress: bool = True, log=print,
               options: TracksOptions | None = None) -> dict:  # fmt: skip
    """The whole tracks job into directory `out`; returns the results dict (also out/results.json).

    job: pipeline.JobConfig (neighbours, seed, algos, budget, demos = most episodes used, eval_seeds x
    eval_episodes = rollouts per method, eval_deterministic, airl_overrides, checkpoint_every);
    job.scenario and job.agents are ignored (N comes from the data). Raises TracksError for a
    bad or unusable data file, before anything is written.
    """
    options = options or TracksOptions()
    timings: dict[str, float] = {}
    t = time.perf_counter()
    data = prepare_tracks(data_path, options)
    n, k = data.n_agents, job.neighbours
    env, params, test_params = build_arena(data, k, options.episode_steps)
    demos = tracks_demos(data, env, params, episode_steps=options.episode_steps, skip_first=options.skip_first,
                         seed=job.seed, max_episodes=job.demos)  # fmt: skip
    timings["data"] = time.perf_counter() - t
    os.makedirs(out, exist_ok=True)
    demos_io.save_demos(os.path.join(out, "demos.npz"), demos)
    cfg = airl_config_for(job, n, k)
    write_json(os.path.join(out, "config.json"), {"job": job.to_dict(), "tracks": options.to_dict(),
                                                  "ps_airl": cfg.to_dict()})  # fmt: skip
    log(f"[tracks] {n} individuals, {demos.n_episodes} demonstration episodes of {demos.n_steps} steps "
        f"(dt = {data.clean.dt:.4g} s), arena from {data.arena_source}")  # fmt: skip

    key = jax.random.key(job.seed)
    _, k_airl, k_bc, k_vic, k_eval, k_plot = jax.random.split(key, 6)
    dt = data.clean.dt
    eval_steps = options.eval_steps or options.episode_steps
    n_eval = job.eval_seeds * job.eval_episodes
    policies: dict = {}  # name -> (policy params, observation normaliser state), one compiled rollout for all
    reward = None
    extra: dict = {}
    pol_trainer = ArenaTrainer(cfg, env, params)

    if "ps-airl" in job.algos:
        t = time.perf_counter()
        trainer = ArenaTrainer(cfg, env, params)
        log(f"[ps-airl] {cfg.n_iterations} iterations of {cfg.agent_steps_per_iteration} agent-steps")
        runner, _, tm = fit(
            trainer, k_airl, None, expert_from_demos(demos, params), ckpt_dir=os.path.join(out, "ps_airl", "ckpt"),
            resume=resume, log_path=os.path.join(out, "ps_airl", "metrics.jsonl"), progress=progress,
            desc="ps-airl", checkpoint_every=job.checkpoint_every,
        )  # fmt: skip
        timings["ps_airl_train"] = time.perf_counter() - t
        timings["ps_airl_compile"] = tm["compile_s"]
        extra["ps_airl_agent_steps_per_s"] = tm["agent_steps_per_s"]
        policies["ps_airl"] = ({"policy": runner.params["policy"]}, runner.norm)
        reward = (trainer, runner)
    if "bc" in job.algos:
        t = time.perf_counter()
        log("[bc] behavioural cloning")
        bc_params, extra["bc_fit"] = train_bc_tracks(demos, params, k_bc, cfg.hidden)
        # BC learns on raw observations: the untouched normaliser state (mean 0, std 1) is the identity
        policies["bc"] = ({"policy": bc_params}, normalizer.init(env.obs_size) if cfg.normalize_obs else None)
        timings["bc"] = time.perf_counter() - t

    t = time.perf_counter()
    log("[vicsek] fitting radius and noise on the training part")
    train_stats = statistics([seg.positions for seg in data.train], dt)
    median_nn = float(np.median(train_stats["nn_distance"])) if train_stats["nn_distance"].size else 1.0
    vicsek = fit_vicsek(env, params, train_stats, dt, median_nn, k_vic, options, options.episode_steps)
    vic_params = test_params.replace(**{k: vicsek[k] for k in ("align_radius", "noise", "align_rate", "wall_range")})
    rules = {"vicsek": (expert_act(env, vic_params), vic_params), "random": (random_act(env, test_params), test_params)}
    write_json(os.path.join(out, "vicsek_grid.json"), vicsek.pop("grid"))
    timings["vicsek_fit"] = time.perf_counter() - t

    t = time.perf_counter()
    log(f"[evaluate] {n_eval} rollouts of {eval_steps} steps per method from held-out frames")
    real_stats = statistics([seg.positions for seg in data.test], dt)
    stats = {}
    first = {}
    k_starts, k_roll = jax.random.split(k_eval)
    # episode 0 starts at the first held-out start frame (plotted); the others at random ones (scored)
    starts = jnp.concatenate([jnp.zeros((1,), jnp.int32), random_starts(k_starts, test_params, n_eval)])
    policy_rollout = jax.jit(lambda pol, norm, kk: rollout_positions(
        env, test_params, pol_trainer.act_fn(pol, norm, job.eval_deterministic), kk, starts, eval_steps))  # fmt: skip
    runs = {name: lambda pn=pn: policy_rollout(*pn, k_roll) for name, pn in policies.items()}
    for name, (act, p) in rules.items():
        runs[name] = lambda a=act, p=p: jax.jit(lambda kk: rollout_positions(env, p, a, kk, starts, eval_steps))(k_roll)
    for name, run in runs.items():
        pos = np.asarray(run(), np.float64)
        first[name] = pos[0]
        stats[name] = statistics(list(pos[1:]), dt)
    distances, normalised, mean_norm, dropped = _compare(real_stats, stats)
    timings["evaluate"] = time.perf_counter() - t

    t = time.perf_counter()
    _plots(out, data, env, test_params, {m: first[m] for m in METHOD_LABELS if m in first}, stats, real_stats,
           reward, k_plot)  # fmt: skip
    timings["plots"] = time.perf_counter() - t
    timings["total"] = sum(v for k_, v in timings.items() if not k_.endswith("compile"))

    clean = data.clean
    results = {
        "scenario": "tracks",
        "data": os.fspath(data_path),
        "agents": n,
        "demos": demos.n_episodes,
        "seed": job.seed,
        "metric": METRIC,
        "distances": distances,
        "normalised_distances": normalised,
        "mean_normalised_distance": mean_norm,
        "ranking": sorted(mean_norm, key=mean_norm.get),
        "dropped_statistics": dropped,
        "real_statistics": _summaries(real_stats),
        "simulated_statistics": {m: _summaries(st) for m, st in stats.items()},
        "vicsek_fit": vicsek,
        "data_info": {
            "frames": int(clean.positions.shape[0] * clean.frame_step),
            "fps": float(clean.frame_step / clean.dt),
            "subsample": clean.frame_step,
            "dt": dt,
            "units": clean.units,
            "ids": list(clean.ids),
            "dropped_individuals": list(clean.dropped),
            "train_frames": int(sum(s.positions.shape[0] for s in data.train)),
            "test_frames": int(sum(s.positions.shape[0] for s in data.test)),
            "train_segments": len(data.train),
            "test_segments": len(data.test),
            "arena": data.arena_source,
            "v_max": data.v_max,
            "omega_max": data.omega_max,
            "speed_percentile": options.speed_percentile,
            "omega_percentile": options.omega_percentile,
            "episode_steps": options.episode_steps,
            "eval_steps": eval_steps,
            "eval_episodes": n_eval,
        },
        **extra,
        "timings_s": timings,
        "config": {
            "job": job.to_dict(),
            "tracks": options.to_dict(),
            "ps_airl": cfg.to_dict(),
            "arena": scalar_params(params),
            "arena_polygon": data.polygon.tolist(),
        },
    }
    atomic_write(os.path.join(out, "summary.md"), summary_markdown(results))
    write_json(os.path.join(out, "results.json"), results)
    return results
