"""The training program's public import path (the program itself is `psairl_jax.engine.program`)."""

from psairl_jax.engine.program import *  # noqa: F403
from psairl_jax.engine.program import __all__  # noqa: F401
