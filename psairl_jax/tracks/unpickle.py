"""A restricted unpickler for idtracker.ai .npy files (pickled dicts of numpy arrays).

It admits only the few globals numpy arrays, numpy scalars and plain containers need; anything else
(a pickled ``os.system``, say) is refused before it is called. Even the admitted ones resolve to
checking stand-ins that rebuild arrays from validated (shape, dtype, bytes), because numpy's own
dtype/array __setstate__ trusts its input and a crafted state crashes the interpreter.
"""

from __future__ import annotations

import io
import math
import pickle
import pickletools
import re
from collections import OrderedDict
from pathlib import PurePosixPath

import numpy as np

MAX_VALUES = 2**28  # largest accepted T * N * 2 (2 GiB of float64): bigger files are refused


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


class RefusedGlobal(pickle.UnpicklingError):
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
            raise RefusedGlobal(f"{module}.{name}")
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
