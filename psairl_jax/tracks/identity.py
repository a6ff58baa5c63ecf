"""Identities that are lost and re-found: track breaks and the split of an individual's column into tracks.

A break [T, N] bool marks the frame where a new track of an individual starts: the file says its
identity was lost and re-found there (a CSV track column that changes, an idtracker.ai identity
probability below the threshold), or it was absent for longer than the gaps that are filled. No gap
is filled, no velocity is differenced and no transition is valid across a break, and each track is
its own column of the demonstrations and of the statistics of the data (split_columns), with the
mask off outside its stretch. Simulations keep one agent per individual (an individual is in at
most one of its tracks at any frame).
Axes: T frames, N individuals, J tracks.
"""

from __future__ import annotations

import numpy as np

from psairl_jax.tracks.core import mask_runs


def gap_breaks(present) -> np.ndarray:
    """[T, N] bool: True at the first detection after an absence that follows a detection (an
    interior gap; the absence before an individual's first detection is not one)."""
    p = np.asarray(present, bool)
    seen = np.maximum.accumulate(p, axis=0)
    out = np.zeros_like(p)
    out[1:] = p[1:] & ~p[:-1] & seen[:-1]
    return out


def dropped_breaks(present, dropped) -> np.ndarray:
    """[T, N] bool: True at the first detection after each absence that contains a dropped entry
    (dropped [T, N]: detections removed as unreliable, now absent)."""
    p, d = np.asarray(present, bool), np.asarray(dropped, bool)
    out = np.zeros_like(p)
    for n in range(p.shape[1]):
        for s, e in mask_runs(~p[:, n]):
            if e < p.shape[0] and d[s:e, n].any():
                out[e, n] = True
    return out


def subsample_breaks(breaks, step: int) -> np.ndarray:
    """Breaks of every step-th row: row k is a break when any of the frames (k - 1) step + 1 .. k step is."""
    b = np.asarray(breaks, bool)
    rows = np.arange(0, b.shape[0], step)
    c = np.concatenate([np.zeros((1, b.shape[1]), int), np.cumsum(b, axis=0)])  # c[t] = breaks before t
    lo = np.maximum(rows - step + 1, 0)
    return (c[rows + 1] - c[lo]) > 0


def track_stretches(breaks, present) -> list[tuple[int, int, int]]:
    """(column, start, stop) of each track: every individual's frames [0, T) cut at its breaks, the
    pieces with at least one detection, in column then time order. No breaks: one track per individual
    that is ever present. breaks None = none."""
    p = np.asarray(present, bool)
    t, n = p.shape
    b = np.zeros((t, n), bool) if breaks is None else np.asarray(breaks, bool)
    out = []
    for c in range(n):
        cuts = [0, *[int(x) for x in np.flatnonzero(b[1:, c]) + 1], t]
        out += [(c, s, e) for s, e in zip(cuts[:-1], cuts[1:], strict=True) if e > s and p[s:e, c].any()]
    return out


def split_columns(x, stretches, fill) -> np.ndarray:
    """x [T', N, ...] -> [T', J, ...]: column j is x's column stretches[j][0] on rows [start, stop)
    (clipped to T'; for transitions [T - 1, N] the last one of a track is then its last transition),
    `fill` elsewhere."""
    x = np.asarray(x)
    out = np.full((x.shape[0], len(stretches), *x.shape[2:]), fill, dtype=x.dtype)
    for j, (c, s, e) in enumerate(stretches):
        out[s:e, j] = x[s:e, c]
    return out


def track_ids(ids, stretches) -> tuple[str, ...]:
    """Labels of the tracks: an individual's first track keeps its id, the k-th is 'id#k'."""
    count: dict[int, int] = {}
    out = []
    for c, _, _ in stretches:
        count[c] = count.get(c, 0) + 1
        out.append(str(ids[c]) if count[c] == 1 else f"{ids[c]}#{count[c]}")
    return tuple(out)
