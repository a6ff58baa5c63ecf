"""Synthetic tracked schools from known interaction rules, with missing detections (nothing is downloaded).

    rec = synthetic_school(n_animals=60, n_frames=600, seed=0)              # zonal model, idtracker.ai-style dict
    rec = synthetic_school(30, 6000, model="fov", missing=0.05)             # the second model
    pos = knock_out(rec["trajectories"], np.random.default_rng(1), fraction=0.06)
    xy = model_rollout(MODELS["zonal"], starts, n_steps=40, dt=1 / 15, seed=0)  # the rule itself, from frames
    python -m psairl_jax.tracks.synthetic --model fov --animals 80 --frames 600 --missing 0.05 --out school.npy

Two models that differ in kind (units: body lengths and seconds; the turning rate relaxes toward a
desired direction with gain 3 /s, plus noise, bounded; the speed is an Ornstein-Uhlenbeck process):
- "zonal" (30 fps, round tank of radius 25): repulsion within 1, alignment with the headings of the
  neighbours within 4, attraction toward those between 1 and 10 body lengths, all around the animal;
  a turn away from the wall within 4 body lengths of it; speeds around 2 body lengths per second.
- "fov" (20 fps, rectangular tank 60 x 30): attraction and repulsion only, no alignment term:
  repulsion from the neighbours within 1.5 and attraction toward those between 1.5 and 8 body
  lengths, only those inside a 270-degree field of view (the 90 degrees behind the animal are
  blind); walls avoided within 3 body lengths; slower (1.5 body lengths per second), noisier turns.
Detections are then knocked out at random frames and in long runs (occlusions). `model_rollout` and
`model_turns` run the generating rule itself from given frames: the noise floor of any method that
imitates it. Axes: T frames, N animals, B batch (start frames, or focal animals).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

import numpy as np

TANK_RADIUS = 25.0  # the zonal model's tank


@dataclasses.dataclass(frozen=True)
class SchoolModel:
    """An interaction rule. Radii in body lengths; fov: the visual field in radians (2 pi: all around);
    tank "circle" (size = (radius,)) or "rectangle" (size = (width, height), centred on 0)."""

    name: str
    fps: float
    tank: str
    size: tuple
    repulsion: float
    alignment: float  # 0: no alignment term
    attraction: float
    w_repulsion: float
    w_alignment: float
    w_attraction: float
    fov: float
    wall_range: float
    w_wall: float
    turn_gain: float = 3.0
    turn_noise: float = 1.5
    omega_max: float = 6.0
    speed_mean: float = 2.0
    speed_relax: float = 1.5
    speed_noise: float = 0.6
    speed_range: tuple = (0.2, 5.0)

    def border(self) -> np.ndarray:
        """[P, 2] outline of the tank, just outside the positions (idtracker.ai's setup_points['border'])."""
        if self.tank == "circle":
            a = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
            return (self.size[0] + 0.5) * np.stack([np.cos(a), np.sin(a)], -1)
        w, h = self.size[0] / 2 + 0.5, self.size[1] / 2 + 0.5
        return np.array([[-w, -h], [w, -h], [w, h], [-w, h]])


MODELS = {
    "zonal": SchoolModel("zonal", 30.0, "circle", (TANK_RADIUS,), 1.0, 4.0, 10.0, 3.0, 1.0, 0.6, 2.0 * np.pi, 4.0, 3.0),
    "fov": SchoolModel(
        "fov",
        20.0,
        "rectangle",
        (60.0, 30.0),
        1.5,
        0.0,
        8.0,
        2.0,
        0.0,
        1.0,
        1.5 * np.pi,
        3.0,
        3.0,
        turn_noise=2.0,
        speed_mean=1.5,
    ),
}


def _zone_mean(dist, lo: float, hi: float, v):
    """Mean over j of v [..., N, N, 2] where lo <= dist [..., N, N] < hi (zero where none)."""
    w = ((dist >= lo) & (dist < hi))[..., None].astype(np.float64)
    return (w * v).sum(-2) / np.maximum(w.sum(-2), 1.0)


def _wall_push(model: SchoolModel, pos):
    """[..., N, 2]: w_wall times the inward direction(s) of the walls closer than wall_range."""
    if model.tank == "circle":
        rad = np.linalg.norm(pos, axis=-1, keepdims=True)
        near = (model.size[0] - rad) < model.wall_range
        return np.where(near, -model.w_wall * pos / np.maximum(rad, 1e-9), 0.0)
    half = np.array(model.size, np.float64) / 2
    push = (half - pos < model.wall_range).astype(np.float64) - (pos + half < model.wall_range)
    return -model.w_wall * push


def _keep_inside(model: SchoolModel, pos):
    if model.tank == "circle":
        rad = np.linalg.norm(pos, axis=-1, keepdims=True)
        return np.where(rad > model.size[0], pos * (model.size[0] / np.maximum(rad, 1e-12)), pos)
    half = np.array(model.size, np.float64) / 2
    return np.clip(pos, -half, half)


def model_step(model: SchoolModel, pos, heading, speed, dt: float, rng: np.random.Generator | None, neighbours=None):
    """One step of the rule: pos [..., N, 2], heading, speed [..., N] -> (pos, heading, speed, omega).

    rng None: no noise (the rule's own choice). Each step turns first, then moves (as the arena).
    neighbours: (positions [..., N, 2], headings [..., N]) the animals react to in place of one
    another (animal i ignores neighbour i: itself), e.g. replayed ones; None: each other."""
    n = pos.shape[-2]
    pos_j, heading_j = (pos, heading) if neighbours is None else neighbours
    d = pos_j[..., None, :, :] - pos[..., :, None, :]  # [..., N, N, 2]: j - i
    dist = np.linalg.norm(d, axis=-1)
    dist = np.where(np.eye(n, dtype=bool), np.inf, dist)
    unit = np.stack([np.cos(heading), np.sin(heading)], -1)
    towards = d / np.maximum(dist, 1e-9)[..., None]
    if model.fov < 2.0 * np.pi:  # neighbours in the blind cone behind are not seen
        cos_b = np.sum(towards * unit[..., :, None, :], axis=-1)
        dist = np.where(cos_b >= np.cos(model.fov / 2), dist, np.inf)
    desired = unit - model.w_repulsion * _zone_mean(dist, 0.0, model.repulsion, towards)
    if model.alignment > 0:
        unit_j = np.stack([np.cos(heading_j), np.sin(heading_j)], -1)
        aligned = np.broadcast_to(unit_j[..., None, :, :], towards.shape)
        desired = desired + model.w_alignment * _zone_mean(dist, 0.0, model.alignment, aligned)
    desired = desired + model.w_attraction * _zone_mean(dist, model.repulsion, model.attraction, towards)
    desired = desired + _wall_push(model, pos)
    turn = np.angle(np.exp(1j * (np.arctan2(desired[..., 1], desired[..., 0]) - heading)))
    noise = 0.0 if rng is None else rng.normal(0.0, model.turn_noise, heading.shape)
    omega = np.clip(model.turn_gain * turn + noise, -model.omega_max, model.omega_max)
    heading = np.angle(np.exp(1j * (heading + omega * dt)))
    kick = 0.0 if rng is None else rng.normal(0.0, model.speed_noise, speed.shape) * np.sqrt(dt)
    speed = np.clip(speed + model.speed_relax * (model.speed_mean - speed) * dt + kick, *model.speed_range)
    pos = pos + (speed * dt)[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    return _keep_inside(model, pos), heading, speed, omega


def _model(model) -> SchoolModel:
    if isinstance(model, SchoolModel):
        return model
    if model not in MODELS:
        raise ValueError(f"unknown school model {model!r}; choose one of {', '.join(MODELS)}")
    return MODELS[model]


def synthetic_school(
    n_animals: int = 60,
    n_frames: int = 600,
    fps: float | None = None,
    seed: int = 0,
    missing: float = 0.0,
    model: str | SchoolModel = "zonal",
) -> dict:
    """An idtracker.ai-style dict: trajectories [T, N, 2] (NaN where knocked out, `missing` of them),
    frames_per_second (the model's own unless fps is given), body_length (1: positions are in body
    lengths) and setup_points['border'] (the tank)."""
    m = _model(model)
    fps = m.fps if fps is None else float(fps)
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    if m.tank == "circle":
        r = m.size[0] * np.sqrt(rng.uniform(0.0, 0.25, n_animals))
        a = rng.uniform(-np.pi, np.pi, n_animals)
        pos = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    else:  # the middle half of the tank in each direction
        pos = rng.uniform(-0.25, 0.25, (n_animals, 2)) * np.array(m.size)
    heading = rng.uniform(-np.pi, np.pi, n_animals)
    speed = np.full(n_animals, m.speed_mean)
    out = np.empty((n_frames, n_animals, 2))
    for t in range(n_frames):
        out[t] = pos
        pos, heading, speed, _ = model_step(m, pos, heading, speed, dt, rng)
    if missing > 0:
        out = knock_out(out, rng, missing)
    return {
        "trajectories": out,
        "frames_per_second": float(fps),
        "body_length": 1.0,
        "setup_points": {"border": m.border()},
    }


def substeps_for(model: SchoolModel, dt: float) -> int:
    """Model steps (of 1 / model.fps) per data step dt; dt must be a whole number of them."""
    k = dt * model.fps
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise ValueError(f"dt = {dt:g} s is not a whole number of the {model.name} model's steps (1/{model.fps:g} s)")
    return int(round(k))


def model_rollout(model, starts, n_steps: int, dt: float, seed: int) -> np.ndarray:
    """Positions [F, n_steps + 1, N, 2] of the rule (with its noise) run from start frames starts
    [F, N, >= 4] = (x, y, phi, v, ...) for n_steps data steps of dt (each substeps_for model steps)."""
    m = _model(model)
    s = np.asarray(starts, np.float64)
    k = substeps_for(m, dt)
    rng = np.random.default_rng(seed)
    pos, heading, speed = s[..., :2].copy(), s[..., 2].copy(), np.clip(s[..., 3], *m.speed_range)
    out = [pos]
    for _ in range(n_steps):
        for _ in range(k):
            pos, heading, speed, _ = model_step(m, pos, heading, speed, 1.0 / m.fps, rng)
        out.append(pos)
    return np.stack(out, axis=1)


def model_turns(model, replay, frames, horizon: int, dt: float) -> np.ndarray:
    """Summed turning [F, N] of each focal animal driven by the rule without noise for `horizon` data
    steps from replay[t] (frames [F] int; replay [T, N, >= 4] = (x, y, phi, v, ...)), the others
    replayed from the recording (held for the model steps between two data frames): tracks.turning's
    turning-side protocol, with the generating rule as the method."""
    m = _model(model)
    rep = np.asarray(replay, np.float64)
    n = rep.shape[1]
    k = substeps_for(m, dt)
    out = np.zeros((len(frames), n))
    for f, t in enumerate(np.asarray(frames, int)):
        pos, heading, speed = rep[t, :, :2].copy(), rep[t, :, 2].copy(), rep[t, :, 3].copy()  # the focals' own
        for s in range(horizon):
            others = (rep[t + s, :, :2], rep[t + s, :, 2])  # focal i among the others replayed at t + s
            for _ in range(k):
                before = heading
                pos, heading, speed, _ = model_step(m, pos, heading, speed, 1.0 / m.fps, None, others)
                out[f] += np.angle(np.exp(1j * (heading - before)))
    return out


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
    p.add_argument("--model", default="zonal", help=f"interaction model: {', '.join(MODELS)} (default zonal)")
    p.add_argument("--animals", type=int, default=60)
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--fps", type=float, default=None, help="frame rate (default: the model's, zonal 30, fov 20)")
    p.add_argument("--missing", type=float, default=0.06, help="fraction of detections knocked out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the .npy file to write (an idtracker.ai-style dict)")
    args = p.parse_args(argv)
    if args.model not in MODELS:
        print(f"error: --model must be one of {', '.join(MODELS)}, got {args.model!r}", file=sys.stderr)
        return 2
    bad_fps = args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0)
    if args.animals < 2 or args.frames < 3 or not 0.0 <= args.missing < 1.0 or bad_fps:
        print("error: need --animals >= 2, --frames >= 3, --fps > 0 and --missing in [0, 1)", file=sys.stderr)
        return 2
    rec = synthetic_school(args.animals, args.frames, args.fps, args.seed, args.missing, args.model)
    np.save(args.out, rec, allow_pickle=True)
    gone = float(np.isnan(rec["trajectories"][..., 0]).mean())
    print(
        f"wrote {args.out}: {args.model} model, {args.frames} frames x {args.animals} animals, "
        f"{gone:.1%} of the detections missing"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
