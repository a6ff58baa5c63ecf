"""Settings of the tracks job and their command-line flags (no jax import: flags are checked first).

add_tracks_flags(parser)     # --episode-steps, --max-gap, --subsample, --holdout, --min-tracked,
                             # --seeds, --turn-horizon, --min-id-probability, --mirror
tracks_options(args)         # -> TracksOptions, every value checked; UsageError names the flag
"""

from __future__ import annotations

import dataclasses
import math
import numbers

# flag -> (TracksOptions field, type, lowest, highest, inclusive low, help)
FLAGS = {
    "--episode-steps": ("episode_steps", int, 1, 10_000, True, "steps per demonstration and evaluation episode"),
    "--max-gap": ("max_gap", int, 0, 10_000, True, "interpolate gaps of up to this many frames (of the file)"),
    "--subsample": ("subsample", int, 1, 1_000, True, "keep every k-th frame (dt = k / fps)"),
    "--holdout": ("holdout", float, 0.0, 1.0, False, "fraction of the recording held out, at its end"),
    "--min-tracked": ("min_tracked", float, 0.0, 1.0, True, "fraction of frames an individual needs to be kept"),
    "--seeds": ("seeds", int, 1, 100, True, "train and roll out every method this many times"),
    "--turn-horizon": ("turn_horizon", float, 0.0, 60.0, False, "turning-side horizon in seconds"),
    "--min-id-probability": (
        "min_id_probability",
        float,
        0.0,
        1.0,
        True,
        "idtracker.ai: drop detections whose identity probability is below this and "
        "start a new track after them (0: off)",
    ),
}
# switches: flag -> (TracksOptions field, help); passing the flag turns it on
SWITCHES = {
    "--mirror": (
        "mirror",
        "also learn from the recording reflected left-right (y -> -y: bearings and omega change sign), "
        "doubling the demonstration transitions",
    ),
}


@dataclasses.dataclass(frozen=True)
class TracksOptions:
    """Settings of the tracks job that JobConfig does not carry (see tracks_pipeline's docstring)."""

    fps: float | None = None  # override the file's frame rate (needed for CSV and plain arrays)
    body_length: float | None = None  # override the file's body length
    subsample: int = 2
    max_gap: int = 5
    smooth: int = 1
    min_tracked: float = 0.8
    holdout: float = 0.3
    skip_first: int = 2
    episode_steps: int = 40
    eval_steps: int | None = None  # None: episode_steps
    seeds: int = 3
    turn_horizon: float = 0.5  # seconds
    min_id_probability: float = 0.0  # idtracker.ai id_probabilities threshold (tracks.identity); 0 = off
    mirror: bool = False  # demonstrations plus their left-right reflections (tracks.mirror)
    turn_pairs: int = 4000  # at most about this many (held-out frame, focal animal) pairs are scored
    # the turning side is also scored at these horizons (seconds; Heras et al. 2019 use 1 s), tracks.turning
    field_horizons: tuple = (0.5, 1.0)
    speed_percentile: float = 99.0
    omega_percentile: float = 99.0
    # Vicsek grid: radii as multiples of the median nearest-neighbour distance (inf: everyone) x noises
    vicsek_radius_factors: tuple = (0.5, 1.0, 2.0, 4.0, math.inf)
    vicsek_noises: tuple = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 2.0 * math.pi)
    vicsek_align_rates: tuple = (0.05, 0.2, 0.5, 1.0)
    vicsek_wall_factors: tuple = (0.0, 1.0)  # wall_range as multiples of the median NN distance
    vicsek_fit_episodes: int = 8

    def __post_init__(self):
        for flag, (name, kind, low, high, closed, _) in FLAGS.items():
            check_value(f"{name} ({flag})", getattr(self, name), kind, low, high, closed)
        for h in self.field_horizons:
            check_value("field_horizons", h, float, 0.0, 60.0, False)
        for flag, (name, _) in SWITCHES.items():
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} ({flag}) must be true or false, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["vicsek_radius_factors"] = [None if math.isinf(r) else r for r in self.vicsek_radius_factors]
        for k in ("vicsek_noises", "vicsek_align_rates", "vicsek_wall_factors", "field_horizons"):
            d[k] = list(d[k])
        return d


def check_value(name: str, v, kind, low, high, closed: bool):
    """v as `kind` within [low, high] (low excluded unless closed); ValueError naming `name` else."""
    if kind is int:
        ok = isinstance(v, numbers.Integral) and not isinstance(v, bool)
    else:
        ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
    if not ok:
        raise ValueError(f"{name} must be {'an integer' if kind is int else 'a finite number'}, got {v!r}")
    if v > high or v < low or (v == low and not closed):
        raise ValueError(f"{name} must be {'at least' if closed else 'above'} {low:g} and at most {high:g}, got {v}")
    return kind(v)


def add_tracks_flags(parser) -> None:
    """The tracks job's flags (default None: the TracksOptions default; only --scenario tracks reads them)."""
    default = TracksOptions()
    for flag, (name, kind, *_, text) in FLAGS.items():
        parser.add_argument(flag, type=kind, default=None, help=f"tracks: {text} (default {getattr(default, name)})")
    for flag, (name, text) in SWITCHES.items():
        parser.add_argument(flag, action="store_const", const=True, default=None, dest=name, help=f"tracks: {text}")


def given_tracks_flags(args) -> list[str]:
    """The tracks flags that were passed on the command line."""
    both = [*FLAGS.items(), *SWITCHES.items()]
    return [flag for flag, (name, *_) in both if getattr(args, name, None) is not None]


def tracks_options(args) -> TracksOptions:
    """TracksOptions from parsed flags (--fps and the FLAGS); raises UsageError naming the bad flag."""
    from psairl_jax.errors import UsageError

    values = {}
    if args.fps is not None:
        if not (math.isfinite(args.fps) and args.fps > 0):
            raise UsageError(f"--fps must be a finite number > 0, got {args.fps}")
        values["fps"] = float(args.fps)
    for flag, (name, kind, low, high, closed, _) in FLAGS.items():
        v = getattr(args, name, None)
        if v is not None:
            try:
                values[name] = check_value(flag, v, kind, low, high, closed)
            except ValueError as e:
                raise UsageError(str(e)) from None
    for name, _ in SWITCHES.values():
        if getattr(args, name, None) is not None:
            values[name] = True
    return TracksOptions(**values)
