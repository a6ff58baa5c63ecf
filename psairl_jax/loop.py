"""The host loop's public import path (the loop itself is `psairl_jax.engine.loop`)."""

from psairl_jax.engine.loop import *  # noqa: F403
from psairl_jax.engine.loop import __all__  # noqa: F401
