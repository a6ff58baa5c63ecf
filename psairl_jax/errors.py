"""Exceptions that mean "bad input": the commands report them in one sentence with exit status 2."""

from __future__ import annotations


def _collect() -> tuple[type[BaseException], ...]:
    from psairl_jax.checkpoint import CheckpointError
    from psairl_jax.demos import DemosError
    from psairl_jax.loop import ResumeError
    from psairl_jax.run import UsageError
    from psairl_jax.tracks import TracksError

    # ValueError covers range checks in envs.make and TrainConfig.validate; OSError unwritable paths.
    return (UsageError, DemosError, TracksError, CheckpointError, ResumeError, ValueError, OSError)


BAD_INPUT_ERRORS = _collect()
