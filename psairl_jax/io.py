"""Result files: one atomic write and strict JSON, shared by every command that writes files.

`atomic_write` writes a temporary file beside the target, syncs it and renames it over the
target, so a reader (or a resumed run after kill -9) sees the old file or the new one, never a
partial one; `atomic_path` does the same for writers that need a file name (figures, whose format
follows the name's ending). The temporary file is created with mode 0666 minus the umask, like
`open`, so result files and figures end up 0644 under the usual umask (mkstemp would make them 0600).

`dumps` writes strict JSON (RFC 8259): NaN and infinities become null, since `NaN` and
`Infinity` are not JSON and strict parsers reject them; numpy scalars and arrays become numbers
and lists, tuples lists.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Callable, Iterable, Iterator
from typing import Any, BinaryIO

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[str]:
    """A fresh temporary path beside `path`, `.<name>.<random>.tmp<suffix>`, for writers that need a
    real file name with a given ending (matplotlib's and Pillow's writers pick the format from it).

    The file exists, empty, with mode 0666 minus the umask (like `open`); whatever the block writes
    there is synced and renamed over `path` when the block ends, and removed if the block raises.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    while True:
        tmp = os.path.join(directory, f".{base}.{secrets.token_hex(4)}.tmp{suffix}")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # the umask applies, as for open()
            break
        except FileExistsError:
            continue
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _sync_directory(directory)


def atomic_write(path: str | os.PathLike, data: str | bytes | Callable[[BinaryIO], None], *, suffix: str = "") -> None:
    """Write `data` (text as UTF-8, bytes, or a function that writes into a binary file) to `path`
    atomically, through a temporary file ending in `suffix` (see `atomic_path`)."""
    with atomic_path(path, suffix) as tmp, open(tmp, "wb") as f:
        if callable(data):
            data(f)
        else:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)


def _sync_directory(directory: str) -> None:
    """Make the rename itself durable; not every file system lets a directory be opened or synced."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def finite(obj: Any) -> Any:
    """`obj` as plain JSON values: non-finite floats -> None, numpy values -> Python, tuples -> lists."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any, *, indent: int | None = None, default: Callable | None = None, sort_keys: bool = False) -> str:
    """Strict JSON text of `obj` (see `finite`); raises TypeError for anything JSON cannot hold."""
    return json.dumps(finite(obj), indent=indent, default=default, sort_keys=sort_keys, allow_nan=False)


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 2, default: Callable | None = None) -> None:
    """Strict JSON of `obj`, newline-terminated, written atomically to `path`."""
    atomic_write(path, dumps(obj, indent=indent, default=default) + "\n")


def jsonl(rows: Iterable[Any]) -> str:
    """Strict JSON lines: one object per line, each line newline-terminated."""
    return "".join(dumps(row) + "\n" for row in rows)


def write_jsonl(path: str | os.PathLike, rows: Iterable[Any]) -> None:
    """Strict JSON lines written atomically to `path`."""
    atomic_write(path, jsonl(rows))


def _reject_constant(token: str):
    raise ValueError(f"{token} is not JSON")


def loads(text: str) -> Any:
    """Parse strict JSON: NaN, Infinity and -Infinity are refused (ValueError), as other parsers refuse them."""
    return json.loads(text, parse_constant=_reject_constant)
