"""Caches that several processes may fill at once: an inter-process lock per entry, atomic publishing.

Runs started side by side (two cores, a cluster's job array) share caches on purpose: the expert
cache beside the run directories, the experiments' model caches, the paper grid's cell store. Each
entry is filled under a lock from the `filelock` library, held for the whole build:

- `entry_lock(target, purpose)`: the first process takes the lock and builds; the others wait, with
  one line naming the holder (what for, pid and host) and the entry, then find it built and reuse it.
- A holder that dies (kill -9, a node lost) frees the lock with it: filelock's native lock is an
  flock(2) lock, which the kernel drops with the last descriptor of the dead process, so a waiting
  process takes over at once. On file systems without flock filelock falls back to a soft lock
  file whose dead holder (a pid on the same host) is detected and reclaimed.
- `building(target)`: an entry is built in a hidden sibling directory and renamed into place when
  complete, so a reader never sees a half-written entry; a build killed midway is continued from
  that sibling by the next holder of the lock.
- `try_claim(target, purpose)`: the non-blocking form, for work that is skipped rather than awaited.

The lock file, `.<name>.lock`, and its holder note, `.<name>.lock.holder` (JSON: pid, host,
purpose, since), sit beside the entry. The note only feeds the waiting line; the lock itself decides.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator

import filelock

from psairl_jax.io import atomic_write

POLL_S = 0.1  # between attempts to take a busy lock: a waiter starts within this of the holder's end
NOTE_WAIT_S = 2.0  # how long a waiter looks for the holder's note before naming it "another process"


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def lock_path(target: str | os.PathLike) -> str:
    """The lock file of cache entry `target`: `.<name>.lock` beside it."""
    target = os.path.abspath(os.fspath(target))
    return os.path.join(os.path.dirname(target), f".{os.path.basename(target)}.lock")


def partial_path(target: str | os.PathLike) -> str:
    """Where entry `target` is built before it is published: `.<name>.partial` beside it."""
    target = os.path.abspath(os.fspath(target))
    return os.path.join(os.path.dirname(target), f".{os.path.basename(target)}.partial")


def holder(target: str | os.PathLike) -> dict | None:
    """The note of the process holding (or that last held) the lock of `target`, or None."""
    try:
        with open(lock_path(target) + ".holder", encoding="utf-8") as f:
            note = json.load(f)
    except (OSError, ValueError):
        return None
    return note if isinstance(note, dict) else None


def describe_holder(note: dict | None) -> str:
    """`note` for people: 'the expert for runs/a (pid 123 on node7, since 10:02:03)'."""
    if not note:
        return "another process"
    who = note.get("purpose", "another process")
    return f"{who} (pid {note.get('pid', '?')} on {note.get('host', '?')}, since {note.get('since', '?')})"


def _alive(note: dict | None) -> bool:
    """Whether the note is of a live process (one on another host is taken to be alive)."""
    if not note:
        return False
    if note.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(note.get("pid", -1)), 0)
    except ProcessLookupError:
        return False
    except (OSError, ValueError):
        return True  # it exists, and belongs to someone else
    return True


def _lock(target: str) -> filelock.FileLock:
    path = lock_path(target)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return filelock.FileLock(path, poll_interval=POLL_S)


def _write_note(target: str, purpose: str) -> None:
    note = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "purpose": purpose,
        "since": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }
    with contextlib.suppress(OSError):  # the note is for people; a full disk must not stop the lock
        atomic_write(lock_path(target) + ".holder", json.dumps(note) + "\n")


def _drop_note(target: str) -> None:
    with contextlib.suppress(OSError):
        note = holder(target)
        if note is not None and note.get("pid") == os.getpid() and note.get("host") == socket.gethostname():
            os.unlink(lock_path(target) + ".holder")


@contextlib.contextmanager
def entry_lock(
    target: str | os.PathLike, purpose: str, log: Callable[[str], None] = _stderr, timeout: float = -1
) -> Iterator[None]:
    """Hold the inter-process lock of cache entry `target` for the block.

    `purpose` says for whom the lock is held ("the expert for runs/a"); a process that finds the
    lock busy logs one line naming the holder and the entry, then waits (up to `timeout` seconds,
    negative: without end; then filelock.Timeout). Ctrl-C and SIGTERM interrupt the wait.
    """
    target = os.path.abspath(os.fspath(target))
    lock = _lock(target)
    start, wait = time.monotonic(), 0.0
    while True:
        try:
            lock.acquire(timeout=wait)
            break
        except filelock.Timeout:
            # the holder writes its note just after taking the lock: give it a moment before naming it
            note = holder(target)
            if not _alive(note) and time.monotonic() - start < NOTE_WAIT_S:
                wait = POLL_S
                continue
            log(f"[cache] waiting for {describe_holder(note if _alive(note) else None)} to finish {target}")
            left = -1 if timeout < 0 else max(0.0, timeout - (time.monotonic() - start))
            lock.acquire(timeout=left)
            break
    try:
        _write_note(target, purpose)
        yield
    finally:
        _drop_note(target)
        lock.release()


@contextlib.contextmanager
def try_claim(target: str | os.PathLike, purpose: str) -> Iterator[bool]:
    """Claim `target` without waiting: yields True (held for the block) or False (another process
    holds it; the block should leave the work to that process)."""
    target = os.path.abspath(os.fspath(target))
    lock = _lock(target)
    try:
        lock.acquire(timeout=0)
    except filelock.Timeout:
        yield False
        return
    try:
        _write_note(target, purpose)
        yield True
    finally:
        _drop_note(target)
        lock.release()


@contextlib.contextmanager
def building(target: str | os.PathLike) -> Iterator[str]:
    """The directory in which to build entry `target` (hold its `entry_lock`); renamed to `target`
    when the block ends without an exception, left in place (for the next build to continue) when
    it raises. `target` must not exist yet."""
    target = os.path.abspath(os.fspath(target))
    if os.path.exists(target):
        raise FileExistsError(f"cache entry {target} already exists")
    partial = partial_path(target)
    os.makedirs(partial, exist_ok=True)
    yield partial
    os.rename(partial, target)  # atomic on one file system: readers see no entry or the whole one
