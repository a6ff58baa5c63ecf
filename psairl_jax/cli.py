"""Command-line helpers of every command (`run`, `sweep`, the experiment scripts): an ArgumentParser
that raises a one-sentence `UsageError` (exit status 2) instead of printing its usage and exiting,
and the checks of numbers from flags and config files, each failure one sentence naming the value.

This module imports only `errors` and the standard library, so a bad flag is reported before jax is
imported and every command can use it without an import circle.
"""

from __future__ import annotations

import argparse
import math
import numbers

from psairl_jax.errors import UsageError

__all__ = [
    "FLOAT32_MAX",
    "Parser",
    "UsageError",
    "at_least",
    "bool_value",
    "field_overrides",
    "int_value",
    "is_int",
    "is_real",
    "real_value",
]

FLOAT32_MAX = 3.4028234663852886e38


class Parser(argparse.ArgumentParser):
    """argparse that raises `error` (UsageError, or the subclass given) with argparse's one-sentence
    message, instead of printing the usage and exiting."""

    def __init__(self, *args, error: type[UsageError] = UsageError, **kwargs):
        super().__init__(*args, **kwargs)
        self.error_type = error

    def error(self, message):  # one sentence, exit 2, no usage dump
        raise self.error_type(message)


def is_int(v) -> bool:
    """An integer, and not a bool."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def is_real(v) -> bool:
    """A real number (integers included), and not a bool; it may be infinite or NaN."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def int_value(name: str, v, minimum: int, maximum: int | None = None) -> int:
    """An integer in [minimum, maximum]; integral floats (1e6 in JSON) are accepted."""
    if is_real(v) and not is_int(v) and math.isfinite(v) and float(v).is_integer():
        v = int(v)
    if not is_int(v):
        raise UsageError(f"{name} must be an integer, got {v!r}")
    at_least(name, v, minimum)
    if maximum is not None and v > maximum:
        raise UsageError(f"{name} must be at most {maximum}, got {v}")
    return int(v)


def at_least(name: str, v, minimum) -> None:
    """Nothing for None (a flag left at its default) or v >= minimum; else a UsageError naming `name`."""
    if v is not None and v < minimum:
        raise UsageError(f"{name} must be at least {minimum}, got {v}")


def real_value(name: str, v) -> float:
    """A finite number within float32 range (what the networks and optimisers compute in)."""
    if not is_real(v) or not math.isfinite(v) or abs(v) > FLOAT32_MAX:
        raise UsageError(f"{name} must be a finite number within float32 range, got {v!r}")
    return float(v)


def bool_value(name: str, v) -> bool:
    """True or false itself (a JSON boolean), not a number or a string."""
    if not isinstance(v, bool):
        raise UsageError(f"{name} must be true or false, got {v!r}")
    return v


def field_overrides(items) -> dict:
    """{field: JSON value} from repeated `--set FIELD=VALUE` flags; a malformed one is a UsageError."""
    import json

    out = {}
    for item in items:
        field, sep, value = item.partition("=")
        if not sep:
            raise UsageError(f"--set {item!r}: expected FIELD=VALUE")
        try:
            out[field] = json.loads(value)
        except json.JSONDecodeError:
            raise UsageError(f"--set {item!r}: the value is not JSON") from None
    return out
