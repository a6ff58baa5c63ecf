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


def update(state, obs: jax.Array, weights: jax.Array | None = None):
    """Fold a batch of observations [..., D] into the statistics; `weights` [...] (0 or 1) leaves
    rows out (their values are ignored, NaN included)."""
    flat = obs.reshape(-1, obs.shape[-1])
    if weights is None:
        return _rs().update(state, flat, std_min_value=STD_MIN)
    w = weights.reshape(-1).astype(flat.dtype)
    flat = jnp.where(w[:, None] > 0, flat, 0.0)
    return _rs().update(state, flat, weights=w, std_min_value=STD_MIN)


def normalize(state, obs: jax.Array, enabled: bool = True) -> jax.Array:
    """(obs - mean) / std clipped to +-CLIP; the identity when `enabled` is False."""
    if not enabled:
        return obs
    return _rs().normalize(obs, state, max_abs_value=CLIP)
