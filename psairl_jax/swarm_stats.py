"""Swarm statistics in numpy, for comparing simulated rollouts with real (tracked) swarms.

Axis names: T time steps, N agents. Positions are ``pos [T, N, 2]``, headings ``headings [T, N]``
in radians (counter-clockwise from the +x axis), ``dt`` is the time between frames in seconds.
Inputs may be numpy or jax arrays; every result is a numpy array (or a float).

Functions that use displacements accept an optional keyword ``box``: the side length of a
periodic (torus) world, a float or ``(Lx, Ly)``; displacements then use the minimum image, so a
wrap-around is not mistaken for a long jump. ``box=None`` (default) means an unbounded plane or
walls.

The distribution-level comparison is :func:`compare`, which scores each method by the exact 1-D
Wasserstein-1 distance (:func:`wasserstein_1d`) between its statistic and the real one, then
divides by a baseline method's distance (``"random"`` by default), so the baseline scores 1 and
lower is better.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = [
    "speeds",
    "turning_rates",
    "nearest_neighbour_distances",
    "polarisation",
    "milling",
    "headings_from_positions",
    "wasserstein_1d",
    "compare",
    "all_statistics",
    "STATISTICS",
]

STATISTICS = ("speed", "turning_rate", "nn_distance", "polarisation", "milling")

# Frames whose step length is below this (in position units per second) have no defined
# direction of motion and are skipped by turning_rates.
_MIN_SPEED = 1e-6


def _positions(pos, min_t: int = 1, min_n: int = 1) -> np.ndarray:
    p = np.asarray(pos, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 2:
        raise ValueError(f"pos must have shape [T, N, 2], got {p.shape}.")
    if p.shape[0] < min_t:
        raise ValueError(f"pos needs at least {min_t} time steps, got {p.shape[0]}.")
    if p.shape[1] < min_n:
        raise ValueError(f"pos needs at least {min_n} agents, got {p.shape[1]}.")
    return p


def _headings(headings) -> np.ndarray:
    h = np.asarray(headings, dtype=np.float64)
    if h.ndim != 2:
        raise ValueError(f"headings must have shape [T, N], got {h.shape}.")
    if h.shape[1] < 1:
        raise ValueError("headings needs at least one agent.")
    return h


def _dt(dt) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive finite number, got {dt}.")
    return dt


def _min_image(d: np.ndarray, box) -> np.ndarray:
    """Displacements d [..., 2]; minimum image on a periodic box of side(s) ``box``."""
    if box is None:
        return d
    size = np.broadcast_to(np.asarray(box, dtype=np.float64), (2,))
    if not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ValueError(f"box must be a positive side length or (Lx, Ly), got {box}.")
    return d - size * np.round(d / size)


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _steps(pos, box) -> np.ndarray:
    """Displacements between consecutive frames, [T-1, N, 2]."""
    p = _positions(pos, min_t=2)
    return _min_image(np.diff(p, axis=0), box)


def speeds(pos, dt, *, box=None) -> np.ndarray:
    """Speeds |p[t+1] - p[t]| / dt of every agent and step, flattened.

    pos [T, N, 2] (T >= 2), dt > 0. Returns [(T-1) * N], time-major.
    """
    dt = _dt(dt)
    return (np.linalg.norm(_steps(pos, box), axis=-1) / dt).reshape(-1)


def headings_from_positions(pos, *, box=None) -> np.ndarray:
    """Direction of motion atan2(dy, dx) of each step, in (-pi, pi].

    pos [T, N, 2] (T >= 2). Returns [T-1, N]. A step of zero length gives 0 (atan2(0, 0)).
    """
    d = _steps(pos, box)
    return np.arctan2(d[..., 1], d[..., 0])


def turning_rates(pos, dt, *, box=None, min_speed: float = _MIN_SPEED) -> np.ndarray:
    """Signed turning rate of the direction of motion, in radians per second.

    For each agent and each pair of consecutive steps, the change of the step direction,
    wrapped to [-pi, pi), divided by dt (positive = counter-clockwise). Pairs where either step is
    slower than ``min_speed`` (no defined direction) are skipped.
    pos [T, N, 2], dt > 0. Returns a 1-D array of at most (T-2) * N values (empty when T < 3).
    """
    dt = _dt(dt)
    d = _steps(pos, box)
    moving = np.linalg.norm(d, axis=-1) / dt > min_speed  # [T-1, N]
    ang = np.arctan2(d[..., 1], d[..., 0])
    rate = _wrap(np.diff(ang, axis=0)) / dt  # [T-2, N]
    keep = moving[1:] & moving[:-1]
    return rate[keep]


def nearest_neighbour_distances(pos, *, box=None) -> np.ndarray:
    """Distance from every agent to its nearest other agent, every frame.

    pos [T, N, 2] with N >= 2. Returns [T * N], time-major.
    """
    p = _positions(pos, min_n=2)
    t, n, _ = p.shape
    out = np.empty((t, n))
    chunk = max(1, 2_000_000 // (n * n))  # bounds the [chunk, N, N] work array
    eye = np.eye(n, dtype=bool)
    for s in range(0, t, chunk):
        q = p[s : s + chunk]
        d = _min_image(q[:, :, None, :] - q[:, None, :, :], box)
        dist = np.linalg.norm(d, axis=-1)
        dist[:, eye] = np.inf
        out[s : s + chunk] = dist.min(axis=-1)
    return out.reshape(-1)


def polarisation(headings) -> np.ndarray:
    """Order parameter (paper eq. 13): |mean over agents of the unit heading vector|, in [0, 1].

    headings [T, N] radians. Returns [T]; 1 when all agents are aligned.
    """
    h = _headings(headings)
    return np.hypot(np.cos(h).mean(axis=1), np.sin(h).mean(axis=1))


def milling(pos, headings) -> np.ndarray:
    """Rotation (milling) order parameter |mean_i (r_i x u_i)|, in [0, 1].

    r_i is the unit vector from the group centroid to agent i, u_i the unit heading of agent i
    and x the z component of the 2-D cross product. 1 when all agents circle the centroid the
    same way, 0 for radial or aligned motion. Agents sitting on the centroid are left out of the
    mean (a frame with no other agent gives 0). Positions are taken as given (no periodic wrap).
    pos [T, N, 2], headings [T, N]. Returns [T].
    """
    p = _positions(pos)
    h = _headings(headings)
    if h.shape != p.shape[:2]:
        raise ValueError(f"headings must have shape {p.shape[:2]} to match pos, got {h.shape}.")
    r = p - p.mean(axis=1, keepdims=True)
    norm = np.linalg.norm(r, axis=-1)
    scale = np.maximum(np.max(norm, axis=1, keepdims=True), 1.0)
    ok = norm > 1e-12 * scale
    safe = np.where(ok, norm, 1.0)
    cross = (r[..., 0] * np.sin(h) - r[..., 1] * np.cos(h)) / safe
    count = ok.sum(axis=1)
    total = np.where(ok, cross, 0.0).sum(axis=1)
    return np.abs(np.divide(total, count, out=np.zeros_like(total), where=count > 0))


def _sample(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D sample, got shape {a.shape}.")
    if a.size == 0:
        raise ValueError(f"{name} is empty; the Wasserstein distance needs at least one value.")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values; drop them first.")
    return a


def wasserstein_1d(a, b) -> float:
    """Exact Wasserstein-1 distance between the empirical distributions of samples a and b.

    a [n], b [m] (sizes may differ), equal weights per value. Computed as the integral of
    |F_a(x) - F_b(x)| over x, where F are the empirical CDFs (equivalently the L1 distance
    between the quantile functions): both CDFs are piecewise constant between the pooled sorted
    values, so the integral is an exact finite sum.
    """
    a = np.sort(_sample("a", a))
    b = np.sort(_sample("b", b))
    pooled = np.sort(np.concatenate([a, b]))
    widths = np.diff(pooled)
    left = pooled[:-1]
    cdf_a = np.searchsorted(a, left, side="right") / a.size
    cdf_b = np.searchsorted(b, left, side="right") / b.size
    return float(np.sum(np.abs(cdf_a - cdf_b) * widths))


def compare(
    real: Mapping[str, object],
    sims: Mapping[str, Mapping[str, object]],
    baseline: str = "random",
):
    """Score simulated statistics against real ones, relative to a baseline method.

    real: {stat: 1-D sample} from the real swarm. sims: {method: {stat: 1-D sample}}; every method
    must provide every statistic in ``real``. For each method and statistic the distance is
    ``wasserstein_1d(sim, real)``; the normalised score divides it by the baseline method's
    distance on the same statistic, so the baseline scores exactly 1 and lower is better. When the
    baseline's distance is 0 the score is 1 for a method that also matches exactly and inf
    otherwise.

    Returns (distances {method: {stat: float}}, normalised {method: {stat: float}},
    mean_normalised {method: float}, the mean of a method's normalised scores).
    """
    if not real:
        raise ValueError("real must contain at least one statistic.")
    if baseline not in sims:
        raise ValueError(f"baseline method {baseline!r} is not among the methods {sorted(sims)}.")
    stats = list(real)
    for method, per in sims.items():
        missing = [s for s in stats if s not in per]
        if missing:
            raise ValueError(f"method {method!r} lacks the statistics {missing}.")

    distances = {method: {s: wasserstein_1d(per[s], real[s]) for s in stats} for method, per in sims.items()}
    base = distances[baseline]
    normalised: dict[str, dict[str, float]] = {}
    for method, dist in distances.items():
        normalised[method] = {}
        for s in stats:
            if method == baseline:
                value = 1.0
            elif base[s] > 0:
                value = dist[s] / base[s]
            else:
                value = 1.0 if dist[s] == 0 else float("inf")
            normalised[method][s] = float(value)
    mean_normalised = {m: float(np.mean(list(v.values()))) for m, v in normalised.items()}
    return distances, normalised, mean_normalised


def all_statistics(pos, dt, *, box=None) -> dict[str, np.ndarray]:
    """All swarm statistics of one trajectory, as 1-D samples for :func:`compare`.

    pos [T, N, 2] with T >= 2 and N >= 2, dt > 0. Headings are the directions of motion
    (:func:`headings_from_positions`), paired with the step midpoints for milling. Returns
    {"speed": [(T-1)*N], "turning_rate": [<= (T-2)*N], "nn_distance": [T*N],
    "polarisation": [T-1], "milling": [T-1]}.
    """
    p = _positions(pos, min_t=2, min_n=2)
    d = _steps(p, box)
    mid = p[:-1] + 0.5 * d
    heads = np.arctan2(d[..., 1], d[..., 0])
    return {
        "speed": speeds(p, dt, box=box),
        "turning_rate": turning_rates(p, dt, box=box),
        "nn_distance": nearest_neighbour_distances(p, box=box),
        "polarisation": polarisation(heads),
        "milling": milling(mid, heads),
    }
