"""Unicycle kinematics of tracked positions: finite differences and their exact re-integration."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from psairl_jax.tracks.core import mask_runs


def wrap_angle(a):
    """Wrap angles to [-pi, pi) (numpy; same convention as envs.swarm.wrap_angle)."""
    return np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi


def tracks_to_kinematics(positions, dt: float, *, min_speed: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Finite-difference unicycle states and actions of one fully valid segment.

    positions [T, N, 2] (no NaN: take one CleanTracks segment at a time), dt > 0 seconds per frame.
    Returns states [T-1, N, 4] = (x, y, heading, speed) and actions [T-1, N, 2] = (v, omega).

    For t = 0 .. T-2 the displacement d_t = p_{t+1} - p_t gives the speed v_t = |d_t| / dt and the
    heading phi_t = atan2(d_t) wrapped to [-pi, pi); while v_t <= min_speed the previous heading is
    kept (before the first move, the first move's heading is used; 0 if an individual never moves).

    Convention (the environment's EnvState at frame t holds the heading and speed of the move
    that brought the agent to p_t, and its step turns first, then moves along the new heading):
        states[t]  = (x_t, y_t, phi_{t-1}, v_{t-1})        with phi_{-1} := phi_0, v_{-1} := v_0
        actions[t] = (v_t, omega_t),  omega_t = wrap(phi_t - phi_{t-1}) / dt   (so omega_0 = 0)
    One semi-implicit Euler step of length dt from states[t] with actions[t],
        phi <- phi_{t-1} + omega_t dt = phi_t;   p <- p_t + v_t (cos phi, sin phi) dt = p_{t+1},
    lands exactly on the next frame, so integrate_unicycle(positions[0], states[0, :, 2], actions, dt)
    reproduces positions (up to rounding, and up to 2 min_speed dt per held-heading step).
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 2 or p.shape[0] < 2:
        raise ValueError(f"positions must have shape [T >= 2, N, 2], got {p.shape}.")
    if not np.isfinite(p).all():
        raise ValueError("positions contain NaN or inf; convert one valid segment (CleanTracks.segments()) at a time.")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and positive, got {dt!r}.")
    d = p[1:] - p[:-1]  # [T-1, N, 2]
    v = np.hypot(d[..., 0], d[..., 1]) / dt  # [T-1, N]
    raw = np.arctan2(d[..., 1], d[..., 0])
    moving = v > min_speed
    steps = np.arange(v.shape[0])[:, None]
    last = np.maximum.accumulate(np.where(moving, steps, -1), axis=0)  # last moving step so far
    first = np.argmax(moving, axis=0)  # first moving step (0 if none)
    last = np.where(last < 0, first[None], last)
    phi = np.where(moving.any(axis=0)[None], np.take_along_axis(raw, last, axis=0), 0.0)
    phi = wrap_angle(phi)
    phi_prev = np.concatenate([phi[:1], phi[:-1]], axis=0)
    v_prev = np.concatenate([v[:1], v[:-1]], axis=0)
    omega = wrap_angle(phi - phi_prev) / dt
    states = np.stack([p[:-1, :, 0], p[:-1, :, 1], phi_prev, v_prev], axis=-1)
    actions = np.stack([v, omega], axis=-1)
    return states, actions


def integrate_unicycle(p0, phi0, actions, dt: float) -> np.ndarray:
    """Re-integrate unicycle actions with the environment's semi-implicit Euler step (one sub-step).

    p0 [N, 2] start positions, phi0 [N] heading before the first step, actions [T, N, 2] = (v, omega).
    Each step turns first, then moves along the new heading:
        phi <- phi + omega dt;   p <- p + v (cos phi, sin phi) dt
    (no walls). Returns positions [T+1, N, 2], positions[0] = p0.
    """
    p0 = np.asarray(p0, dtype=np.float64)
    a = np.asarray(actions, dtype=np.float64)
    # heading after each step, then the move along it
    phi = np.asarray(phi0, dtype=np.float64)[None] + np.cumsum(a[..., 1] * dt, axis=0)
    step = (a[..., 0] * dt)[..., None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    return np.concatenate([p0[None], p0[None] + np.cumsum(step, axis=0)], axis=0)


def segment_frames(positions, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle frames [L, N, 5] and actions [L-1, N, 2] of a fully tracked stretch positions [L, N, 2].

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


@dataclasses.dataclass(frozen=True)
class PartKinematics:
    """Kinematics of a stretch of recording in which individuals may be absent.

    positions [T, N, 2] (NaN where absent); frames [T, N, 5] (x, y, phi, v, omega) as in
    segment_frames, zero where absent; present [T, N]: the individual has a position and a heading
    there; actions [T-1, N, 2] (v_t, omega_t) taking frame t to t + 1, zero where not valid;
    valid [T-1, N]: transition t is a measured one (the individual is present at t and t + 1, in
    the same run of detections, at least `skip_first` frames into it). breaks [T, N] bool or None:
    the track breaks (tracks.identity) that cut the runs.
    """

    positions: np.ndarray
    frames: np.ndarray
    present: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    breaks: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]


def part_kinematics(positions, dt: float, skip_first: int = 2, breaks=None) -> PartKinematics:
    """Per-individual kinematics of positions [T >= 2, N, 2] with NaN where an individual is absent.

    Each run of consecutive detections of an individual is differenced on its own (segment_frames),
    so no velocity spans a gap; a track break (breaks [T, N] bool, True where a new track starts)
    cuts a run in two, so none spans a break either. A lone detection (a run of one frame) has no heading and counts as
    absent. The first `skip_first` transitions of a run are not valid: their previous heading and
    turning rate are conventions of the finite differences, not measurements.
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 2 or p.shape[0] < 2:
        raise ValueError(f"positions must have shape [T >= 2, N, 2], got {p.shape}.")
    t, n = p.shape[:2]
    frames, present = np.zeros((t, n, 5)), np.zeros((t, n), bool)
    actions, valid = np.zeros((t - 1, n, 2)), np.zeros((t - 1, n), bool)
    known = np.isfinite(p).all(axis=-1)
    cut = np.zeros((t, n), bool) if breaks is None else np.asarray(breaks, bool)
    if cut.shape != (t, n):
        raise ValueError(f"breaks must have shape [T, N] = {(t, n)}, got {cut.shape}.")
    for i in range(n):
        runs = mask_runs(known[:, i])
        for b in np.flatnonzero(cut[:, i]):  # a break inside a run splits it
            runs = [r for s, e in runs for r in (((s, b), (b, e)) if s < b < e else ((s, e),))]
        for s, e in runs:
            if e - s < 2:
                continue
            f, a = segment_frames(p[s:e, i : i + 1], dt)
            frames[s:e, i], actions[s : e - 1, i], present[s:e, i] = f[:, 0], a[:, 0], True
            valid[s + skip_first : e - 1, i] = True
    return PartKinematics(
        np.where(present[..., None], p, np.nan), frames, present, actions, valid, None if breaks is None else cut.copy()
    )


def fill_absent(frames, present) -> np.ndarray:
    """frames [T, N, F] with each absent entry (present [T, N] False) replaced by the same individual's
    frame at the nearest time it is present (the earlier one on ties); a new array.

    Used for start configurations only: a simulation needs every individual somewhere, and an
    undetected animal is most likely near where it was last seen. Individuals never present keep
    their (zero) rows.
    """
    out = np.array(frames, dtype=np.float64)
    ok = np.asarray(present, bool)
    times = np.arange(out.shape[0])
    for i in range(out.shape[1]):
        seen = np.flatnonzero(ok[:, i])
        if seen.size == 0 or seen.size == len(times):
            continue
        hi = np.clip(np.searchsorted(seen, times), 0, seen.size - 1)
        lo = np.clip(hi - 1, 0, seen.size - 1)
        nearest = np.where(np.abs(seen[lo] - times) <= np.abs(seen[hi] - times), seen[lo], seen[hi])
        out[:, i] = out[nearest, i]
    return out
