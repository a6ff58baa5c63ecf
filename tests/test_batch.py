"""The batching engine (psairl_jax.engine.runs, psairl_jax.engine.workers): a run's result depends only on its own
key, data and settings, never on the batch it is in, its place there, or which process trained it;
the rule that picks worker processes; errors in a worker reach the caller."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from psairl_jax.config import default_airl_config
from psairl_jax.engine import runs as batch
from psairl_jax.engine import workers
from psairl_jax.engine.program import Expert, TrainConfig, Trainer


def _config(**kw):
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
        bc_warm_start=3,
        bc_batch=16,
        **kw,
    )


TRAINER = Trainer(_config())
# PS-PPO on a 3-agent rendezvous with 12-step episodes: the smallest program, for the worker processes
PPO = Trainer(
    TrainConfig.from_flat(
        scenario="rendezvous",
        n_agents=3,
        n_neighbours=2,
        env_overrides=(("max_steps", 12),),
        n_envs=2,
        n_steps=8,
        n_iterations=2,
        n_epochs=1,
        n_minibatches=1,
        hidden=(8,),
    )
)


def _expert(rows=64):
    d = TRAINER.env.obs_size
    k_o, k_a, k_n = jax.random.split(jax.random.key(7), 3)
    return Expert(
        np.asarray(jax.random.normal(k_o, (rows, d))),
        np.asarray(jax.random.uniform(k_a, (rows, 2), minval=-1.0, maxval=1.0)),
        np.asarray(jax.random.normal(k_n, (rows, d))),
    )


def _run(seed: int, n_valid: int | None, trainer=TRAINER) -> batch.Run:
    hp = batch.hp_dict(trainer.config.hparams)
    k_train, k_eval = jax.random.split(jax.random.key(seed))
    return batch.Run(
        np.asarray(jax.random.key_data(k_train)), hp, n_valid, None, np.asarray(jax.random.key_data(k_eval))
    )


def _leaves(tree):
    return [
        np.asarray(x.data if isinstance(x, batch.KeyData) else x)
        for x in jax.tree.leaves(tree, is_leaf=lambda x: isinstance(x, batch.KeyData))
    ]


def assert_same_run(a: dict, b: dict):
    """Bitwise equal metrics, scores and final runner state."""
    for k in a["metrics"]:
        np.testing.assert_array_equal(a["metrics"][k], b["metrics"][k], err_msg=k)
    for k in a["scores"]:
        np.testing.assert_array_equal(a["scores"][k], b["scores"][k], err_msg=k)
    for x, y in zip(_leaves(a["runner"]), _leaves(b["runner"]), strict=True):
        np.testing.assert_array_equal(x, y)


def _boom(payload, item, cache, chan):
    """A worker function that fails (module-level, so it pickles by reference)."""
    raise ValueError(f"item {item} refused")


def test_a_run_alone_and_inside_a_batch_of_worker_processes_gets_the_same_result():
    """Run A (seed 5) trained alone by a worker process, then third of four in a batch spread over
    two workers beside other seeds: the same metrics and final state, bit for bit (the second worker
    reads the first one's programs from the shared compilation cache). Fails if a run's keys
    depended on its place (index-derived keys) or on which worker ran it. Against this process
    (XLA's default threads, maybe another reduction order) the run agrees to float precision."""
    runs = [_run(1, None, PPO), _run(2, None, PPO), _run(5, None, PPO), _run(3, None, PPO)]
    with workers.Pool(2) as pool:
        (alone,), info = batch.train_runs(PPO, [runs[2]], pool=pool, keep_runner=True)
        outs, info = batch.train_runs(PPO, runs, pool=pool, keep_runner=True)
        assert (info["strategy"], info["workers"]) == ("workers", 2)
        with pytest.raises(ValueError, match="item 1 refused"):
            pool.map(_boom, None, [1])
    alone["scores"] = outs[2]["scores"] = {}
    assert_same_run(alone, outs[2])
    assert not np.array_equal(outs[3]["metrics"]["policy_loss"], outs[2]["metrics"]["policy_loss"])  # seeds matter
    (here,), _ = batch.train_runs(PPO, [runs[2]], workers=0)
    for k in ("policy_loss", "value_loss", "mean_return"):
        np.testing.assert_allclose(here["metrics"][k], alone["metrics"][k], rtol=1e-4, atol=1e-6, err_msg=k)


def test_a_run_of_a_batch_in_process_equals_the_run_alone():
    """PS-AIRL in this process (the default for short batches): run A (seed 5, 40 expert rows) alone
    and second in a batch beside a run on 20 rows: bit-identical metrics, evaluation and final state
    (fails if a run sampled another run's rows or its key came from its index); the stacked outputs
    keep the batch order; the same seed on other rows is another run."""
    expert = _expert()
    kw = dict(eval_modes=("stochastic",), eval_episodes=1, keep_runner=True, workers=0)
    (alone,), _ = batch.train_runs(TRAINER, [_run(5, 40)], expert, **kw)
    outs, _ = batch.train_runs(TRAINER, [_run(2, 20), _run(5, 40), _run(5, 64)], expert, **kw)
    assert_same_run(alone, outs[1])
    assert not np.array_equal(outs[2]["metrics"]["disc_loss"], outs[1]["metrics"]["disc_loss"])
    stacked = batch.stack_outputs(outs, "metrics")
    assert stacked["disc_loss"].shape == (3, TRAINER.config.n_iterations)
    np.testing.assert_array_equal(stacked["disc_loss"][1], alone["metrics"]["disc_loss"])


def test_the_rule_uses_one_process_per_core_only_where_the_batch_repays_their_start(monkeypatch):
    monkeypatch.delenv(batch.WORKERS_ENV, raising=False)
    monkeypatch.setattr(workers, "usable_cores", lambda: [0, 1])
    long_cfg = _config().with_fields(n_iterations=100)  # 100 x 20 x 4 = 8,000 agent-steps per run
    # 16 runs at 25 k agent-steps/s: 5.12 s on one core; 2.56 s + 7 s start on two: not worth it
    assert batch.estimate_seconds(long_cfg, 16) == pytest.approx(16 * 8_000 / 25_000)
    assert batch.plan_workers(long_cfg, 16, platform="cpu") == 0
    # 64 runs: 20.5 s against 10.2 + 7 s: two workers
    assert batch.plan_workers(long_cfg, 64, platform="cpu") == 2
    monkeypatch.setattr(workers, "usable_cores", lambda: [0, 1, 2, 3])
    assert batch.plan_workers(long_cfg, 64, platform="cpu") == 4
    assert batch.plan_workers(long_cfg, 3, platform="cpu") == 0  # 3 runs: 0.96 s, too short
    assert batch.plan_workers(long_cfg, 64, platform="gpu") == 0  # accelerators: in process
    monkeypatch.setattr(workers, "usable_cores", lambda: [0])
    assert batch.plan_workers(long_cfg, 64, platform="cpu") == 0  # one core
    monkeypatch.setenv(batch.WORKERS_ENV, "3")
    assert batch.plan_workers(long_cfg, 2, platform="cpu") == 3
    monkeypatch.setenv(batch.WORKERS_ENV, "many")
    with pytest.raises(ValueError, match="PSAIRL_WORKERS must be an integer"):
        batch.plan_workers(long_cfg, 2)
