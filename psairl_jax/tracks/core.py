"""Containers and checks of tracked trajectories: Tracks (as read), CleanTracks (cleaned), TracksError.

Axes: T frames, N individuals, P setup points.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

from psairl_jax.tracks.unpickle import MAX_VALUES

PX = "px"
BODY_LENGTH = "body_length"
UNITS = (PX, BODY_LENGTH)

NPY_MAGIC = b"\x93NUMPY"
CSV_COLUMNS = ("frame", "id", "x", "y")
CSV_TRACK_COLUMNS = ("track", "track_id", "tracklet")  # optional: a new track of an id where it changes
MISSING_CELLS = frozenset({"", "nan", "na", "n/a", "none", "null"})


class TracksError(ValueError):
    """A tracking file (or its contents) cannot be used; the message is one sentence naming it."""


def loading_error(source, problem: str) -> TracksError:
    return TracksError(f"Cannot load tracks from {source}: {problem}.")


# --------------------------------------------------------------------------------------------------
# Containers
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Tracks:
    """Raw tracked trajectories as read from a file (validated and normalised on construction).

    positions [T, N, 2] float64, NaN where an individual was not detected (x and y NaN together).
    fps: frames per second (finite, > 0). body_length: one body length in `units`, or None.
    setup_points: {name: [P, 2] float64} arena landmarks in `units` (idtracker.ai), or None.
    units: "px" or "body_length". source: where the data came from (used in error messages).
    ids: one label per individual (column order); "0".."N-1" for arrays, the CSV's ids for CSV.
    start_frame: frame number of positions[0] in the original recording.
    breaks [T, N] bool, or None (none): True where the file says the individual's identity was lost
    and re-found, so a new track of it starts at that frame (a CSV track column that changes, an
    idtracker.ai identity probability below the threshold; tracks.identity).
    """

    positions: np.ndarray
    fps: float
    body_length: float | None = None
    setup_points: dict[str, np.ndarray] | None = None
    units: str = PX
    source: str = "<array>"
    ids: tuple[str, ...] = ()
    start_frame: int = 0
    breaks: np.ndarray | None = None

    def __post_init__(self):
        src = self.source
        pos = _as_positions(self.positions, src)
        set_ = lambda name, value: object.__setattr__(self, name, value)
        set_("positions", pos)
        set_("fps", positive_number(self.fps, "the frame rate (fps)", src))
        if self.body_length is not None:
            set_("body_length", positive_number(self.body_length, "the body length", src))
        set_("setup_points", _as_setup_points(self.setup_points, src))
        if self.units not in UNITS:
            raise loading_error(src, f"units must be one of {UNITS}, got {self.units!r}")
        n = pos.shape[1]
        ids = tuple(str(i) for i in range(n)) if not self.ids else tuple(str(i) for i in self.ids)
        if len(ids) != n or len(set(ids)) != n:
            raise loading_error(src, f"expected {n} distinct ids, got {len(ids)} ({len(set(ids))} distinct)")
        set_("ids", ids)
        set_("start_frame", int(self.start_frame))
        if self.breaks is not None:
            b = np.asarray(self.breaks)
            if b.shape != pos.shape[:2] or b.dtype != bool:
                raise loading_error(
                    src, f"track breaks must be a [T, N] = {pos.shape[:2]} bool array, got {b.dtype} {b.shape}"
                )
            set_("breaks", b.copy())

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def n_individuals(self) -> int:
        return self.positions.shape[1]

    @property
    def missing_fraction(self) -> float:
        """Fraction of (frame, individual) entries without a detection."""
        return float(np.isnan(self.positions[..., 0]).mean())


@dataclasses.dataclass(frozen=True, eq=False)
class CleanTracks:
    """Cleaned trajectories ready for finite differences.

    positions [T, N, 2] float64 in `units`, NaN where an individual is absent (not detected and
    not gap-filled); `present` [T, N] marks the others. valid [T] bool: every kept individual is
    present at that frame (the fully tracked frames; part_kinematics does not need them).
    dt: seconds between consecutive frames (subsample / fps).
    ids: labels of the kept individuals; dropped: labels of those dropped for low coverage.
    coverage: {id: fraction of raw frames present after gap filling} for every original individual.
    setup_points: {name: [P, 2]} in `units`, or None. first_frame: original frame number of
    positions[0]; frame_step: original frames per row (the subsampling factor).
    breaks [T, N] bool: a new track of the individual starts at that row (the file says its identity
    was lost and re-found, or it was absent longer than the gaps filled); None = none. Each track is
    handled as a separate individual's stretch (tracks.identity).
    """

    positions: np.ndarray
    valid: np.ndarray
    dt: float
    ids: tuple[str, ...]
    dropped: tuple[str, ...]
    units: str
    setup_points: dict[str, np.ndarray] | None = None
    coverage: dict[str, float] = dataclasses.field(default_factory=dict)
    source: str = "<array>"
    first_frame: int = 0
    frame_step: int = 1
    breaks: np.ndarray | None = None

    @property
    def present(self) -> np.ndarray:
        """[T, N] bool: the individual has a position at that frame."""
        return ~np.isnan(self.positions[..., 0])

    def segments(self, min_length: int = 3) -> list[tuple[int, int]]:
        """Half-open frame ranges (start, stop) of contiguous valid frames, each >= min_length long.

        A segment of L frames gives L - 1 (state, action) pairs through tracks_to_kinematics.
        """
        return [(s, e) for s, e in mask_runs(np.asarray(self.valid, bool)) if e - s >= min_length]


# --------------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------------


def positive_number(value, what: str, source) -> float:
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise loading_error(source, f"{what} must be a number, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise loading_error(source, f"{what} must be finite and positive, got {value!r}")
    return value


def numeric_cells(array, what: str, source) -> np.ndarray:
    """Convert to a float64 copy, refusing non-numeric contents (strings, objects, booleans...)."""
    try:
        a = np.asarray(array)
        if a.dtype == object:
            a = a.astype(np.float64)
    except Exception as e:  # ragged lists, objects that are not numbers
        raise loading_error(source, f"{what} is not a numeric array ({type(e).__name__})") from None
    if a.dtype.kind not in "iuf":
        raise loading_error(source, f"{what} must hold numbers, got dtype {a.dtype}")
    if a.size > MAX_VALUES:
        raise loading_error(source, f"{what} has {a.size} values, more than the limit of {MAX_VALUES}")
    return np.array(a, dtype=np.float64)


def _as_positions(array, source) -> np.ndarray:
    pos = numeric_cells(array, "the trajectories", source)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise loading_error(source, f"trajectories must have shape [T, N, 2], got {tuple(pos.shape)}")
    t, n, _ = pos.shape
    if t < 3:
        raise loading_error(source, f"trajectories need at least 3 frames, got {t}")
    if n < 2:
        raise loading_error(source, f"trajectories need at least 2 individuals, got {n}")
    if np.isinf(pos).any():
        raise loading_error(source, "trajectories contain infinite coordinates")
    missing = np.isnan(pos).any(axis=-1)
    if missing.all():
        raise loading_error(source, "every coordinate in the trajectories is missing (NaN)")
    pos[missing] = np.nan
    return pos


def _as_setup_points(points, source) -> dict[str, np.ndarray] | None:
    if points is None:
        return None
    if not isinstance(points, dict):
        raise loading_error(
            source, f"setup_points must be a dict of name -> [P, 2] points, got {type(points).__name__}"
        )
    out = {}
    for name, value in points.items():
        a = numeric_cells(value, f"setup point {str(name)!r}", source)
        if a.shape == (2,):
            a = a[None]
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] == 0 or not np.isfinite(a).all():
            raise loading_error(source, f"setup point {str(name)!r} must be finite [P, 2] points, got shape {a.shape}")
        out[str(name)] = a
    return out or None


def mask_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open (start, stop) ranges of True runs in a 1-D bool mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))
