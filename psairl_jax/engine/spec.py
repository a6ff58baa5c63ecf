"""What a batch of runs is made of and what comes back, shared by every strategy (`engine.runs`):
each run's own inputs (`Run`), numpy copies of trees that cross a process boundary (`to_host`,
`from_host`), the final policy's score (`score_final`) and the stacking of per-run outputs.

Axes: B runs.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS


class Run(NamedTuple):
    """One run's own inputs: key uint32 [2] (key data of its training key), hp {HParams field:
    float} (None: the config's own HParams; an HParams: used as it is, as `fit` passes it), n_valid (expert rows it
    samples from; None: all), disc_params (numpy tree replacing the initial discriminator
    parameters, a frozen learned reward; None: keep), eval_key uint32 [2] (key data of its
    evaluation key; None: no evaluation)."""

    key: np.ndarray
    hp: dict | None = None
    n_valid: int | None = None
    disc_params: Any = None
    eval_key: np.ndarray | None = None


class KeyData(NamedTuple):
    """A typed PRNG key sent between processes as its raw key data."""

    data: np.ndarray


def to_host(tree):
    """numpy copy of a tree (typed keys as KeyData), picklable without jax."""
    import jax

    def one(x):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return KeyData(np.asarray(jax.random.key_data(x)))
        return np.asarray(x)

    return jax.tree.map(one, tree)


def from_host(tree):
    """Inverse of to_host: jax arrays, typed keys rebuilt."""
    import jax
    import jax.numpy as jnp

    def one(x):
        return jax.random.wrap_key_data(jnp.asarray(x.data)) if isinstance(x, KeyData) else jnp.asarray(x)

    return jax.tree.map(one, tree, is_leaf=lambda x: isinstance(x, KeyData))


def score_final(trainer, runner, k_eval, eval_modes: tuple, eval_episodes: int) -> dict:
    """{score_<mode> [], policy_norm []}: the final policy scored on `eval_episodes` fresh episodes
    per evaluation mode (deterministic: the mean action); jittable, vmappable."""
    import jax.numpy as jnp
    import optax

    from psairl_jax.rollout import score_episodes

    out = {"policy_norm": optax.global_norm(runner.params["policy"])}
    for mode in eval_modes:
        act = trainer.act_fn(runner.params, runner.norm, deterministic=mode == "deterministic")
        out[f"score_{mode}"] = jnp.mean(score_episodes(trainer.env, trainer.env_params, act, k_eval, eval_episodes))
    return out


def hp_dict(hp) -> dict:
    """{HParams field: float} of an HParams (or of a dict with those fields)."""
    return {f: float(hp[f] if isinstance(hp, dict) else getattr(hp, f)) for f in HPARAM_FIELDS}


def stack_outputs(outs: list[dict], name: str) -> dict:
    """{field: numpy [B, ...]} of one per-run output ("metrics" or "scores") over the batch."""
    return {k: np.stack([np.asarray(o[name][k]) for o in outs]) for k in outs[0][name]}


def stack_runners(outs: list[dict]):
    """The runs' final runners as one tree with a leading [B] axis (jax arrays, typed keys)."""
    import jax

    trees = [from_host(o["runner"]) for o in outs]
    return jax.tree.map(lambda *x: jax.numpy.stack(x), *trees)
