"""Synthetic tracked schools with missing detections, for tests and scale checks (nothing is downloaded).

    rec = synthetic_school(n_animals=60, n_frames=600, fps=30.0, seed=0)   # idtracker.ai-style dict
    pos = knock_out(rec["trajectories"], np.random.default_rng(1), fraction=0.06)
    python -m psairl_jax.tracks.synthetic --animals 80 --frames 600 --missing 0.06 --out school.npy

The school follows a simple zonal rule in a circular tank (units: body lengths and seconds):
repulsion within 1, alignment within 4, attraction within 10 body lengths, a turn away from the wall
within 4 body lengths of it, a bounded turning rate, and noisy speeds around 2 body lengths per
second. Detections are then knocked out at random frames and in long runs (occlusions).
Axes: T frames, N animals.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

TANK_RADIUS = 25.0


def _zone_mean(dist, lo: float, hi: float, v):
    """Mean over j of v [N, N, 2] where lo <= dist [N, N] < hi (zero where none)."""
    w = ((dist >= lo) & (dist < hi))[..., None].astype(np.float64)
    return (w * v).sum(1) / np.maximum(w.sum(1), 1.0)


def synthetic_school(
    n_animals: int = 60, n_frames: int = 600, fps: float = 30.0, seed: int = 0, missing: float = 0.0
) -> dict:
    """An idtracker.ai-style dict: trajectories [T, N, 2] (NaN where knocked out, `missing` of them),
    frames_per_second, body_length (1: positions are in body lengths) and setup_points['border']."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    r = TANK_RADIUS * np.sqrt(rng.uniform(0.0, 0.25, n_animals))
    a = rng.uniform(-np.pi, np.pi, n_animals)
    pos = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    heading = rng.uniform(-np.pi, np.pi, n_animals)
    speed = np.full(n_animals, 2.0)
    out = np.empty((n_frames, n_animals, 2))
    eye = np.eye(n_animals, dtype=bool)
    for t in range(n_frames):
        out[t] = pos
        d = pos[None, :, :] - pos[:, None, :]  # [N, N, 2]: j - i
        dist = np.where(eye, np.inf, np.linalg.norm(d, axis=-1))
        unit = np.stack([np.cos(heading), np.sin(heading)], -1)
        towards = d / np.maximum(dist, 1e-9)[..., None]
        rep = -_zone_mean(dist, 0.0, 1.0, towards)
        ali = _zone_mean(dist, 0.0, 4.0, np.broadcast_to(unit[None], towards.shape))
        att = _zone_mean(dist, 1.0, 10.0, towards)
        desired = unit + 3.0 * rep + 1.0 * ali + 0.6 * att
        rad = np.linalg.norm(pos, axis=-1, keepdims=True)
        near_wall = (TANK_RADIUS - rad) < 4.0
        desired = np.where(near_wall, desired - 3.0 * pos / np.maximum(rad, 1e-9), desired)
        turn = np.angle(np.exp(1j * (np.arctan2(desired[:, 1], desired[:, 0]) - heading)))
        omega = np.clip(3.0 * turn + rng.normal(0.0, 1.5, n_animals), -6.0, 6.0)
        heading = np.angle(np.exp(1j * (heading + omega * dt)))
        speed = np.clip(speed + 1.5 * (2.0 - speed) * dt + rng.normal(0.0, 0.6, n_animals) * np.sqrt(dt), 0.2, 5.0)
        pos = pos + (speed * dt)[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
        rad = np.linalg.norm(pos, axis=-1, keepdims=True)
        pos = np.where(rad > TANK_RADIUS, pos * (TANK_RADIUS / rad), pos)
    if missing > 0:
        out = knock_out(out, rng, missing)
    angles = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
    border = (TANK_RADIUS + 0.5) * np.stack([np.cos(angles), np.sin(angles)], -1)
    return {
        "trajectories": out,
        "frames_per_second": float(fps),
        "body_length": 1.0,
        "setup_points": {"border": border},
    }


def knock_out(
    positions, rng: np.random.Generator, fraction: float, run_share: float = 0.5, run_lengths: tuple[int, int] = (8, 60)
) -> np.ndarray:
    """positions [T, N, 2] with about `fraction` of the detections set to NaN: `run_share` of them in
    runs of run_lengths frames (an animal lost for a while), the rest at single random frames."""
    pos = np.array(positions, dtype=np.float64)
    t, n = pos.shape[:2]
    before = np.isnan(pos[..., 0])
    gone = before.copy()
    target = int(round(fraction * t * n))
    while (gone & ~before).sum() < run_share * target:
        length = int(rng.integers(run_lengths[0], run_lengths[1] + 1))
        start, who = int(rng.integers(0, max(1, t - length))), int(rng.integers(0, n))
        gone[start : start + length, who] = True
    left = np.flatnonzero(~gone.ravel())
    extra = min(max(0, target - int((gone & ~before).sum())), left.size)
    gone.ravel()[rng.choice(left, size=extra, replace=False)] = True
    pos[gone] = np.nan
    return pos


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m psairl_jax.tracks.synthetic", description=__doc__.split("\n\n")[0])
    p.add_argument("--animals", type=int, default=60)
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--missing", type=float, default=0.06, help="fraction of detections knocked out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the .npy file to write (an idtracker.ai-style dict)")
    args = p.parse_args(argv)
    if args.animals < 2 or args.frames < 3 or not 0.0 <= args.missing < 1.0 or not args.fps > 0:
        print("error: need --animals >= 2, --frames >= 3, --fps > 0 and --missing in [0, 1)", file=sys.stderr)
        return 2
    rec = synthetic_school(args.animals, args.frames, args.fps, args.seed, args.missing)
    np.save(args.out, rec, allow_pickle=True)
    gone = float(np.isnan(rec["trajectories"][..., 0]).mean())
    print(f"wrote {args.out}: {args.frames} frames x {args.animals} animals, {gone:.1%} of the detections missing")
    return 0


if __name__ == "__main__":
    sys.exit(main())
