"""The vmapped strategy's one host loop (`psairl_jax.engine.vmapped`): its two callers,
`sweep.train_group(strategy="vmap")` and `train_many(strategy="vmap")`, both through
`engine.runs.train_runs`, train the same keys to bit-identical metrics, and a batch with one
diverging run raises naming that run and the iteration, as `train_run` does."""

from __future__ import annotations

import os
import sys

import jax
import numpy as np
import optax
import pytest

from psairl_jax import sweep
from psairl_jax.config import default_airl_config
from psairl_jax.engine import vmapped as vl
from psairl_jax.engine.loop import DivergenceError
from psairl_jax.engine.program import Expert, Trainer

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "experiments"))
import common  # noqa: E402


def _config():
    cfg = default_airl_config("vicsek", 4, 3)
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
        bc_warm_start=3,
        bc_batch=16,
        n_iterations=4,
    )


@pytest.fixture(scope="module")
def setup():
    trainer = Trainer(_config())
    k_o, k_a, k_n = jax.random.split(jax.random.key(7), 3)
    d = trainer.env.obs_size
    expert = Expert(
        jax.random.normal(k_o, (64, d)),
        jax.random.uniform(k_a, (64, 2), minval=-1.0, maxval=1.0),
        jax.random.normal(k_n, (64, d)),
    )
    return trainer, expert


def test_the_sweep_and_train_many_give_bit_identical_metrics_for_the_same_keys(setup):
    trainer, expert = setup
    cfg = trainer.config
    key_data = sweep.run_keys([3, 4, 5])
    lines: list[str] = []
    res, info = sweep.train_group(
        trainer,
        sweep.stack_hparams([cfg] * 3),
        key_data,
        expert,
        eval_modes=("stochastic",),
        eval_episodes=1,
        devices=jax.devices()[:1],
        iterations_per_call=2,
        strategy="vmap",
        log=lines.append,
    )
    assert info["chunks"] == 1 and info["iterations_per_call"] == 2
    # the sweep trains with k_train, the first half of each run's key (`Pieces.start`)
    k_train = jax.vmap(lambda k: jax.random.split(jax.random.wrap_key_data(k))[0])(key_data)
    runners, metrics, _ = common.train_many(
        trainer, k_train, expert, target_chunks=2, strategy="vmap", log=lines.append
    )
    assert metrics["mean_return"].shape == (3, 4) and runners.params["policy"] is not None
    np.testing.assert_array_equal(metrics["mean_return"], res["curve"])
    np.testing.assert_array_equal(metrics["policy_loss"][:, -1], res["policy_loss"])
    np.testing.assert_array_equal(np.all(metrics["finite"], axis=1), res["finite"])
    # three keys, three different runs (the curves are 0: 20 steps end no episode; the losses differ)
    assert np.all(res["finite"]) and len(np.unique(res["policy_loss"])) == 3
    norms = jax.vmap(optax.global_norm)(runners.params["policy"])  # the trained policies agree too
    np.testing.assert_allclose(np.asarray(norms), res["policy_norm"], rtol=1e-6)
    # both progress through the one loop's lines, each naming its chunk of runs
    assert any(m.startswith("[sweep]   chunk 1/1: iteration 4/4") for m in lines)
    assert any(m.startswith("[train]   chunk 1/1: iteration 2/4") for m in lines)


def test_a_vmapped_batch_with_one_diverging_run_names_that_run_and_the_iteration(setup):
    """Run 1's learning rate is infinite: its first Adam step makes its parameters non-finite
    (inf * 0 where a gradient is zero), so the guard stops the batch after the first chunk."""
    trainer, expert = setup
    cfg = trainer.config
    mesh = vl.batch_mesh(jax.devices()[:1])
    batch = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    hp = sweep.stack_hparams([cfg] * 3)
    hp["lr"] = np.asarray([cfg.hparams.lr, np.inf, cfg.hparams.lr], np.float32)
    nv = vl.row_counts(expert, 3)
    runners = vl.BatchedStart(lambda k, h, e: trainer.init(jax.random.wrap_key_data(k), h, e), mesh)(
        sweep.run_keys([0, 1, 2]), hp, expert, nv
    )
    h = type(cfg.hparams)(**{f: vl.global_array(v, batch) for f, v in hp.items()})
    args = (h, vl.global_array(nv, batch), expert)
    with pytest.raises(
        DivergenceError,
        match=r"training diverged \(run 1 of the batch\): non-finite .* at "
        r"iteration 1 of 4$",
    ):
        vl.train_chunks(vl.step_program(trainer, 2, mesh), runners, args, n_iterations=4, chunk=2)


def test_check_batch_names_the_earliest_run_and_skips_padding():
    finite = np.ones((3, 2), bool)
    loss = np.zeros((3, 2), np.float32)
    vl.check_batch({"finite": finite, "policy_loss": loss}, 4, 8, 3)  # all finite: no error
    finite[2, 0] = False  # run 2 first goes wrong at the chunk's first iteration (5 of 8)
    loss[0, 1] = np.nan  # run 0 at its second (6 of 8)
    with pytest.raises(
        DivergenceError,
        match=r"\(run 12 of the batch\): non-finite parameters or rewards at "
        r"iteration 5 of 8",
    ):
        vl.check_batch({"finite": finite, "policy_loss": loss}, 4, 8, 3, first_run=10)
    with pytest.raises(DivergenceError, match=r"\(run 0 of the batch\): non-finite policy_loss at iteration 6"):
        vl.check_batch({"finite": finite, "policy_loss": loss}, 4, 8, 2)  # row 2 is padding
