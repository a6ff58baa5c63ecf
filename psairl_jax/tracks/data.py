"""Recording -> parts, action box, arena, start frames and masked demonstrations (the tracks job's data side).

    data = prepare_tracks(path, options)                  # TracksData: train / held-out parts
    env, params, test_params = build_arena(data, K, max_steps)
    demos = tracks_demos(data, env, params, episode_steps=40, skip_first=2, seed=0)

Absent individuals (undetected after gap filling) are data, not failures: in an observation they
are no one's neighbour (their eq. 14 row is a zero row with valid = 0: they are parked beyond every
interaction radius before the neighbour search), their own rows are zero, and their transitions
(absent at t or t + 1) are masked out of the demonstrations (`Demonstrations.mask`). Start frames
for the simulations place an absent individual where it was nearest in time seen (fill_absent).
Axes: T frames, N individuals, F start frames, M episodes, D observation features.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax import demos as demos_io
from psairl_jax.envs.arena import Arena, ArenaParams, arena_polygon, make_arena, scalar_params
from psairl_jax.tracks import (
    PartKinematics,
    TracksError,
    clean_tracks,
    fill_absent,
    load_tracks,
    part_kinematics,
    split_train_test,
)
from psairl_jax.tracks.identity import split_columns, track_stretches
from psairl_jax.tracks.mirror import mirror_demos
from psairl_jax.tracks.options import TracksOptions

PARK_DIAMETERS = 100.0  # absent individuals wait this many arena diameters away: beyond any radius used
START_MIN_VALID = 0.5  # a start frame needs at least this fraction of individuals with a measured move


@dataclasses.dataclass(frozen=True)
class TracksData:
    """Everything derived from the data file before any learning.

    train, test: PartKinematics of the two parts (each on its own time axis); train_starts [F, N, 5],
    test_starts [F', N, 5]: start frames (absent individuals filled in); test_start_index [F'] int:
    the held-out frame of each test start. missing: {"raw", "after_cleaning", "held_out"} fractions.
    """

    clean: object  # CleanTracks
    train: PartKinematics
    test: PartKinematics
    v_max: float
    omega_max: float
    polygon: np.ndarray  # [P, 2]
    arena_source: str  # "border" | "bounding_box"
    train_starts: np.ndarray
    test_starts: np.ndarray
    test_start_index: np.ndarray
    missing: dict

    @property
    def n_agents(self) -> int:
        return self.clean.positions.shape[1]


def _start_frames(kin: PartKinematics, filled: np.ndarray, skip: int) -> tuple[np.ndarray | None, np.ndarray]:
    """(starts [F, N, 5] float32 or None, their frame indices [F]): frames t >= skip with a next frame
    where at least START_MIN_VALID of the individuals make a measured move."""
    t = np.arange(kin.n_frames - 1)
    keep = (t >= skip) & (kin.valid.mean(axis=1) >= START_MIN_VALID)
    idx = t[keep]
    return (filled[idx].astype(np.float32) if idx.size else None), idx


def prepare_tracks(data_path, options: TracksOptions | None = None) -> TracksData:
    """Load, clean and split the recording; kinematics, action box, arena and start frames. Raises TracksError."""
    options = options or TracksOptions()
    tracks = load_tracks(
        data_path, fps=options.fps, body_length=options.body_length, min_id_probability=options.min_id_probability
    )
    clean = clean_tracks(
        tracks,
        max_gap=options.max_gap,
        smooth=options.smooth,
        subsample=options.subsample,
        min_valid_fraction=options.min_tracked,
    )
    src = tracks.source
    try:
        train_part, test_part = split_train_test(clean, options.holdout)
    except ValueError as e:
        raise TracksError(
            f"Cannot split the tracks from {src} in time ({str(e).rstrip('.')}); "
            "pass another --holdout or a smaller --subsample."
        ) from None
    skip = options.skip_first
    parts = []
    for name, part in (("training", train_part), ("held-out", test_part)):
        if part.positions.shape[0] < skip + 2:
            raise TracksError(
                f"Cannot use the tracks from {src}: the {name} part has {part.positions.shape[0]} "
                f"frames, fewer than {skip + 2}; pass another --holdout or a smaller "
                "--subsample."
            )
        kin = part_kinematics(part.positions, clean.dt, skip, part.breaks)
        if not kin.valid.any():
            raise TracksError(
                f"Cannot use the tracks from {src}: no individual is tracked for {skip + 2} frames "
                f"in a row in the {name} part; raise --max-gap or pass another --holdout."
            )
        parts.append(kin)
    train, test = parts
    if train.n_frames - 1 < options.episode_steps:
        raise TracksError(
            f"Cannot use the tracks from {src}: the training part has {train.n_frames - 1} transitions, "
            f"fewer than one episode of {options.episode_steps} steps; pass a smaller --episode-steps "
            "or --holdout."
        )
    acts = train.actions[train.valid]
    v_max = float(np.percentile(acts[:, 0], options.speed_percentile))
    omega_max = float(np.percentile(np.abs(acts[:, 1]), options.omega_percentile))
    if not (v_max > 0 and omega_max > 0 and math.isfinite(v_max) and math.isfinite(omega_max)):
        raise TracksError(
            f"Cannot use the tracks from {src}: the individuals do not move or turn in the training "
            "part, so no action range can be fitted."
        )
    polygon, arena_source = arena_polygon(clean.setup_points, clean.positions)
    # one time axis for the filling, so an individual absent from a whole part is still placed
    filled = fill_absent(np.concatenate([train.frames, test.frames]), np.concatenate([train.present, test.present]))
    train_starts, _ = _start_frames(train, filled[: train.n_frames], skip)
    test_starts, where = _start_frames(test, filled[train.n_frames :], skip)
    for name, s in (("training", train_starts), ("held-out", test_starts)):
        if s is None:
            raise TracksError(
                f"Cannot use the tracks from {src}: no frame of the {name} part has at least "
                f"{START_MIN_VALID:.0%} of the individuals tracked; raise --max-gap or lower "
                "--min-tracked."
            )
    missing = {
        "raw": tracks.missing_fraction,
        "after_cleaning": float(1.0 - clean.present.mean()),
        "held_out": float(1.0 - test.present.mean()),
    }
    return TracksData(
        clean, train, test, v_max, omega_max, polygon, arena_source, train_starts, test_starts, where, missing
    )


def build_arena(data: TracksData, n_neighbours: int, max_steps: int) -> tuple[Arena, ArenaParams, ArenaParams]:
    """(env, params with training start frames, params with held-out start frames)."""
    speeds = data.train.actions[data.train.valid][:, 0]
    env, params = make_arena(
        data.polygon,
        data.train_starts,
        dt=data.clean.dt,
        v_max=data.v_max,
        omega_max=data.omega_max,
        n_neighbours=n_neighbours,
        max_steps=max_steps,
        expert_speed=float(np.median(speeds)),
    )
    _, test_params = make_arena(
        data.polygon,
        data.test_starts,
        dt=data.clean.dt,
        v_max=data.v_max,
        omega_max=data.omega_max,
        n_neighbours=n_neighbours,
        max_steps=max_steps,
    )
    return env, params, params.replace(starts=test_params.starts)


def park_absent(frames, present, params: ArenaParams) -> np.ndarray:
    """frames [..., N, 5] with absent individuals (present [..., N] False) moved PARK_DIAMETERS arena
    diameters beyond the border's centroid, where no neighbour search or alignment radius reaches."""
    f = np.array(frames, dtype=np.float32)
    far = np.asarray(params.border, np.float64).mean(axis=0) + PARK_DIAMETERS * float(params.world_size)
    f[..., :2] = np.where(np.asarray(present, bool)[..., None], f[..., :2], far.astype(np.float32))
    return f


def part_tracks(kin: PartKinematics) -> list[tuple[int, int, int]]:
    """The part's tracks, (column, start, stop) each (tracks.identity.track_stretches)."""
    return track_stretches(kin.breaks, kin.present)


def track_positions(kin: PartKinematics) -> np.ndarray:
    """Positions [T, J, 2] of the part's tracks, NaN outside each track's stretch: the data as the
    statistics see it (no speed or turn spans a track break)."""
    return split_columns(kin.positions, part_tracks(kin), np.nan)


def observe_part(env: Arena, params: ArenaParams, kin: PartKinematics) -> np.ndarray:
    """Observations [T, N, D] of a part's frames: absent individuals are no one's neighbour and their rows are 0."""
    frames = jnp.asarray(park_absent(kin.frames, kin.present, params))
    obs = np.asarray(jax.jit(env.observe_frames)(frames, params))
    return np.where(kin.present[..., None], obs, 0.0).astype(np.float32)


def episode_windows(n_transitions: int, length: int) -> list[int]:
    """Starts of ceil(n / length) windows of `length` spread evenly over n transitions (none if n < length)."""
    if n_transitions < length:
        return []
    k = math.ceil(n_transitions / length)
    return sorted({int(round(x)) for x in np.linspace(0, n_transitions - length, k)})


def tracks_demos(
    data: TracksData,
    env: Arena,
    params: ArenaParams,
    *,
    episode_steps: int,
    seed: int,
    max_episodes: int | None = None,
    mirror: bool = False,
) -> demos_io.Demonstrations:
    """The training part -> Demonstrations [M, episode_steps, J, ...] in the simulated schema, with a mask.

    One column per track (J >= N: an individual whose identity was lost and re-found has one per
    stretch, tracks.identity; observations are the arena's over the individuals, so a track is no
    one's neighbour outside its stretch). Episodes are windows spread evenly over the part's
    transitions (episode_windows); mask[m, t, j] is the transition's validity (PartKinematics.valid:
    present at t and t + 1 in the same track, past the first skip_first transitions of its run),
    False outside the track's stretch. Masked rows hold zeros. Windows without any valid transition
    are left out. meta n_agents is J. mirror: the episodes, then their left-right reflections
    (tracks.mirror; max_episodes counts the recording's own windows).
    """
    kin = data.train
    tracks = part_tracks(kin)
    obs_all = split_columns(observe_part(env, params, kin), tracks, 0.0)
    box = np.array([data.v_max, data.omega_max])
    a = kin.actions
    acts = np.stack([np.clip(a[..., 0], 0.0, box[0]), np.clip(a[..., 1], -box[1], box[1])], -1)
    valid = split_columns(kin.valid, tracks, False)
    acts = np.where(valid[..., None], split_columns(acts, tracks, 0.0), 0.0)
    states = split_columns(np.where(kin.present[..., None], kin.frames[..., :4], 0.0), tracks, 0.0)
    starts = [w for w in episode_windows(kin.n_frames - 1, episode_steps) if valid[w : w + episode_steps].any()]
    if not starts:
        raise TracksError(
            f"Cannot use the tracks from {data.clean.source}: the training part has {kin.n_frames - 1} transitions, "
            f"fewer than one episode of {episode_steps} steps; pass a smaller --episode-steps or --holdout."
        )
    if max_episodes is not None:
        starts = starts[:max_episodes]
    take = lambda x, shift: np.stack([x[w + shift : w + shift + episode_steps] for w in starts])  # noqa: E731
    m = len(starts)
    trunc = np.zeros((m, episode_steps), bool)
    trunc[:, -1] = True
    meta = demos_io.make_meta(
        scenario=env.name,
        n_agents=len(tracks),
        n_neighbours=env.n_neighbours,
        obs_size=env.obs_size,
        env_params=scalar_params(params),
        seed=seed,
        expert_score=None,
        source="tracks",
    )
    f32 = lambda x: x.astype(np.float32)  # noqa: E731
    demos = demos_io.Demonstrations(
        obs=f32(take(obs_all, 0)),
        actions=f32(take(acts, 0)),
        next_obs=f32(take(obs_all, 1)),
        states=f32(take(states, 0)),
        truncated=trunc,
        meta=meta,
        mask=take(valid, 0),
    )
    return mirror_demos(demos, env.n_neighbours) if mirror else demos
