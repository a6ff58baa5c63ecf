"""The host loop's public import path (the loop is `psairl_jax.engine.loop`, `fit` the dispatcher's
one-run form in `psairl_jax.engine.runs`)."""

from psairl_jax.engine.loop import *  # noqa: F403
from psairl_jax.engine.loop import __all__ as _loop_names
from psairl_jax.engine.runs import fit

__all__ = [*_loop_names, "fit"]
