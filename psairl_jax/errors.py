"""Exit statuses of the commands, what counts as bad input, and the log of a failed run.

    0 done; 1 an unexpected failure during a run (one line on stderr, the traceback in a log file,
    checkpoints kept for --resume); 2 bad input, rejected before anything runs; 3 divergence;
    130 interrupted (Ctrl-C); 143 terminated (SIGTERM, what `timeout` and cluster schedulers send),
    handled exactly as Ctrl-C is.

This module imports no command (psairl_jax.run imports it), and the project's exception types
only when `bad_input_errors` is called, so a bad flag is reported before jax is imported.
"""

from __future__ import annotations

import contextlib
import datetime
import gc
import logging
import os
import signal
import sys
import tempfile
import threading
import traceback
import warnings

from psairl_jax.faults import CAUSES, REMEDIES, fault_errno  # noqa: F401  (CAUSES: importable from here too)

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 128 + signal.SIGTERM  # 143, what a shell reports for a process ended by SIGTERM
ERROR_LOG = "error.log"


class UsageError(ValueError):
    """A bad flag or value, reported in one sentence with exit status 2."""


def bad_input_errors() -> tuple[type[BaseException], ...]:
    """What validation raises for bad input; only the checks that run before anything is trained
    may be answered with exit status 2, since elsewhere these types also mean internal failures."""
    from psairl_jax.checkpoint import CheckpointError
    from psairl_jax.demos import DemosError
    from psairl_jax.loop import ResumeError
    from psairl_jax.tracks import TracksError

    # ValueError covers range checks in envs.make and TrainConfig.validate; OSError unreadable paths.
    return (UsageError, DemosError, TracksError, CheckpointError, ResumeError, ValueError, OSError)


def one_line(e: BaseException) -> str:
    """The exception's message on one line (its type name when it has none)."""
    return " ".join(str(e).split()) or type(e).__name__


def failure_line(e: BaseException) -> str:
    """What failed, for people: the message, prefixed by the type unless the type is one of ours."""
    ours = type(e).__module__.startswith("psairl_jax")
    text = one_line(e).rstrip(".")
    return text if ours and str(e).strip() else f"{type(e).__name__}: {text}"


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread where Ctrl-C raises KeyboardInterrupt, so that every stage
    stops the same way: checkpoints closed and kept, one line, and --resume continues."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises `Terminated` (a KeyboardInterrupt) in the main thread.

    Python's default for SIGTERM is to die at once: no message, no cleanup, orbax's save threads cut
    off. Outside the main thread (where signal handlers cannot be set) the block changes nothing.
    """
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def interrupted(e: KeyboardInterrupt, after: str | None = "continue with --resume") -> int:
    """Report an interrupt in one line on stderr (`after`, when given, says what now); returns its
    exit status, 143 for SIGTERM and 130 for Ctrl-C."""
    what = "terminated (SIGTERM)" if isinstance(e, Terminated) else "interrupted"
    print(what + (f"; {after}" if after else ""), file=sys.stderr)
    return EXIT_TERMINATED if isinstance(e, Terminated) else EXIT_INTERRUPTED


def failure_message(e: BaseException, log_path: str | None) -> str:
    """The one line for a failure during a run: the cause (a full disk, no permission, a read-only
    file system named as such), where the traceback is, and that --resume continues."""
    where = f"the traceback is in {log_path}" if log_path else "no log file could be written"
    code = fault_errno(e)
    cause = f"{CAUSES[code]} ({failure_line(e)})" if code is not None else f"({failure_line(e)})"
    fixed = REMEDIES.get(code, "once the cause is fixed")
    sep = ": " if code is not None else " "
    return f"error: the run failed{sep}{cause}; {where}; its checkpoints are kept, so --resume continues it {fixed}"


def write_error_log(out: str, e: BaseException, notes: list[str] = ()) -> str | None:
    """Write the traceback of `e` (and `notes`: messages libraries logged meanwhile) to OUT/error.log.

    Falls back to the temporary directory when OUT cannot take it (a full disk, a read-only
    directory); returns the path written, or None when neither could be.
    """
    lines = [datetime.datetime.now().astimezone().isoformat(timespec="seconds") + "\n"]
    lines += traceback.format_exception(type(e), e, e.__traceback__)
    if notes:
        lines += [f"\nmessages logged during the run ({len(notes)}):\n"] + [n.rstrip() + "\n" for n in notes]
    text = "".join(lines)
    for directory in (out, tempfile.gettempdir()):
        path = os.path.join(directory, ERROR_LOG if directory == out else f"psairl_jax-{os.getpid()}-{ERROR_LOG}")
        try:
            with open(path, "w", encoding="utf-8") as f:
                f.write(text)
            return path
        except OSError:
            with contextlib.suppress(OSError):
                os.unlink(path)  # an empty or cut-off log would read as the whole story
    return None


# Loggers through which orbax's background work reports a failed save, once per task and thread.
NOISY_LOGGERS = ("asyncio", "absl")


@contextlib.contextmanager
def library_noise_to(notes: list[str]):
    """Collect into `notes`, instead of printing, what libraries report in the background.

    When a checkpoint write fails (a full disk), every one of orbax's background tasks and threads
    reports it: "Task exception was never retrieved" and "Event loop is closed" tracebacks through
    the asyncio and absl loggers and the exception hooks, hundreds of lines. The command reports the
    failure once and puts these in its error log. After a failure, garbage is collected so that
    abandoned tasks report here, and the loggers and hooks stay quiet afterwards: what is still
    referenced would report again when the process ends.
    """

    class Collect(logging.Handler):
        def emit(self, record):
            notes.append(self.format(record))

    def note(kind: str, exc: BaseException | None) -> None:
        if exc is not None:
            notes.append(f"{kind}: " + "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))

    handler = Collect()
    handler.setFormatter(logging.Formatter("%(name)s %(levelname)s: %(message)s"))
    loggers = [logging.getLogger(name) for name in NOISY_LOGGERS]
    saved = [(lg.propagate, lg.handlers[:]) for lg in loggers]
    hooks = (sys.excepthook, threading.excepthook, sys.unraisablehook)
    for lg in loggers:
        lg.handlers, lg.propagate = [handler], False
    sys.excepthook = lambda kind, value, tb: note("uncaught", value)  # C code printing an error lands here
    threading.excepthook = lambda args: note(f"thread {getattr(args.thread, 'name', '?')}", args.exc_value)
    sys.unraisablehook = lambda u: note(u.err_msg or "unraisable", u.exc_value)
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        # Abandoned coroutines of the failed save warn "coroutine ... was never awaited" when they
        # are collected (seen in CI, two lines after the message): into the log with the rest.
        warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: notes.append(
            f"{category.__name__}: {message}"
        )
        gc.collect()
        raise
    finally:
        if failed:
            # Futures of the failed save that are still referenced report it again when the process
            # ends ("Future exception was never retrieved", hundreds of lines, measured): the command
            # ends now, so after a failure these reports stay off the terminal for good.
            for lg in loggers:
                lg.handlers, lg.propagate = [logging.NullHandler()], False
            sys.excepthook = hooks[0]
            threading.excepthook = lambda args: None
            sys.unraisablehook = lambda unraisable: None
            warnings.showwarning = lambda *args, **kwargs: None
        else:
            for lg, (propagate, handlers) in zip(loggers, saved, strict=True):
                lg.handlers, lg.propagate = handlers, propagate
            sys.excepthook, threading.excepthook, sys.unraisablehook = hooks
