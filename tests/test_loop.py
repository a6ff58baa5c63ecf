"""The host loop (loop.py): chunking, logs, checkpoints of the whole runner state, bitwise resume,
one trace of the training program, and the divergence guard."""

import json
import os
import re
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.checkpoint import Checkpointer
from psairl_jax.engine.loop import DivergenceError, chunk_length, first_bad, load_policy
from psairl_jax.engine.program import HParams, TrainConfig, Trainer
from psairl_jax.engine.runs import fit

# Episodes of 12 steps inside rollouts of 8: six iterations cross four episode boundaries.
CFG = TrainConfig.from_flat(
    scenario="rendezvous",
    n_agents=3,
    n_neighbours=2,
    env_overrides=(("max_steps", 12),),
    n_envs=2,
    n_steps=8,
    n_iterations=6,
    n_epochs=2,
    n_minibatches=2,
)
CHUNK = 2  # three chunks; checkpoints after iterations 2, 4, 6 (fit keeps the newest two)
CFG_TRAINER = Trainer(CFG)


class CountingTrainer(Trainer):
    """Counts how often JAX traces `iteration` (a Python call happens only while tracing)."""

    def __init__(self, config):
        super().__init__(config)
        self.traces = 0

    def iteration(self, r, hp, expert=None):
        self.traces += 1
        return super().iteration(r, hp, expert)


def assert_trees_equal(a, b):
    """Bitwise equality of every leaf (typed keys compared through their key data)."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One uninterrupted run with a checkpoint after every chunk and a JSON-lines log."""
    root = tmp_path_factory.mktemp("fit")
    trainer = CountingTrainer(CFG)
    ckpt_dir, log = str(root / "ckpt"), str(root / "metrics.jsonl")
    runner, history, timings = fit(
        trainer, jax.random.key(0), ckpt_dir=ckpt_dir, log_path=log, progress=False, chunk=CHUNK
    )
    return {"trainer": trainer, "runner": runner, "history": history, "timings": timings, "ckpt": ckpt_dir, "log": log}


def copy_without_newest_step(src: str, dst: str) -> int:
    """Copy a checkpoint directory, delete its newest step (as if killed before it); return the newest kept."""
    shutil.copytree(src, dst)
    with Checkpointer(dst) as ck:
        steps = ck.all_steps()
    shutil.rmtree(os.path.join(dst, str(steps[-1])))
    return steps[-2]


def test_chunk_length_is_the_largest_divisor_not_above_the_target_share():
    assert chunk_length(100) == 5  # 100 / 20 = 5 divides 100
    assert chunk_length(90) == 3  # cap 4 does not divide 90; 3 does
    assert chunk_length(7) == 1  # fewer iterations than chunks
    assert chunk_length(60, target_chunks=4) == 15
    assert chunk_length(45, target_chunks=20) == 1  # cap 2 does not divide 45


def test_first_bad_names_the_earliest_non_finite_metric_and_its_index():
    nan = float("nan")
    metrics = {
        "finite": np.array([True, True, False]),
        "policy_loss": np.array([0.0, nan, 1.0]),
        "value_loss": np.array([0.0, 0.0, np.inf]),
        "episodes": np.array([0, 0, 1]),
    }
    assert first_bad(metrics) == (1, "policy_loss")
    # the flag alone (non-finite parameters, nothing in the reported metrics)
    assert first_bad({"finite": np.array([True, False]), "policy_loss": np.zeros(2)}) == (1, "parameters or rewards")
    assert first_bad({"finite": np.array([True, True]), "policy_loss": np.zeros(2)}) is None


def test_fit_traces_the_training_program_once_for_all_chunks(finished):
    assert finished["trainer"].traces == 1
    assert int(finished["runner"].iteration) == CFG.n_iterations
    assert finished["timings"]["compile_s"] > 0 and finished["timings"]["agent_steps_per_s"] > 0


def test_resuming_a_finished_run_trains_nothing_and_reports_no_rate(finished, tmp_path):
    """None, not NaN: the rate goes into results.json, and NaN is not JSON."""
    ckpt_dir = str(tmp_path / "ckpt")
    shutil.copytree(finished["ckpt"], ckpt_dir)
    runner, history, timings = fit(
        Trainer(CFG), jax.random.key(5), ckpt_dir=ckpt_dir, resume=True, progress=False, chunk=CHUNK
    )
    assert timings == {"compile_s": 0.0, "run_s": 0.0, "agent_steps_per_s": None}
    assert history == finished["history"]
    assert_trees_equal(runner, finished["runner"])


def test_history_and_log_hold_one_row_per_iteration(finished):
    history = finished["history"]
    assert [row["iteration"] for row in history] == list(range(1, 7))
    assert [row["agent_steps"] for row in history] == [i * 8 * 2 * 3 for i in range(1, 7)]
    assert all(np.isfinite(row["policy_loss"]) for row in history)
    with open(finished["log"]) as f:
        assert [json.loads(line) for line in f] == history


def test_checkpoint_round_trip_restores_the_whole_runner_state_bitwise(finished):
    """Parameters, Adam moments and counts, the discriminator, the observation statistics, env
    state, observations, PRNG key and counters all come back exactly."""
    template = jax.eval_shape(CFG_TRAINER.init, jax.random.key(0))
    with Checkpointer(finished["ckpt"]) as ck:
        assert ck.all_steps() == [4, 6]
        state, config, extra = ck.restore(template)
    assert config == {"train": CFG.to_dict()}
    assert extra["history"] == finished["history"]
    assert_trees_equal(state, finished["runner"])
    assert (
        int(state.norm.count) > 0 and int(state.opt_state[1][0].count) == 6 * CFG.ppo.n_epochs * CFG.ppo.n_minibatches
    )


def test_a_resumed_run_continues_from_the_saved_step_and_ends_bitwise_equal(finished, tmp_path):
    ckpt_dir = str(tmp_path / "ckpt")
    assert copy_without_newest_step(finished["ckpt"], ckpt_dir) == 4
    # A different key: a run that restarted from scratch instead of resuming would end elsewhere.
    runner, history, _ = fit(
        Trainer(CFG), jax.random.key(123), ckpt_dir=ckpt_dir, resume=True, progress=False, chunk=CHUNK
    )
    assert_trees_equal(runner.params, finished["runner"].params)
    assert_trees_equal(runner, finished["runner"])
    assert history == finished["history"]
    with Checkpointer(ckpt_dir) as ck:
        assert ck.all_steps() == [4, 6]


def test_a_huge_learning_rate_stops_training_naming_the_quantity_and_iteration(finished, tmp_path):
    """lr = 1e6 after resuming from step 4: the first diverged iteration is 5, nothing is saved
    after the last good checkpoint, and that checkpoint still restores."""
    ckpt_dir = str(tmp_path / "ckpt")
    copy_without_newest_step(finished["ckpt"], ckpt_dir)
    with pytest.raises(DivergenceError) as info:
        fit(
            Trainer(CFG),
            jax.random.key(0),
            HParams(lr=1e6),
            ckpt_dir=ckpt_dir,
            resume=True,
            progress=False,
            chunk=CHUNK,
        )
    message = str(info.value)
    match = re.search(r"non-finite (.+) at iteration (\d+)", message)
    assert match and match.group(1) and int(match.group(2)) == 5
    assert ckpt_dir in message and "last good checkpoint" in message
    template = jax.eval_shape(CFG_TRAINER.init, jax.random.key(0))
    with Checkpointer(ckpt_dir) as ck:
        assert ck.latest_step() == 4
        state, _, extra = ck.restore(template)
    assert int(state.iteration) == 4 and len(extra["history"]) == 4
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(state.params))


def test_load_policy_acts_like_the_trained_policy(finished):
    act, trainer, runner = load_policy(finished["ckpt"], deterministic=True)
    assert trainer.config == CFG
    assert_trees_equal(runner.params, finished["runner"].params)
    obs = finished["runner"].obs[0]  # [N, D]
    key = jax.random.key(1)
    expected = finished["trainer"].act_fn(finished["runner"].params, finished["runner"].norm, True)(key, obs, None)
    np.testing.assert_array_equal(np.asarray(act(key, obs)), np.asarray(expected))
