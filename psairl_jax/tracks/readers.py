"""Readers of tracking files: idtracker.ai .npy (restricted unpickling), plain .npy arrays and CSV."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from psairl_jax.tracks.core import (
    CSV_COLUMNS,
    CSV_TRACK_COLUMNS,
    MAX_VALUES,
    MISSING_CELLS,
    NPY_MAGIC,
    PX,
    Tracks,
    TracksError,
    loading_error,
    numeric_cells,
    positive_number,
)
from psairl_jax.tracks.identity import dropped_breaks
from psairl_jax.tracks.unpickle import RefusedGlobal, restricted_loads

_NO_PROBABILITIES = (
    "an identity probability threshold (--min-id-probability, min_id_probability= in Python) "
    "needs an idtracker.ai file with an 'id_probabilities' entry"
)


def _read_npy(path: Path, src: str, fps, body_length, min_prob: float = 0.0) -> Tracks:
    with warnings.catch_warnings():  # numpy's advice to re-save Python 2 files is noise here
        warnings.simplefilter("ignore", UserWarning)
        return _read_npy_quietly(path, src, fps, body_length, min_prob)


def _read_npy_quietly(path: Path, src: str, fps, body_length, min_prob: float) -> Tracks:
    fmt = np.lib.format
    with open(path, "rb") as f:
        try:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:
                raise ValueError(version)
        except Exception:
            raise loading_error(src, "the .npy header is damaged or of an unsupported version") from None
        if dtype.hasobject:
            return _from_pickled(_unpickle(f.read(), src), src, fps, body_length, min_prob)
        if min_prob > 0:
            raise loading_error(src, _NO_PROBABILITIES)
        count = math.prod(shape)
        if dtype.kind not in "iuf" or dtype.itemsize == 0:
            raise loading_error(src, f"the array must hold numbers, got dtype {dtype}")
        if count > MAX_VALUES:
            raise loading_error(src, f"the array has {count} values, more than the limit of {MAX_VALUES}")
        if len(shape) != 3 or shape[2] != 2:
            raise loading_error(src, f"trajectories must have shape [T, N, 2], got {tuple(shape)}")
        if os.fstat(f.fileno()).st_size - f.tell() < count * dtype.itemsize:
            raise loading_error(src, "the array data is truncated")
    try:
        array = np.load(path, allow_pickle=False)
    except Exception as e:
        raise loading_error(src, f"the array data cannot be read ({type(e).__name__})") from None
    if fps is None:
        raise loading_error(src, "a plain array carries no frame rate; pass it with --fps (fps= in Python)")
    return Tracks(array, fps, body_length, None, PX, src)


def _unpickle(data: bytes, src: str):
    """The object in a .npy file's pickled payload, read by restricted_loads; TracksError if refused."""
    try:
        obj = restricted_loads(data)
        if isinstance(obj, np.ndarray) and obj.dtype == object and obj.shape == ():
            obj = obj[()]
    except RefusedGlobal as e:
        raise loading_error(src, f"the pickle refers to {e}, which is not allowed in a tracking file") from None
    except Exception as e:
        why = str(e).strip().rstrip(".")[:80]
        raise loading_error(
            src, f"the pickled contents are damaged or unsupported ({type(e).__name__}: {why})"
        ) from None
    return obj


def _from_pickled(obj, src, fps, body_length, min_prob: float = 0.0) -> Tracks:
    if isinstance(obj, np.ndarray):  # an object array of numbers
        if min_prob > 0:
            raise loading_error(src, _NO_PROBABILITIES)
        if fps is None:
            raise loading_error(src, "a plain array carries no frame rate; pass it with --fps (fps= in Python)")
        return Tracks(obj, fps, body_length, None, PX, src)
    if not isinstance(obj, dict):
        raise loading_error(src, f"it holds a pickled {type(obj).__name__}, not an idtracker.ai dict or an array")
    if "trajectories" not in obj:
        keys = ", ".join(sorted(repr(str(k)) for k in obj)[:10])
        raise loading_error(src, f"the pickled dict has no 'trajectories' entry (keys: {keys or 'none'})")
    if fps is None:
        fps = obj.get("frames_per_second", obj.get("fps"))
        if fps is None:
            raise loading_error(src, "the file has no 'frames_per_second' entry; pass it with --fps (fps= in Python)")
    if body_length is None:
        body_length = obj.get("body_length")
    points = obj.get("setup_points")
    if isinstance(points, dict) and not points:
        points = None
    tracks = Tracks(obj["trajectories"], fps, body_length, points, PX, src)
    if min_prob > 0:
        if "id_probabilities" not in obj:
            raise loading_error(src, _NO_PROBABILITIES)
        tracks = _drop_uncertain(tracks, obj["id_probabilities"], min_prob)
    return tracks


def _drop_uncertain(tracks: Tracks, probabilities, min_prob: float) -> Tracks:
    """Detections whose identity probability [T, N] (or [T, N, 1]) is below min_prob become absent,
    and a new track starts at the next detection (identity.dropped_breaks); NaN probabilities keep theirs."""
    src, pos = tracks.source, tracks.positions.copy()
    prob = numeric_cells(probabilities, "the 'id_probabilities' entry", src)
    if prob.ndim == 3 and prob.shape[2] == 1:
        prob = prob[..., 0]
    if prob.shape != pos.shape[:2]:
        raise loading_error(
            src, f"'id_probabilities' must have shape [T, N] = {pos.shape[:2]} (or [T, N, 1]), got {prob.shape}"
        )
    drop = ~np.isnan(pos[..., 0]) & (prob < min_prob)  # NaN < p is False: an unknown probability is kept
    pos[drop] = np.nan
    if np.isnan(pos).all():
        raise loading_error(src, f"every detection has an identity probability below {min_prob}")
    breaks = dropped_breaks(~np.isnan(pos[..., 0]), drop)
    return dataclasses.replace(tracks, positions=pos, breaks=breaks)


def _parse_frame(cell: str) -> int:
    s = cell.strip()
    try:
        return int(s)
    except ValueError:
        f = float(s)  # ValueError propagates for text
        if not (math.isfinite(f) and f == int(f)):
            raise ValueError(s) from None
        return int(f)


def _parse_coord(cell: str) -> float:
    s = cell.strip()
    if s.lower() in MISSING_CELLS:
        return math.nan
    value = float(s)
    if math.isinf(value):
        raise ValueError(s)
    return value


def _id_order(ids: list[str]) -> list[str]:
    if all(re.fullmatch(r"[+-]?\d+", i) for i in ids):
        return sorted(ids, key=int)
    return sorted(ids)


def _read_csv(path: Path, src: str, fps, body_length) -> Tracks:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise loading_error(src, "it is neither a .npy file nor UTF-8 text") from None
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip() and not line.lstrip().startswith("#")), None)
    if first is None:
        raise loading_error(src, "the CSV file is empty")
    head = lines[first]
    delimiter = next((d for d in (",", "\t", ";") if d in head), ",")
    reader = csv.reader(io.StringIO("\n".join(lines[first:])), delimiter=delimiter, skipinitialspace=True)
    try:
        header = [c.strip().lower() for c in next(reader)]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            shown = ", ".join(repr(c[:20]) for c in header[:8])
            raise loading_error(src, f"the CSV header lacks column(s) {', '.join(missing)} (found {shown})")
        repeated = [c for c in CSV_COLUMNS if header.count(c) > 1]
        if repeated:
            raise loading_error(src, f"the CSV header repeats column(s) {', '.join(repeated)}")
        cols = [header.index(c) for c in CSV_COLUMNS]
        named = [c for c in CSV_TRACK_COLUMNS if c in header]
        if len(named) > 1 or any(header.count(c) > 1 for c in named):
            raise loading_error(src, f"the CSV header has more than one track column ({', '.join(named)})")
        track_col = header.index(named[0]) if named else None
        frames, ids, xy, track_of = [], [], [], []
        for row in reader:
            line = first + reader.line_num
            if not any(c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise loading_error(src, f"line {line} has {len(row)} fields but the header has {len(header)}")
            cf, ci, cx, cy = (row[c] for c in cols)
            try:
                frames.append(_parse_frame(cf))
            except ValueError:
                raise loading_error(
                    src, f"line {line} has frame {cf.strip()[:20]!r}, which is not an integer"
                ) from None
            ident = ci.strip()
            if not ident:
                raise loading_error(src, f"line {line} has an empty id")
            ids.append(ident)
            if track_col is not None:
                track_of.append(row[track_col].strip())
                if not track_of[-1]:
                    raise loading_error(src, f"line {line} has an empty {named[0]}")
            try:
                xy.append((_parse_coord(cx), _parse_coord(cy)))
            except ValueError:
                raise loading_error(src, f"line {line} has a coordinate that is not a finite number") from None
    except csv.Error as e:
        raise loading_error(src, f"it is not readable as CSV ({e})") from None
    if not frames:
        raise loading_error(src, "the CSV file has a header but no data rows")
    order = _id_order(sorted(set(ids)))
    index = {name: k for k, name in enumerate(order)}
    frames_a = np.array(frames, dtype=np.int64)
    f0, f1 = int(frames_a.min()), int(frames_a.max())
    t, n = f1 - f0 + 1, len(order)
    if t * n * 2 > MAX_VALUES:
        raise loading_error(src, f"frames {f0}..{f1} for {n} ids exceed the limit of {MAX_VALUES} values")
    who = np.array([index[i] for i in ids], dtype=np.int64)
    flat = (frames_a - f0) * n + who
    uniq, counts = np.unique(flat, return_counts=True)
    if (counts > 1).any():
        dup = int(uniq[np.argmax(counts > 1)])
        raise loading_error(src, f"frame {f0 + dup // n} of id {order[dup % n]!r} appears more than once")
    pos = np.full((t * n, 2), np.nan)
    pos[flat] = np.array(xy, dtype=np.float64)
    if fps is None:
        raise loading_error(src, "a CSV file carries no frame rate; pass it with --fps (fps= in Python)")
    breaks = _track_changes(frames_a - f0, who, track_of, (t, n)) if track_of else None
    return Tracks(pos.reshape(t, n, 2), fps, body_length, None, PX, src, tuple(order), f0, breaks)


def _track_changes(rows, who, track_of: list[str], shape) -> np.ndarray:
    """[T, N] bool: True at each row whose track value differs from the same id's previous row (in frame order)."""
    code = np.unique(np.array(track_of), return_inverse=True)[1]
    order = np.lexsort((rows, who))
    a, b = order[:-1], order[1:]
    change = b[(who[a] == who[b]) & (code[a] != code[b])]
    breaks = np.zeros(shape, bool)
    breaks[rows[change], who[change]] = True
    return breaks


def load_tracks(
    path, *, fps: float | None = None, body_length: float | None = None, min_id_probability: float = 0.0
) -> Tracks:
    """Read tracked trajectories from an idtracker.ai .npy, a plain numeric .npy [T, N, 2] or a CSV file.

    fps and body_length, when given, override the file's values; plain arrays and CSV files have no
    frame rate, so fps is then required (no default: a wrong frame rate would silently rescale every
    speed). Positions stay in the file's units ("px"); clean_tracks converts to body lengths.
    Track breaks (Tracks.breaks, tracks.identity): a CSV's optional track column (one of
    CSV_TRACK_COLUMNS) starts a new track of an id where its value changes; with min_id_probability
    > 0, an idtracker.ai detection whose 'id_probabilities' entry is below it is dropped (the identity
    is uncertain there) and a new track starts at the next detection.
    Raises TracksError, and only TracksError, for any problem with the file or these values.
    """
    if not isinstance(path, str | os.PathLike):
        raise loading_error(repr(path), f"the path must be a string or os.PathLike, got {type(path).__name__}")
    p = Path(path)
    src = str(p)
    try:
        if fps is not None:
            fps = positive_number(fps, "the frame rate (fps)", src)
        if body_length is not None:
            body_length = positive_number(body_length, "the body length", src)
        if isinstance(min_id_probability, bool) or not (
            isinstance(min_id_probability, int | float) and 0.0 <= min_id_probability <= 1.0
        ):
            raise loading_error(
                src, f"the identity probability threshold must be in [0, 1], got {min_id_probability!r}"
            )
        if not p.exists():
            raise loading_error(src, "the file does not exist")
        if not p.is_file():
            raise loading_error(src, "it is not a regular file")
        with open(p, "rb") as f:
            magic = f.read(len(NPY_MAGIC))
        if magic == NPY_MAGIC:
            return _read_npy(p, src, fps, body_length, min_id_probability)
        if p.suffix.lower() in (".npy", ".npz"):
            raise loading_error(src, "it is not a NumPy .npy file (only .npy arrays and CSV files are read)")
        if min_id_probability > 0:
            raise loading_error(src, _NO_PROBABILITIES)
        return _read_csv(p, src, fps, body_length)
    except TracksError:
        raise
    except OSError as e:
        raise loading_error(src, f"it cannot be read ({e.strerror or type(e).__name__})") from None
    except Exception as e:  # a safety net: no other exception type escapes for a bad file
        raise loading_error(src, f"its contents are not usable ({type(e).__name__})") from None
