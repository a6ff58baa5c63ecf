"""Worker processes for batches of runs on a CPU: one process per core, each with XLA on one thread.

Why: on a small CPU, XLA's intra-op threading does not pay for these small programs (pinned to one
core PS-PPO trains at about the rate it reaches on two), and vmapping runs side by side is slower
still (the working set grows with the batch and batched gathers run less efficiently). So the cores
are used by running whole runs side by side in separate processes, each pinned to its own core with
XLA limited to one thread, each running its share of the runs one after another with the
single-run program.

A `Pool` starts its workers as fresh interpreters (XLA reads its flags when jax starts its
backend, and a forked jax is unsafe), passes each one a context once (the trainer,
the expert data: large, so not resent with every run) and then hands out items one at a time to
whichever worker is free (load balancing; a run's result does not depend on which worker ran it).
The workers share a persistent XLA compilation cache, so programs compiled once are read back by
later workers and later commands instead of being recompiled.

Messages on each worker's socket: parent -> worker ("path", sys.path) first, then ("context",
token, payload), ("item", token, fn, index, item), ("stop",); worker -> parent ("log", text),
("result", index, value), ("error", index, exception, traceback text).
"""

from __future__ import annotations

import contextlib
import os
import sys
import traceback

ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def usable_cores() -> list[int]:
    """The cores this process may run on (sorted)."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def cache_dir() -> str | None:
    """The persistent XLA compilation cache the workers share (`psairl_jax.compile_cache.directory()`),
    or None when this process turned the cache off (`--no-compile-cache`)."""
    from psairl_jax import compile_cache

    return compile_cache.for_workers()


def _has_fileno(stream) -> bool:
    try:
        stream.fileno()
        return True
    except (AttributeError, OSError, ValueError):  # a captured stream (pytest) has none
        return False


class Channel:
    """What a worker's function may tell the parent: log(text), a progress line (in this process,
    without a connection: passed to `log`)."""

    def __init__(self, conn=None, log=None):
        self.conn, self._log = conn, log

    def log(self, text: str) -> None:
        if self.conn is not None:
            self.conn.send(("log", text))
        elif self._log is not None:
            self._log(text)


def _exit_with_parent() -> None:
    """A thread that ends this worker when its parent dies (a killed command must not leave workers
    training on): the socket's end-of-file is only seen between items."""
    import threading
    import time

    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _serve(conn, core: int | None, cache: str) -> None:
    """A worker's life: pin, configure jax, then answer messages until ("stop",) or a closed pipe."""
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    _exit_with_parent()
    kind, path = conn.recv()
    if kind == "path":
        sys.path[:] = path
    from psairl_jax import compile_cache  # after the parent's sys.path

    # the parent checked the directory and warned once if it was unusable ("-": it is off)
    if cache == "-":
        compile_cache.disable()
    else:
        compile_cache.enable(cache, warn=lambda _: None)
    contexts: dict = {}

    chan = Channel(conn)

    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == "stop":
            return
        if msg[0] == "context":
            contexts.clear()  # one context at a time: drop the last one's data and programs
            contexts[msg[1]] = {"payload": msg[2], "cache": {}}
            continue
        _, token, fn, index, item = msg
        try:
            ctx = contexts[token]
            value = fn(ctx["payload"], item, ctx["cache"], chan)
        except BaseException as e:  # noqa: BLE001 - sent to the parent, which raises it
            try:
                conn.send(("error", index, e, traceback.format_exc()))
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                conn.send(("error", index, RuntimeError(f"{type(e).__name__}: {e}"), traceback.format_exc()))
            if isinstance(e, KeyboardInterrupt):
                return
            continue
        conn.send(("result", index, value))


class Pool:
    """`n` worker processes, worker i pinned to usable core i (mod the core count), XLA on one thread
    in each. Use as a context manager, or call close().

    map(fn, payload, items, log, fingerprint) -> [fn(payload, item, cache, chan) for item in items],
    computed in the workers: `fn` a module-level function (it is pickled by reference), `payload`
    sent once to each worker (not again while `fingerprint`, when given, stays the same), `cache` a
    dict a worker keeps for one payload (compiled programs), `chan` a `Channel` (progress lines go
    to the parent's `log`). The first error raised in a worker is raised here.

    The workers are `python -m psairl_jax.engine.workers` child processes (not multiprocessing's spawn,
    which re-runs the caller's main script in each child), each talking over one end of a socket
    pair; they get this process's sys.path (so what the payload references imports there too),
    write their stdout to this process's stderr, and stop when the pool closes or this process dies.
    """

    def __init__(self, n: int, cache: str | None = None, pin: bool = False):
        import socket
        import subprocess
        from multiprocessing.connection import Connection

        cores = usable_cores()
        from psairl_jax.compile_cache import writable

        self.cache = cache or cache_dir()
        if self.cache and writable(self.cache) is not None:
            self.cache = None  # unusable: the workers compile without it, as the parent does
        self.conns, self.procs = [], []
        self._token, self._fingerprint = 0, None
        env = dict(os.environ)
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {ONE_THREAD}".strip()
        try:
            for i in range(n):
                mine, theirs = socket.socketpair()
                core = str(cores[i % len(cores)]) if pin and len(cores) > 1 else "-"
                cmd = [sys.executable, "-m", "psairl_jax.engine.workers", str(theirs.fileno()), core, self.cache or "-"]
                proc = subprocess.Popen(
                    cmd,
                    pass_fds=(theirs.fileno(),),
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=sys.stderr.fileno() if _has_fileno(sys.stderr) else None,
                )
                theirs.close()
                conn = Connection(mine.detach())
                conn.send(("path", list(sys.path)))
                self.conns.append(conn)
                self.procs.append(proc)
        except BaseException:
            self.close()
            raise

    @property
    def size(self) -> int:
        return len(self.procs)

    def map(self, fn, payload, items: list, log=None, fingerprint=None) -> list:
        from multiprocessing.connection import wait

        log = log or (lambda m: None)
        fresh = fingerprint is None or fingerprint != self._fingerprint
        if fresh:  # else the workers keep their payload and compiled programs
            self._token += 1
            for c in self.conns:
                c.send(("context", self._token, payload))
        self._fingerprint = fingerprint
        token = self._token
        results: list = [None] * len(items)
        todo = list(range(len(items)))[::-1]
        busy: dict = {}  # conn -> item index
        idle = list(self.conns)
        # with new programs the first worker runs its first item alone; the others start when it
        # returns and read its programs from the shared cache (one compile's CPU instead of n)
        started = not fresh

        def hand_out():
            while todo and idle and failure is None and (started or not busy):
                c = idle.pop(0)
                i = todo.pop()
                c.send(("item", token, fn, i, items[i]))
                busy[c] = i

        failure = None
        hand_out()
        while busy:
            for c in wait(list(busy)):
                try:
                    msg = c.recv()
                except (EOFError, OSError):
                    raise RuntimeError(f"a worker process died while running item {busy[c]}") from None
                if msg[0] == "log":
                    log(msg[1])
                    continue
                del busy[c]
                idle.append(c)
                started = True
                if msg[0] == "error":
                    failure = failure or msg
                else:
                    results[msg[1]] = msg[2]
                hand_out()
        if failure is not None:
            _, i, exc, tb = failure
            if not isinstance(exc, (ValueError, ArithmeticError, RuntimeError, KeyboardInterrupt)):
                print(tb, file=sys.stderr)
            raise exc
        return results

    def close(self) -> None:
        import subprocess

        for c in self.conns:
            with contextlib.suppress(Exception):
                c.send(("stop",))
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.terminate()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=5)
        for c in self.conns:
            with contextlib.suppress(Exception):
                c.close()
        self.conns, self.procs = [], []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def main(argv: list[str]) -> int:
    """`python -m psairl_jax.engine.workers FD CORE CACHE`: serve on the socket FD (CORE "-": not pinned;
    CACHE "-": no compilation cache)."""
    from multiprocessing.connection import Connection

    fd, core, cache = argv
    _serve(Connection(int(fd)), None if core == "-" else int(core), cache)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
