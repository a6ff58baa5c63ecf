"""Exit statuses of the commands, what counts as bad input, and the log of a failed run.

    0 done; 1 an unexpected failure during a run (one line on stderr, the traceback in a log file,
    checkpoints kept for --resume); 2 bad input, rejected before anything runs; 3 divergence;
    130 interrupted (Ctrl-C).

This module imports no command (psairl_jax.run imports it), and the project's exception types
only when `bad_input_errors` is called, so a bad flag is reported before jax is imported.
"""

from __future__ import annotations

import datetime
import os
import tempfile
import traceback

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130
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
            with open(path, "w", encoding="utf-8") as f:  # not atomic: a partial log beats none
                f.write(text)
            return path
        except OSError:
            continue
    return None
