"""One result cell pinned across the engine's restructure (issue 25): a tiny Table II-like cell
(the grid profile's Vicsek PS-AIRL at N = 4 on the rule expert's demonstrations, two runs on 2 and 3
episodes, BC beside it) must train to the numbers recorded on the code before the restructure.

The figures were measured on the pre-restructure code (commit dd3b1e1); the tolerance (1e-5
relative) allows for another CPU's float rounding, far below what a changed program gives (a changed
key split, chunking, BC step or warm start moves these sums by 1e-3 or more)."""

from __future__ import annotations

import os
import sys

import jax
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "experiments"))
import common  # noqa: E402

from psairl_jax.engine.program import Trainer  # noqa: E402
from psairl_jax.evaluate import expert_act  # noqa: E402

RTOL = 1e-5


def _abs_sum(tree) -> float:
    return float(sum(np.abs(np.asarray(x, np.float64)).sum() for x in jax.tree.leaves(tree)))


@pytest.fixture(scope="module")
def cell():
    cfg = common.airl_config("vicsek", 4, budget=6000, profile="grid")
    cfg = cfg.with_fields(
        n_neighbours=3,
        hidden=(16,),
        g_hidden=(16,),
        h_hidden=(16,),
        n_epochs=2,
        disc_steps=2,
        bc_warm_start=30,
        policy_freeze=1,
        env_overrides=(("max_steps", 50),),
    )
    trainer = Trainer(cfg)
    demos = common.demos_for(
        trainer.env, trainer.env_params, expert_act(trainer.env, trainer.env_params), 3, source="rule"
    )
    n_valid = np.array([common.rows_of(m, demos.n_steps, 4) for m in (2, 3)], np.int32)
    return trainer, demos, n_valid


def test_the_pinned_cell_keeps_its_config_key(cell):
    trainer, _, _ = cell
    cfg = trainer.config
    assert (cfg.n_iterations, cfg.n_envs, cfg.agent_steps_per_iteration) == (3, 5, 2000)
    assert common.config_digest(cfg) == "d4dbb6c3"


def test_the_pinned_cell_trains_ps_airl_and_bc_to_the_recorded_numbers(cell):
    trainer, demos, n_valid = cell
    expert = common.prefix_expert(demos, trainer.env_params)
    keys = jax.numpy.stack([common.train_key(s) for s in (0, 1)])
    runners, metrics, _ = common.train_many(trainer, keys, expert, n_valid, log=lambda m: None)
    assert _abs_sum(runners.params) == pytest.approx(389.05338554328773, rel=RTOL)
    np.testing.assert_allclose(metrics["mean_return"][:, -1], [24.6271915435791, 22.469802856445312], rtol=RTOL)
    np.testing.assert_allclose(metrics["disc_loss"][:, -1], [0.5986274480819702, 0.5931684374809265], rtol=RTOL)
    bc, loss = common.bc_many(
        jax.random.split(jax.random.key(3), 2),
        demos,
        trainer.env_params,
        n_valid,
        (16,),
        steps=40,
        likelihood="censored",
        log=lambda m: None,
    )
    assert _abs_sum(bc) == pytest.approx(193.07627516398497, rel=RTOL)
    np.testing.assert_allclose(loss, [2.887467861175537, 2.962862491607666], rtol=RTOL)


def test_the_main_commands_training_and_bc_reach_the_recorded_numbers(cell):
    from psairl_jax import pipeline
    from psairl_jax.engine.runs import fit

    trainer, demos, n_valid = cell
    expert = common.prefix_expert(demos, trainer.env_params).with_rows(int(n_valid[0]))
    runner, history, _ = fit(trainer, common.train_key(0), None, expert, progress=False)
    # the first run of the batch above, trained alone by the main command's loop
    assert _abs_sum(runner.params) == pytest.approx(193.97997067990946, rel=RTOL)
    assert history[-1]["mean_return"] == pytest.approx(24.6271915435791, rel=RTOL)
    params, info = pipeline.train_bc_policy(
        demos, trainer.env_params, jax.random.key(4), None, (16,), likelihood="censored"
    )
    assert _abs_sum(params) == pytest.approx(94.93724829683197, rel=RTOL)
    assert info == {
        "best_val_loss": pytest.approx(1.7552688121795654, rel=RTOL),
        "epochs_run": 60,
        "samples_seen": 60 * 400,  # 60 epochs of one minibatch: the batch is capped at the 400 training rows
    }
