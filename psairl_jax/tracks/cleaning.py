"""Cleaning tracked trajectories: gap filling, coverage, smoothing, subsampling, units, split in time."""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np

from psairl_jax.tracks.core import BODY_LENGTH, PX, CleanTracks, Tracks, TracksError, mask_runs
from psairl_jax.tracks.identity import gap_breaks, split_columns, subsample_breaks, track_stretches


def interpolate_gaps(positions: np.ndarray, max_gap: int, breaks: np.ndarray | None = None) -> np.ndarray:
    """Fill interior NaN gaps of at most max_gap frames linearly, per individual; a new array.

    positions [T, N, 2]. Gaps touching the first or last frame, longer gaps, and gaps at or before a
    track break (breaks [T, N], True in the gap or at the detection that ends it) stay NaN.
    Example: x = 0, NaN, NaN, 3 -> 0, 1, 2, 3 when max_gap >= 2.
    """
    pos = np.array(positions, dtype=np.float64)
    t = np.arange(pos.shape[0])
    cut = np.zeros(pos.shape[:2], bool) if breaks is None else np.asarray(breaks, bool)
    for n in range(pos.shape[1]):
        missing = np.isnan(pos[:, n, 0])
        gaps = [
            np.arange(s, e)
            for s, e in mask_runs(missing)
            if s > 0 and e < len(t) and e - s <= max_gap and not cut[s : e + 1, n].any()
        ]
        if gaps:
            fill, ok = np.concatenate(gaps), ~missing
            for c in range(2):
                pos[fill, n, c] = np.interp(fill, t[ok], pos[ok, n, c])
    return pos


def moving_average(positions: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over time of [T, N, 2] positions, ignoring NaN; NaN entries stay NaN.

    Each present entry becomes the mean of the present entries within +-(window // 2) frames
    (fewer at the ends of the recording). window must be odd; 1 returns a copy.
    """
    pos = np.array(positions, dtype=np.float64)
    if window == 1:
        return pos
    h = window // 2
    nan = np.isnan(pos)
    pad = [(h, h)] + [(0, 0)] * (pos.ndim - 1)
    vals = np.pad(np.where(nan, 0.0, pos), pad)
    cnt = np.pad((~nan).astype(np.float64), pad)
    view = np.lib.stride_tricks.sliding_window_view
    total = view(vals, window, axis=0).sum(-1)
    count = view(cnt, window, axis=0).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(nan, np.nan, total / count)


def _check_int(value, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}.")
    return int(value)


def clean_tracks(
    tracks: Tracks,
    *,
    max_gap: int = 5,
    smooth: int = 1,
    subsample: int = 1,
    to_body_lengths: bool = True,
    min_valid_fraction: float = 0.8,
) -> CleanTracks:
    """Fill short gaps, drop poorly tracked individuals, mask incomplete frames, smooth, subsample, rescale.

    In order: (1) interior NaN gaps of <= max_gap frames are filled linearly, per individual;
    (2) individuals present in fewer than min_valid_fraction of the frames after (1), or in none,
    are dropped (listed in `dropped`); (3) a centred moving average of odd width `smooth` (1 = none) ignoring
    NaN; (4) every `subsample`-th frame is kept; (5) frames where any kept individual is still NaN
    are marked invalid (the individual is absent there: `present` is False); (6) with
    to_body_lengths and a known body length, positions and setup points are divided by the body
    length (units "body_length"; otherwise the units are unchanged).
    dt = subsample / fps seconds. Raises TracksError when fewer than 2 individuals survive (2).
    Track breaks (`breaks`): the file's (tracks.breaks; no gap is filled across one) and the first
    detection after every gap still open after (1); smoothing runs per track, and a break in frames
    skipped by the subsampling moves to the next kept row.
    """
    max_gap = _check_int(max_gap, "max_gap", 0)
    smooth = _check_int(smooth, "smooth", 1)
    subsample = _check_int(subsample, "subsample", 1)
    if smooth % 2 == 0:
        raise ValueError(f"smooth must be odd (a centred window), got {smooth}.")
    if not (isinstance(min_valid_fraction, numbers.Real) and 0.0 <= min_valid_fraction <= 1.0):
        raise ValueError(f"min_valid_fraction must be in [0, 1], got {min_valid_fraction!r}.")

    pos = interpolate_gaps(tracks.positions, max_gap, tracks.breaks)
    present = ~np.isnan(pos[..., 0])
    breaks = gap_breaks(present) if tracks.breaks is None else gap_breaks(present) | tracks.breaks
    frac = present.mean(axis=0)
    keep = (frac >= min_valid_fraction) & (frac > 0)
    coverage = {i: float(f) for i, f in zip(tracks.ids, frac, strict=True)}
    if keep.sum() < 2:
        raise TracksError(
            f"Cannot use the tracks from {tracks.source}: only {int(keep.sum())} of {len(keep)} individuals "
            f"are present in at least {min_valid_fraction:.0%} of the frames after filling gaps of up to "
            f"{max_gap} frames, and at least 2 are needed; lower --min-tracked or raise --max-gap."
        )
    pos, breaks = pos[:, keep], breaks[:, keep]
    if smooth > 1:  # per track: no average mixes two tracks of an individual
        stretches = track_stretches(breaks, present[:, keep])
        smoothed = moving_average(split_columns(pos, stretches, np.nan), smooth)
        for j, (c, s, e) in enumerate(stretches):
            pos[s:e, c] = smoothed[s:e, j]
    pos, breaks = pos[::subsample], subsample_breaks(breaks, subsample)
    valid = ~np.isnan(pos).any(axis=(1, 2))
    units, points = tracks.units, tracks.setup_points
    if to_body_lengths and tracks.body_length is not None and units == PX:
        scale = 1.0 / tracks.body_length
        pos = pos * scale
        points = None if points is None else {k: v * scale for k, v in points.items()}
        units = BODY_LENGTH
    elif points is not None:
        points = {k: v.copy() for k, v in points.items()}
    return CleanTracks(
        positions=pos,
        valid=valid,
        dt=subsample / tracks.fps,
        ids=tuple(i for i, k in zip(tracks.ids, keep, strict=True) if k),
        dropped=tuple(i for i, k in zip(tracks.ids, keep, strict=True) if not k),
        units=units,
        setup_points=points,
        coverage=coverage,
        source=tracks.source,
        first_frame=tracks.start_frame,
        frame_step=subsample,
        breaks=breaks,
    )


def split_train_test(clean: CleanTracks, test_fraction: float = 0.3) -> tuple[CleanTracks, CleanTracks]:
    """Split in time: the first round((1 - test_fraction) T) frames train, the rest are held out."""
    if not (isinstance(test_fraction, numbers.Real) and 0.0 < test_fraction < 1.0):
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction!r}.")
    t = clean.positions.shape[0]
    k = int(round(t * (1.0 - test_fraction)))
    if not 1 <= k <= t - 1:
        raise ValueError(f"test_fraction {test_fraction} leaves an empty part of {t} frames.")
    part = lambda sl, first: dataclasses.replace(
        clean,
        positions=clean.positions[sl].copy(),
        valid=clean.valid[sl].copy(),
        first_frame=first,
        breaks=None if clean.breaks is None else clean.breaks[sl].copy(),
    )
    return part(slice(0, k), clean.first_frame), part(slice(k, t), clean.first_frame + k * clean.frame_step)
