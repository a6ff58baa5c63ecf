"""Observation normalisation (Algorithm 2, line 4) with brax's Welford running statistics.

brax is imported lazily and quietly: importing it pulls in mujoco, which prints warnings.
"""

from __future__ import annotations

import contextlib
import functools
import io

import jax
import jax.numpy as jnp

STD_MIN = 0.05  # floor on the std: constant features (padding rows) must not blow up
CLIP = 10.0


@functools.cache
def _rs():
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        from brax.training.acme import running_statistics
    return running_statistics


def init(obs_size: int):
    """Fresh statistics for observations of `obs_size` features."""
    return _rs().init_state(jax.ShapeDtypeStruct((obs_size,), jnp.float32))


def update(state, obs: jax.Array):
    """Fold a batch of observations [..., D] into the statistics."""
    return _rs().update(state, obs.reshape(-1, obs.shape[-1]), std_min_value=STD_MIN)


def normalize(state, obs: jax.Array, enabled: bool = True) -> jax.Array:
    """(obs - mean) / std clipped to +-CLIP; the identity when `enabled` is False."""
    if not enabled:
        return obs
    return _rs().normalize(obs, state, max_abs_value=CLIP)
