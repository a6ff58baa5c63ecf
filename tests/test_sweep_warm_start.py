"""The sweep starts a run as `run` does: the BC warm start on the expert is part of its initialisation,
so a swept `bc_warm_start` changes the runs and a sweep's runner is `Trainer.init(key, hp, expert)`."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from psairl_jax import sweep
from psairl_jax.config import default_airl_config
from psairl_jax.engine.vmapped import BatchedStart
from psairl_jax.train import Expert, Trainer


def _config(bc_warm_start: int):
    cfg = default_airl_config("vicsek", 4, 3, budget=80)
    return cfg.with_fields(
        n_envs=1,
        n_steps=20,
        n_epochs=1,
        n_minibatches=1,
        disc_steps=1,
        policy_warmup=0,
        disc_batch=16,
        hidden=(8,),
        g_hidden=(8,),
        h_hidden=(8,),
        policy_freeze=0,
        bc_warm_start=bc_warm_start,
        bc_batch=16,
    )


@pytest.fixture(scope="module")
def expert():
    obs_size = Trainer(_config(0)).env.obs_size
    k_o, k_a, k_n = jax.random.split(jax.random.key(7), 3)
    return Expert(
        jax.random.normal(k_o, (64, obs_size)),
        jax.random.uniform(k_a, (64, 2), minval=-1.0, maxval=1.0),
        jax.random.normal(k_n, (64, obs_size)),
    )


def _policy(runner, b=None):
    tree = runner.params["policy"] if b is None else jax.tree.map(lambda x: x[b], runner.params["policy"])
    return jax.tree.leaves(jax.device_get(tree))


def test_the_sweep_starts_each_run_from_the_warm_start_that_run_trains(expert):
    """The batched start of `train_group` on two seeds: each runner's policy is `Trainer.init(k_train,
    hp, expert)` (what `loop.fit` starts from in `run`), not the cold `init` without the expert."""
    from jax.sharding import Mesh

    cfg = _config(5)
    trainer = Trainer(cfg)
    keys = sweep.run_keys([3, 4])
    hp = sweep.stack_hparams([cfg, cfg])
    start = BatchedStart(sweep.Pieces(trainer), Mesh(np.asarray(jax.devices()[:1]), ("batch",)))
    runners, _ = start(keys, hp, expert)
    init = jax.jit(trainer.init)
    for b, key_data in enumerate(keys):
        k_train, _ = jax.random.split(jax.random.wrap_key_data(key_data))
        warm, cold = init(k_train, cfg.hparams, expert), init(k_train, cfg.hparams, None)
        for got, want in zip(_policy(runners, b), _policy(warm), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        assert not all(np.allclose(a, c) for a, c in zip(_policy(runners, b), _policy(cold), strict=True))
