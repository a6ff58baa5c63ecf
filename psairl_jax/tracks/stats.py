"""Swarm statistics of recordings with absent individuals (NaN positions), for the distributional comparison.

`masked_statistics(pos, dt)` returns the samples of swarm_stats.all_statistics (and equals it when
nothing is missing), computed only from what was observed: a speed needs the individual at t and
t + 1, a turning rate at t, t + 1 and t + 2; the nearest-neighbour distance, polarisation and
milling of a frame are those of the individuals present in it (at least 2).
Axes: T frames, N individuals.
"""

from __future__ import annotations

import numpy as np

from psairl_jax import swarm_stats

MIN_SPEED = 1e-6  # as swarm_stats: slower steps have no defined direction of motion


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _nn_distances(p: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Distance of each present individual to its nearest present other, frames with >= 2 present.

    The columns may be tracks (track_positions: one column per stretch of an individual, so far more
    columns than individuals in a long recording, each mostly absent): each frame's present columns
    are moved to the front first, so the work is [T, K, K] with K the most present in one frame, not
    [T, J, J] with J the columns (3,000 frames of 400 tracks, at most 27 present at once: 19.2 s ->
    0.14 s, the same values; a 60,000-frame school of 30 animals had spent over 13 minutes here)."""
    t, n, _ = p.shape
    k = int(ok.sum(axis=1).max()) if t else 0
    if k < 2:
        return np.zeros(0)
    order = np.argsort(~ok, axis=1, kind="stable")[:, :k]  # [T, K]: present columns first, in column order
    q = np.take_along_axis(p, order[..., None], axis=1)  # [T, K, 2]
    m = np.take_along_axis(ok, order, axis=1)  # [T, K]
    near = np.full((t, k), np.nan)
    chunk = max(1, 2_000_000 // (k * k))  # bounds the [chunk, K, K] work array
    eye = np.eye(k, dtype=bool)
    for s in range(0, t, chunk):
        qs, ms = q[s : s + chunk], m[s : s + chunk]
        dist = np.linalg.norm(qs[:, :, None, :] - qs[:, None, :, :], axis=-1)
        pair = ms[:, :, None] & ms[:, None, :] & ~eye
        near[s : s + chunk] = np.where(pair, dist, np.inf).min(axis=-1)
    out = np.full((t, n), np.nan)
    np.put_along_axis(out, order, np.where(m, near, np.nan), axis=1)
    keep = ok & np.isfinite(out)
    return out[keep]


def _milling(mid: np.ndarray, heads: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """swarm_stats.milling over the individuals marked ok [T, N] of each frame."""
    w = ok.astype(np.float64)
    count = w.sum(axis=1, keepdims=True)
    centre = np.nansum(np.where(ok[..., None], mid, 0.0), axis=1, keepdims=True) / np.maximum(count, 1)[..., None]
    r = np.where(ok[..., None], mid - centre, 0.0)
    norm = np.linalg.norm(r, axis=-1)
    scale = np.maximum(np.max(norm, axis=1, keepdims=True), 1.0)
    use = ok & (norm > 1e-12 * scale)
    safe = np.where(use, norm, 1.0)
    cross = np.where(use, (r[..., 0] * np.sin(heads) - r[..., 1] * np.cos(heads)) / safe, 0.0)
    k = use.sum(axis=1)
    return np.abs(np.divide(cross.sum(axis=1), k, out=np.zeros(len(k)), where=k > 0))


def masked_statistics(pos, dt: float) -> dict[str, np.ndarray]:
    """{statistic: 1-D sample} of positions pos [T >= 2, N >= 2, 2], NaN where an individual is absent.

    Keys as swarm_stats.STATISTICS; with no NaN the samples equal swarm_stats.all_statistics(pos, dt).
    Frames with fewer than 2 individuals (2 moving ones, for polarisation and milling) give none.
    """
    p = np.asarray(pos, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 2 or p.shape[0] < 2:
        raise ValueError(f"pos must have shape [T >= 2, N, 2], got {p.shape}.")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt}.")
    ok = np.isfinite(p).all(axis=-1)
    if ok.all():
        return swarm_stats.all_statistics(p, dt)
    filled = np.where(ok[..., None], p, 0.0)
    d = filled[1:] - filled[:-1]
    step = ok[1:] & ok[:-1]  # [T-1, N]
    speed = np.linalg.norm(d, axis=-1) / dt
    heads = np.arctan2(d[..., 1], d[..., 0])
    moving = step & (speed > MIN_SPEED)
    rate = _wrap(np.diff(heads, axis=0)) / dt
    frames = step.sum(axis=1) >= 2
    w = step.astype(np.float64)
    cnt = np.maximum(w.sum(axis=1), 1.0)
    polar = np.hypot((np.cos(heads) * w).sum(axis=1) / cnt, (np.sin(heads) * w).sum(axis=1) / cnt)
    mill = _milling(filled[:-1] + 0.5 * d, heads, step)
    return {
        "speed": speed[step],
        "turning_rate": rate[moving[1:] & moving[:-1]],
        "nn_distance": _nn_distances(filled, ok),
        "polarisation": polar[frames],
        "milling": mill[frames],
    }


def pooled_statistics(trajectories, dt: float) -> dict[str, np.ndarray]:
    """{statistic: 1-D sample} pooled over a list of trajectories [T, N, 2] (T >= 2; NaN where absent),
    non-finite values dropped: the samples the tracks job compares (its `statistics`)."""
    pooled: dict[str, list] = {k: [] for k in swarm_stats.STATISTICS}
    for pos in trajectories:
        if pos.shape[0] < 2:
            continue
        for k, v in masked_statistics(pos, dt).items():
            pooled[k].append(np.asarray(v, np.float64))
    out = {}
    for k, parts in pooled.items():
        a = np.concatenate(parts) if parts else np.zeros(0)
        out[k] = a[np.isfinite(a)]
    return out
