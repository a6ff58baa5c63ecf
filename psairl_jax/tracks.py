"""Tracked animal trajectories (idtracker.ai .npy, plain arrays, CSV) -> clean tracks -> unicycle kinematics.

Pipeline:  load_tracks(path) -> Tracks  ->  clean_tracks(...) -> CleanTracks  ->  per valid segment
tracks_to_kinematics(positions, dt) -> (states, actions), which integrate_unicycle re-integrates exactly.

Axes: T frames, N individuals, P setup points. Angles are radians wrapped to [-pi, pi).

Accepted files (the format is told by the content, not the name):
- idtracker.ai ``.npy``: a pickled dict with ``trajectories`` [T, N, 2] (NaN = not detected),
  ``frames_per_second``, ``body_length`` and optionally ``setup_points`` {name: [P, 2]}; other keys
  are ignored. The pickle is read by a restricted unpickler that admits only the few globals numpy
  arrays, numpy scalars and plain containers need; anything else (a pickled ``os.system``, say) is
  refused before it is called. Even the admitted ones resolve to checking stand-ins that rebuild
  arrays from validated (shape, dtype, bytes), because numpy's own dtype/array __setstate__ trusts
  its input and a crafted state crashes the interpreter.
- plain numeric ``.npy`` [T, N, 2], read without pickle support; ``fps`` must be passed.
- CSV (comma, tab or semicolon separated, UTF-8) whose header names the columns ``frame, id, x, y``
  (any order, any case, extra columns ignored). Ids may be any strings; frames missing for an
  individual become NaN. ``fps`` must be passed.

Every problem with a file raises TracksError (a ValueError) with one sentence that names the file;
the commands turn it into exit status 2.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import numbers
import os
import pickle
import pickletools
import re
import warnings
from collections import OrderedDict
from pathlib import Path, PurePosixPath

import numpy as np

PX = "px"
BODY_LENGTH = "body_length"
UNITS = (PX, BODY_LENGTH)

NPY_MAGIC = b"\x93NUMPY"
MAX_VALUES = 2**28  # largest accepted T * N * 2 (2 GiB of float64): bigger files are refused
CSV_COLUMNS = ("frame", "id", "x", "y")
_MISSING_CELLS = frozenset({"", "nan", "na", "n/a", "none", "null"})


class TracksError(ValueError):
    """A tracking file (or its contents) cannot be used; the message is one sentence naming it."""


def _fail(source, problem: str) -> TracksError:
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
    """

    positions: np.ndarray
    fps: float
    body_length: float | None = None
    setup_points: dict[str, np.ndarray] | None = None
    units: str = PX
    source: str = "<array>"
    ids: tuple[str, ...] = ()
    start_frame: int = 0

    def __post_init__(self):
        src = self.source
        pos = _as_positions(self.positions, src)
        set_ = lambda name, value: object.__setattr__(self, name, value)
        set_("positions", pos)
        set_("fps", _positive(self.fps, "the frame rate (fps)", src))
        if self.body_length is not None:
            set_("body_length", _positive(self.body_length, "the body length", src))
        set_("setup_points", _as_setup_points(self.setup_points, src))
        if self.units not in UNITS:
            raise _fail(src, f"units must be one of {UNITS}, got {self.units!r}")
        n = pos.shape[1]
        ids = tuple(str(i) for i in range(n)) if not self.ids else tuple(str(i) for i in self.ids)
        if len(ids) != n or len(set(ids)) != n:
            raise _fail(src, f"expected {n} distinct ids, got {len(ids)} ({len(set(ids))} distinct)")
        set_("ids", ids)
        set_("start_frame", int(self.start_frame))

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

    positions [T, N, 2] float64 in `units`; NaN only where valid is False.
    valid [T] bool: every kept individual is present at that frame.
    dt: seconds between consecutive frames (subsample / fps).
    ids: labels of the kept individuals; dropped: labels of those dropped for low coverage.
    coverage: {id: fraction of raw frames present after gap filling} for every original individual.
    setup_points: {name: [P, 2]} in `units`, or None. first_frame: original frame number of
    positions[0]; frame_step: original frames per row (the subsampling factor).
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

    def segments(self, min_length: int = 3) -> list[tuple[int, int]]:
        """Half-open frame ranges (start, stop) of contiguous valid frames, each >= min_length long.

        A segment of L frames gives L - 1 (state, action) pairs through tracks_to_kinematics.
        """
        return [(s, e) for s, e in _runs(np.asarray(self.valid, bool)) if e - s >= min_length]


# --------------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------------


def _positive(value, what: str, source) -> float:
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise _fail(source, f"{what} must be a number, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise _fail(source, f"{what} must be finite and positive, got {value!r}")
    return value


def _numeric(array, what: str, source) -> np.ndarray:
    """Convert to a float64 copy, refusing non-numeric contents (strings, objects, booleans...)."""
    try:
        a = np.asarray(array)
        if a.dtype == object:
            a = a.astype(np.float64)
    except Exception as e:  # ragged lists, objects that are not numbers
        raise _fail(source, f"{what} is not a numeric array ({type(e).__name__})") from None
    if a.dtype.kind not in "iuf":
        raise _fail(source, f"{what} must hold numbers, got dtype {a.dtype}")
    if a.size > MAX_VALUES:
        raise _fail(source, f"{what} has {a.size} values, more than the limit of {MAX_VALUES}")
    return np.array(a, dtype=np.float64)


def _as_positions(array, source) -> np.ndarray:
    pos = _numeric(array, "the trajectories", source)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise _fail(source, f"trajectories must have shape [T, N, 2], got {tuple(pos.shape)}")
    t, n, _ = pos.shape
    if t < 3:
        raise _fail(source, f"trajectories need at least 3 frames, got {t}")
    if n < 2:
        raise _fail(source, f"trajectories need at least 2 individuals, got {n}")
    if np.isinf(pos).any():
        raise _fail(source, "trajectories contain infinite coordinates")
    missing = np.isnan(pos).any(axis=-1)
    if missing.all():
        raise _fail(source, "every coordinate in the trajectories is missing (NaN)")
    pos[missing] = np.nan
    return pos


def _as_setup_points(points, source) -> dict[str, np.ndarray] | None:
    if points is None:
        return None
    if not isinstance(points, dict):
        raise _fail(source, f"setup_points must be a dict of name -> [P, 2] points, got {type(points).__name__}")
    out = {}
    for name, value in points.items():
        a = _numeric(value, f"setup point {str(name)!r}", source)
        if a.shape == (2,):
            a = a[None]
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] == 0 or not np.isfinite(a).all():
            raise _fail(source, f"setup point {str(name)!r} must be finite [P, 2] points, got shape {a.shape}")
        out[str(name)] = a
    return out or None


# --------------------------------------------------------------------------------------------------
# Restricted unpickling (idtracker.ai .npy files)
# --------------------------------------------------------------------------------------------------


class _Ndarray:
    """Stands for numpy.ndarray in a pickle: accepted only as _reconstruct's first argument, never called."""


_NDARRAY = _Ndarray()


class _PickledDtype:
    """Stand-in for numpy.dtype: rebuilt from (spec, align, copy) and its state only if that state is canonical.

    numpy's own dtype.__setstate__ accepts any flags and sizes, so a crafted state (say an object
    dtype without its reference-counting flags) makes numpy read raw bytes as object pointers and
    crash the interpreter. Only simple dtypes whose state is exactly what numpy itself writes pass.
    """

    __slots__ = ("args", "dtype")

    def __init__(self, *args):
        self.args, self.dtype = args, None

    def __setstate__(self, state):
        args = self.args
        if len(args) != 3 or not isinstance(args[0], str) or not re.fullmatch(r"[biufcOUS][0-9]{1,6}", args[0]):
            raise pickle.UnpicklingError("unsupported dtype")
        dt = np.dtype(args[0])
        if not isinstance(state, tuple) or len(state) < 2 or state[1] not in ("<", ">", "|", "="):
            raise pickle.UnpicklingError("unsupported dtype state")
        if state[1] in ("<", ">"):
            dt = dt.newbyteorder(state[1])
        if dt.__reduce__()[1:] != ((args[0], False, True), state) or args[1:] != (False, True):
            raise pickle.UnpicklingError("unsupported dtype state")
        self.dtype = dt


def _dtype_of(proxy) -> np.dtype:
    if not isinstance(proxy, _PickledDtype) or proxy.dtype is None:
        raise pickle.UnpicklingError("an array refers to no valid dtype")
    return proxy.dtype


def _build_array(shape, dtype: np.dtype, fortran, raw) -> np.ndarray:
    """The array numpy would rebuild from (shape, dtype, fortran, raw data), after checking every part."""
    if not (isinstance(shape, tuple) and len(shape) <= 32 and all(type(n) is int and n >= 0 for n in shape)):
        raise pickle.UnpicklingError("bad array shape")
    count = math.prod(shape)
    if count > MAX_VALUES or not isinstance(fortran, bool):
        raise pickle.UnpicklingError("bad array header")
    if dtype.hasobject:  # object arrays are pickled as a list of their elements, in C order
        if not isinstance(raw, list) or len(raw) != count:
            raise pickle.UnpicklingError("bad object array data")
        out = np.empty(count, dtype=object)
        for i, value in enumerate(raw):
            out[i] = value
        return out.reshape(shape)
    if isinstance(raw, str):  # Python 2 pickles, read with encoding="latin1"
        raw = raw.encode("latin-1")
    if not isinstance(raw, bytes | bytearray) or len(raw) != count * dtype.itemsize:
        raise pickle.UnpicklingError("bad array data")
    if count == 0:
        return np.empty(shape, dtype=dtype)
    return np.frombuffer(raw, dtype=dtype, count=count).reshape(shape, order="F" if fortran else "C").copy(order="K")


class _PickledArray:
    """Stand-in for the empty array numpy's _reconstruct makes; its __setstate__ builds the real array."""

    __slots__ = ("array",)

    def __init__(self):
        self.array = None

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 5 and state[0] == 1:
            state = state[1:]
        if not (isinstance(state, tuple) and len(state) == 4):
            raise pickle.UnpicklingError("bad array state")
        shape, dtype, fortran, raw = state
        self.array = _build_array(shape, _dtype_of(dtype), fortran, raw)


def _reconstruct(subtype, shape, typecode):
    if subtype is not _NDARRAY:
        raise pickle.UnpicklingError("only plain numpy arrays are supported")
    return _PickledArray()


def _scalar(dtype, data):
    dt = _dtype_of(dtype)
    if isinstance(data, str):
        data = data.encode("latin-1")
    if dt.hasobject or not isinstance(data, bytes) or len(data) != dt.itemsize:
        raise pickle.UnpicklingError("bad numpy scalar")
    return np.frombuffer(data, dtype=dt, count=1)[0]


def _frombuffer(buf, dtype, shape, order):
    dt = _dtype_of(dtype)
    if dt.hasobject or order not in ("C", "F"):
        raise pickle.UnpicklingError("bad array buffer")
    return _ArrayValue(_build_array(shape, dt, order == "F", buf))


class _ArrayValue(_PickledArray):
    """An array already built (protocol-5 pickles), resolved like the others."""

    __slots__ = ()

    def __init__(self, array):
        self.array = array

    def __setstate__(self, state):
        raise pickle.UnpicklingError("unexpected array state")


def _latin1_encode(obj, encoding="utf-8", errors="strict"):
    """Stand-in for _codecs.encode, which protocol-2 pickles use to rebuild bytes from latin-1 text."""
    if not isinstance(obj, str) or encoding.lower().replace("_", "-") not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError("only _codecs.encode(str, 'latin1') is admitted")
    return obj.encode("latin-1", errors)


def _empty_bytes():
    """Stand-in for builtins.bytes, which protocol 0-2 pickles call with no argument for b""."""
    return b""


def _path_text(*parts):
    """Stand-in for pathlib paths (e.g. a video path): their text, never a filesystem object."""
    if not all(isinstance(p, str) for p in parts):
        raise pickle.UnpicklingError("bad path")
    return str(PurePosixPath(*parts))


def _allowed_globals() -> dict[tuple[str, str], object]:
    allowed: dict[tuple[str, str], object] = {("numpy", "ndarray"): _NDARRAY, ("numpy", "dtype"): _PickledDtype}
    for core in ("numpy.core", "numpy._core"):
        allowed[(f"{core}.multiarray", "_reconstruct")] = _reconstruct
        allowed[(f"{core}.multiarray", "scalar")] = _scalar
        allowed[(f"{core}.numeric", "_frombuffer")] = _frombuffer
    for mod in ("builtins", "__builtin__"):
        for name, obj in (("set", set), ("frozenset", frozenset), ("complex", complex), ("bytes", _empty_bytes)):
            allowed[(mod, name)] = obj
    allowed[("collections", "OrderedDict")] = OrderedDict
    allowed[("_codecs", "encode")] = _latin1_encode
    for mod in ("pathlib", "pathlib._local"):
        for name in ("Path", "PosixPath", "PurePath", "PurePosixPath", "WindowsPath", "PureWindowsPath"):
            allowed[(mod, name)] = _path_text
    return allowed


_ALLOWED = _allowed_globals()


class _RefusedGlobal(pickle.UnpicklingError):
    pass


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only what numpy arrays, numpy scalars and plain containers need.

    Admitted: numpy.core/numpy._core.multiarray._reconstruct and .scalar, numpy._core.numeric._frombuffer,
    numpy.ndarray, numpy.dtype, builtins set/frozenset/complex/bytes(), collections.OrderedDict, _codecs.encode
    (latin-1 only) and pathlib paths (as text). Each resolves to a checking stand-in, not to numpy's
    own constructors; any other global (os.system, builtins.eval, any class) raises before anything
    is called. load() returns a graph with stand-ins; use `restricted_loads` for the finished object.
    """

    def find_class(self, module, name):
        obj = _ALLOWED.get((module, name))
        if obj is None:
            raise _RefusedGlobal(f"{module}.{name}")
        return obj

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("persistent ids are not supported")


def _resolve(obj, memo: dict):
    """Replace the stand-ins in an unpickled graph by real arrays and dtypes (shared and cyclic refs kept)."""
    key = id(obj)
    if key in memo:
        return memo[key]
    if isinstance(obj, _PickledArray):
        if obj.array is None:
            raise pickle.UnpicklingError("an array has no state")
        out = memo[key] = obj.array
        if out.dtype.hasobject:
            for idx in np.ndindex(out.shape):
                out[idx] = _resolve(out[idx], memo)
        return out
    if isinstance(obj, _PickledDtype):
        memo[key] = _dtype_of(obj)
        return memo[key]
    if isinstance(obj, dict):
        out = memo[key] = type(obj)() if isinstance(obj, OrderedDict) else {}
        for k, v in obj.items():
            out[_resolve(k, memo)] = _resolve(v, memo)
        return out
    if isinstance(obj, list):
        out = memo[key] = []
        out.extend(_resolve(v, memo) for v in obj)
        return out
    if isinstance(obj, tuple | set | frozenset):
        memo[key] = type(obj)(_resolve(v, memo) for v in obj)
        return memo[key]
    return obj


def restricted_loads(data: bytes):
    """Unpickle bytes holding only numpy arrays/scalars and plain data; raise pickle.UnpicklingError else.

    The opcodes are first scanned with pickletools (pure Python, runs nothing), which refuses truncated
    or malformed pickles, including length fields larger than the data and memo indices far beyond
    it, before the C unpickler would allocate for them.
    """
    try:
        for op, arg, _ in pickletools.genops(data):
            # CPython grows its memo table up to the index named, so a crafted index exhausts memory
            if op.name in ("PUT", "BINPUT", "LONG_BINPUT") and not 0 <= int(arg) <= len(data):
                raise ValueError("memo index out of range")
    except Exception as e:
        raise pickle.UnpicklingError(f"malformed pickle ({type(e).__name__})") from None
    return _resolve(RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load(), {})


# --------------------------------------------------------------------------------------------------
# Readers
# --------------------------------------------------------------------------------------------------


def _read_npy(path: Path, src: str, fps, body_length) -> Tracks:
    with warnings.catch_warnings():  # numpy's advice to re-save Python 2 files is noise here
        warnings.simplefilter("ignore", UserWarning)
        return _read_npy_quietly(path, src, fps, body_length)


def _read_npy_quietly(path: Path, src: str, fps, body_length) -> Tracks:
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
            raise _fail(src, "the .npy header is damaged or of an unsupported version") from None
        if dtype.hasobject:
            return _from_pickled(_unpickle(f.read(), src), src, fps, body_length)
        count = math.prod(shape)
        if dtype.kind not in "iuf" or dtype.itemsize == 0:
            raise _fail(src, f"the array must hold numbers, got dtype {dtype}")
        if count > MAX_VALUES:
            raise _fail(src, f"the array has {count} values, more than the limit of {MAX_VALUES}")
        if len(shape) != 3 or shape[2] != 2:
            raise _fail(src, f"trajectories must have shape [T, N, 2], got {tuple(shape)}")
        if os.fstat(f.fileno()).st_size - f.tell() < count * dtype.itemsize:
            raise _fail(src, "the array data is truncated")
    try:
        array = np.load(path, allow_pickle=False)
    except Exception as e:
        raise _fail(src, f"the array data cannot be read ({type(e).__name__})") from None
    if fps is None:
        raise _fail(src, "a plain array carries no frame rate, pass fps=")
    return Tracks(array, fps, body_length, None, PX, src)


def _unpickle(data: bytes, src: str):
    """The object in a .npy file's pickled payload, read by restricted_loads; TracksError if refused."""
    try:
        obj = restricted_loads(data)
        if isinstance(obj, np.ndarray) and obj.dtype == object and obj.shape == ():
            obj = obj[()]
    except _RefusedGlobal as e:
        raise _fail(src, f"the pickle refers to {e}, which is not allowed in a tracking file") from None
    except Exception as e:
        why = str(e).strip().rstrip(".")[:80]
        raise _fail(src, f"the pickled contents are damaged or unsupported ({type(e).__name__}: {why})") from None
    return obj


def _from_pickled(obj, src, fps, body_length) -> Tracks:
    if isinstance(obj, np.ndarray):  # an object array of numbers
        if fps is None:
            raise _fail(src, "a plain array carries no frame rate, pass fps=")
        return Tracks(obj, fps, body_length, None, PX, src)
    if not isinstance(obj, dict):
        raise _fail(src, f"it holds a pickled {type(obj).__name__}, not an idtracker.ai dict or an array")
    if "trajectories" not in obj:
        keys = ", ".join(sorted(repr(str(k)) for k in obj)[:10])
        raise _fail(src, f"the pickled dict has no 'trajectories' entry (keys: {keys or 'none'})")
    if fps is None:
        fps = obj.get("frames_per_second", obj.get("fps"))
        if fps is None:
            raise _fail(src, "the file has no 'frames_per_second' entry, pass fps=")
    if body_length is None:
        body_length = obj.get("body_length")
    points = obj.get("setup_points")
    if isinstance(points, dict) and not points:
        points = None
    return Tracks(obj["trajectories"], fps, body_length, points, PX, src)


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
    if s.lower() in _MISSING_CELLS:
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
        raise _fail(src, "it is neither a .npy file nor UTF-8 text") from None
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip() and not line.lstrip().startswith("#")), None)
    if first is None:
        raise _fail(src, "the CSV file is empty")
    head = lines[first]
    delimiter = next((d for d in (",", "\t", ";") if d in head), ",")
    reader = csv.reader(io.StringIO("\n".join(lines[first:])), delimiter=delimiter, skipinitialspace=True)
    try:
        header = [c.strip().lower() for c in next(reader)]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            shown = ", ".join(repr(c[:20]) for c in header[:8])
            raise _fail(src, f"the CSV header lacks column(s) {', '.join(missing)} (found {shown})")
        repeated = [c for c in CSV_COLUMNS if header.count(c) > 1]
        if repeated:
            raise _fail(src, f"the CSV header repeats column(s) {', '.join(repeated)}")
        cols = [header.index(c) for c in CSV_COLUMNS]
        frames, ids, xy = [], [], []
        for row in reader:
            line = first + reader.line_num
            if not any(c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise _fail(src, f"line {line} has {len(row)} fields but the header has {len(header)}")
            cf, ci, cx, cy = (row[c] for c in cols)
            try:
                frames.append(_parse_frame(cf))
            except ValueError:
                raise _fail(src, f"line {line} has frame {cf.strip()[:20]!r}, which is not an integer") from None
            ident = ci.strip()
            if not ident:
                raise _fail(src, f"line {line} has an empty id")
            ids.append(ident)
            try:
                xy.append((_parse_coord(cx), _parse_coord(cy)))
            except ValueError:
                raise _fail(src, f"line {line} has a coordinate that is not a finite number") from None
    except csv.Error as e:
        raise _fail(src, f"it is not readable as CSV ({e})") from None
    if not frames:
        raise _fail(src, "the CSV file has a header but no data rows")
    order = _id_order(sorted(set(ids)))
    index = {name: k for k, name in enumerate(order)}
    frames_a = np.array(frames, dtype=np.int64)
    f0, f1 = int(frames_a.min()), int(frames_a.max())
    t, n = f1 - f0 + 1, len(order)
    if t * n * 2 > MAX_VALUES:
        raise _fail(src, f"frames {f0}..{f1} for {n} ids exceed the limit of {MAX_VALUES} values")
    flat = (frames_a - f0) * n + np.array([index[i] for i in ids], dtype=np.int64)
    uniq, counts = np.unique(flat, return_counts=True)
    if (counts > 1).any():
        dup = int(uniq[np.argmax(counts > 1)])
        raise _fail(src, f"frame {f0 + dup // n} of id {order[dup % n]!r} appears more than once")
    pos = np.full((t * n, 2), np.nan)
    pos[flat] = np.array(xy, dtype=np.float64)
    if fps is None:
        raise _fail(src, "a CSV file carries no frame rate, pass fps=")
    return Tracks(pos.reshape(t, n, 2), fps, body_length, None, PX, src, tuple(order), f0)


def load_tracks(path, *, fps: float | None = None, body_length: float | None = None) -> Tracks:
    """Read tracked trajectories from an idtracker.ai .npy, a plain numeric .npy [T, N, 2] or a CSV file.

    fps and body_length, when given, override the file's values; plain arrays and CSV files have no
    frame rate, so fps is then required (no default: a wrong frame rate would silently rescale every
    speed). Positions stay in the file's units ("px"); clean_tracks converts to body lengths.
    Raises TracksError, and only TracksError, for any problem with the file or these values.
    """
    if not isinstance(path, str | os.PathLike):
        raise _fail(repr(path), f"the path must be a string or os.PathLike, got {type(path).__name__}")
    p = Path(path)
    src = str(p)
    try:
        if fps is not None:
            fps = _positive(fps, "the frame rate (fps)", src)
        if body_length is not None:
            body_length = _positive(body_length, "the body length", src)
        if not p.exists():
            raise _fail(src, "the file does not exist")
        if not p.is_file():
            raise _fail(src, "it is not a regular file")
        with open(p, "rb") as f:
            magic = f.read(len(NPY_MAGIC))
        if magic == NPY_MAGIC:
            return _read_npy(p, src, fps, body_length)
        if p.suffix.lower() in (".npy", ".npz"):
            raise _fail(src, "it is not a NumPy .npy file (only .npy arrays and CSV files are read)")
        return _read_csv(p, src, fps, body_length)
    except TracksError:
        raise
    except OSError as e:
        raise _fail(src, f"it cannot be read ({e.strerror or type(e).__name__})") from None
    except Exception as e:  # a safety net: no other exception type escapes for a bad file
        raise _fail(src, f"its contents are not usable ({type(e).__name__})") from None


# --------------------------------------------------------------------------------------------------
# Cleaning
# --------------------------------------------------------------------------------------------------


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open (start, stop) ranges of True runs in a 1-D bool mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def interpolate_gaps(positions: np.ndarray, max_gap: int) -> np.ndarray:
    """Fill interior NaN gaps of at most max_gap frames linearly, per individual; a new array.

    positions [T, N, 2]. Gaps touching the first or last frame, and longer gaps, stay NaN.
    Example: x = 0, NaN, NaN, 3 -> 0, 1, 2, 3 when max_gap >= 2.
    """
    pos = np.array(positions, dtype=np.float64)
    t = np.arange(pos.shape[0])
    for n in range(pos.shape[1]):
        missing = np.isnan(pos[:, n, 0])
        gaps = [np.arange(s, e) for s, e in _runs(missing) if s > 0 and e < len(t) and e - s <= max_gap]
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
    (2) individuals present in fewer than min_valid_fraction of the frames after (1) are dropped
    (listed in `dropped`); (3) a centred moving average of odd width `smooth` (1 = none) ignoring
    NaN; (4) every `subsample`-th frame is kept; (5) frames where any kept individual is still NaN
    are marked invalid; (6) with to_body_lengths and a known body length, positions and setup points
    are divided by the body length (units "body_length"; otherwise the units are unchanged).
    dt = subsample / fps seconds. Raises TracksError when fewer than 2 individuals survive (2).
    """
    max_gap = _check_int(max_gap, "max_gap", 0)
    smooth = _check_int(smooth, "smooth", 1)
    subsample = _check_int(subsample, "subsample", 1)
    if smooth % 2 == 0:
        raise ValueError(f"smooth must be odd (a centred window), got {smooth}.")
    if not (isinstance(min_valid_fraction, numbers.Real) and 0.0 <= min_valid_fraction <= 1.0):
        raise ValueError(f"min_valid_fraction must be in [0, 1], got {min_valid_fraction!r}.")

    pos = interpolate_gaps(tracks.positions, max_gap)
    present = ~np.isnan(pos[..., 0])
    frac = present.mean(axis=0)
    keep = frac >= min_valid_fraction
    coverage = {i: float(f) for i, f in zip(tracks.ids, frac, strict=True)}
    if keep.sum() < 2:
        raise TracksError(
            f"Cannot use the tracks from {tracks.source}: only {int(keep.sum())} of {len(keep)} individuals "
            f"are present in at least {min_valid_fraction:.0%} of the frames after filling gaps of up to "
            f"{max_gap} frames, and at least 2 are needed."
        )
    pos = moving_average(pos[:, keep], smooth)[::subsample]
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
        clean, positions=clean.positions[sl].copy(), valid=clean.valid[sl].copy(), first_frame=first
    )
    return part(slice(0, k), clean.first_frame), part(slice(k, t), clean.first_frame + k * clean.frame_step)


# --------------------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------------------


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
