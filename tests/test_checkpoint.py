"""Checkpointer: bitwise round trips of a realistic training state, step bookkeeping, crashes."""

import logging
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.checkpoint import Checkpointer, CheckpointError

CONFIG = {"scenario": "rendezvous", "n_agents": 4, "lr": 3e-4, "hidden": [64, 64]}


def make_state(seed: int) -> dict:
    """A small state with every kind of leaf training carries: flax, optax, brax, keys, steps."""
    import flax.linen as nn
    import optax
    from brax.training.acme import running_statistics

    key = jax.random.key(seed)
    params = nn.Dense(3).init(key, jnp.ones((1, 2)))
    tx = optax.adam(1e-3)
    opt_state = tx.init(params)
    grads = jax.tree.map(lambda p: jnp.full_like(p, 0.5 + seed), params)
    _, opt_state = tx.update(grads, opt_state, params)  # count becomes 1, moments non-zero
    stats = running_statistics.init_state(jnp.zeros((2,)))
    stats = running_statistics.update(stats, jnp.arange(10.0).reshape(5, 2) * (seed + 1))
    return {
        "params": params,
        "opt_state": opt_state,
        "obs_stats": stats,
        "key": jax.random.fold_in(key, 1),
        "env_keys": jax.random.split(key, 3),
        "rbg_key": jax.random.key(seed, impl="rbg"),
        "step": jnp.asarray(100 * seed, jnp.int32),
        "updates": 10 * seed,  # a plain Python int leaf
    }


def assert_bitwise_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert type(x) is type(y) or (isinstance(x, jax.Array) and isinstance(y, jax.Array))
        if getattr(x, "dtype", None) is not None and jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            assert x.dtype == y.dtype  # same key implementation
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def test_round_trip_of_a_training_state_is_bitwise(tmp_path):
    state = make_state(1)
    with Checkpointer(tmp_path / "ckpt") as ckpt:
        ckpt.save(5, state, CONFIG, {"return": np.float32(1.5), "curve": jnp.arange(3)})
        restored, config, extra = ckpt.restore(make_state(0))
    assert_bitwise_equal(restored, state)
    assert config == CONFIG
    assert extra == {"return": 1.5, "curve": [0, 1, 2]}
    assert jax.random.key_impl(restored["rbg_key"]) == jax.random.key_impl(state["rbg_key"])


def test_an_abstract_template_is_enough_to_restore(tmp_path):
    state = make_state(2)
    template = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype) if isinstance(x, jax.Array) else x, make_state(0)
    )
    with Checkpointer(tmp_path) as ckpt:
        ckpt.save(1, state, CONFIG)
        restored, _, extra = ckpt.restore(template)
    assert_bitwise_equal(restored, state)
    assert extra == {}


def test_latest_step_honours_max_to_keep_and_explicit_steps_restore(tmp_path):
    template = make_state(0)
    with Checkpointer(tmp_path, max_to_keep=2) as ckpt:
        assert ckpt.latest_step() is None and ckpt.all_steps() == []
        for step in (0, 10, 20, 30):
            ckpt.save(step, make_state(step // 10), {**CONFIG, "saved_at": step}, {"step": step})
            assert ckpt.latest_step() == step
        assert ckpt.all_steps() == [20, 30]
        state, config, extra = ckpt.restore(template, step=20)
        assert_bitwise_equal(state, make_state(2))
        assert config["saved_at"] == 20 and extra == {"step": 20}
        assert ckpt.read_config(20)["saved_at"] == 20
        assert ckpt.read_config() == {**CONFIG, "saved_at": 30}
    # A new Checkpointer (e.g. a later evaluation run) sees the same steps.
    with Checkpointer(str(tmp_path)) as again:
        assert again.all_steps() == [20, 30]
        assert again.read_config()["saved_at"] == 30


def test_missing_steps_and_mismatched_templates_are_one_line_checkpoint_errors(tmp_path):
    with Checkpointer(tmp_path) as ckpt:
        with pytest.raises(CheckpointError, match="no finished checkpoint"):
            ckpt.restore(make_state(0))
        with pytest.raises(CheckpointError, match="no finished checkpoint"):
            ckpt.read_config()
        ckpt.save(3, make_state(0), CONFIG)
        with pytest.raises(CheckpointError, match=r"no step 4 \(available: \[3\]\)"):
            ckpt.restore(make_state(0), step=4)
        wrong = make_state(0)
        wrong["params"]["params"]["kernel"] = jnp.zeros((5, 3))
        with pytest.raises(CheckpointError, match=r"'params/params/kernel' has shape \(2, 3\) stored but \(5, 3\)"):
            ckpt.restore(wrong)
        wrong = {**make_state(0), "value_params": {"w": jnp.zeros(2)}}
        del wrong["rbg_key"]
        with pytest.raises(CheckpointError) as err:
            ckpt.restore(wrong)
        assert "\n" not in str(err.value) and "step 3" in str(err.value)
        assert "['rbg_key']" in str(err.value) and "['value_params/w']" in str(err.value)
        with pytest.raises(CheckpointError, match="step 3 is already saved"):
            ckpt.save(3, make_state(0), CONFIG)
        with pytest.raises(CheckpointError, match="step 3 is already saved"):
            ckpt.save(2, make_state(0), CONFIG)
        with pytest.raises(TypeError, match="config"):
            ckpt.save(4, make_state(0), {"fn": print})
        assert ckpt.all_steps() == [3]


def test_a_file_where_the_directory_should_be_is_a_checkpoint_error(tmp_path):
    (tmp_path / "ckpt").write_text("not a directory")
    with pytest.raises(CheckpointError, match="not a directory"):
        Checkpointer(tmp_path / "ckpt")


def test_a_save_that_crashed_before_finalising_is_not_a_checkpoint(tmp_path, monkeypatch, caplog):
    import orbax.checkpoint as ocp

    ckpt = Checkpointer(tmp_path)
    ckpt.save(1, make_state(1), CONFIG)

    # On a local disk orbax writes into "<step>.orbax-checkpoint-tmp" and renames it in finalize;
    # failing there leaves exactly what a crash mid-save would.
    async def crash(self):
        raise RuntimeError("simulated crash")

    monkeypatch.setattr(ocp.path.atomicity.AtomicRenameTemporaryPath, "finalize", crash)
    with pytest.raises(CheckpointError, match=r"step 2 in .*\(RuntimeError: simulated crash\)") as err:
        ckpt.save(2, make_state(2), CONFIG)
    assert isinstance(err.value.__cause__, RuntimeError)  # the full traceback stays reachable for the error log
    monkeypatch.undo()
    ckpt.close()
    leftovers = [p for p in os.listdir(tmp_path) if ocp.path.step.is_tmp_checkpoint(tmp_path / p)]
    assert leftovers == ["2" + ocp.path.atomicity.TMP_DIR_SUFFIX]

    caplog.clear()
    with Checkpointer(tmp_path) as after:  # a restarted run
        assert after.latest_step() == 1 and after.all_steps() == [1]
        state, _, _ = after.restore(make_state(0))
        assert_bitwise_equal(state, make_state(1))
        after.save(2, make_state(2), CONFIG)  # orbax replaces the leftover
        assert after.all_steps() == [1, 2]
    assert sorted(os.listdir(tmp_path)) == ["1", "2"]
    assert not [r for r in caplog.records if r.name == "absl" and r.levelno < logging.ERROR]
