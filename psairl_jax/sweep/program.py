"""The sweep's runs: a group of configurations x seeds of one static config, trained and scored by
the one dispatcher (`engine.runs.train_runs`: on one CPU device each run alone, in worker processes
or one after another; otherwise vmapped, sharded over the devices in memory-sized chunks,
`engine.vmapped`), plus the pure pieces of one run that a sweep's result must equal (`Pieces`,
`make_program`). Each run's key is split into (k_train, k_eval) as `Pieces.start` splits it, so a
run's result depends only on its key and settings, whatever the strategy.

Devices: the batch axis is sharded with a one-axis `Mesh` and `NamedSharding(mesh,
PartitionSpec("batch"))`; the batch is padded to a multiple of the device count (the padding runs
are dropped) and the expert data is replicated. Memory: a run's memory is estimated from the batch
sizes, checked against XLA's `compiled.memory_analysis()`, and the batch is split into chunks that
fit the budget; chunks reuse the programs. Multi-host: each process supplies only its own shards
(`jax.make_array_from_callback`) and results are gathered with `multihost_utils.process_allgather`.
"""

from __future__ import annotations

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS

# --------------------------------------------------------------------------- one run


class Pieces:
    """The pure functions of one run, for one static config (the reference of `train_group`).

    start(key_data [2] uint32, hp, expert) -> (runner, k_eval_data [2]); k_train, k_eval = split(key),
    the runner is `Trainer.init(k_train, hp, expert)`: with `bc_warm_start` and an expert, the
    policy starts from BC on it, as in `run` (`loop.fit`).
    run(runner, hp, expert) -> (runner, metrics [length]): `length` iterations (Trainer.run).
    finish(runner, k_eval_data) -> {score_<mode> [], policy_norm []}: the final policy scored on
    `eval_episodes` fresh episodes per evaluation mode (deterministic: the mean action).
    """

    def __init__(self, trainer, eval_modes: tuple = ("stochastic",), eval_episodes: int = 10):
        self.trainer, self.eval_modes, self.eval_episodes = trainer, tuple(eval_modes), eval_episodes

    def start(self, key_data, hp, expert):
        import jax

        k_train, k_eval = jax.random.split(jax.random.wrap_key_data(key_data))
        return self.trainer.init(k_train, hp, expert), jax.random.key_data(k_eval)

    def run(self, runner, hp, expert, length: int):
        return self.trainer.run(runner, hp, expert, length)

    def finish(self, runner, k_eval_data):
        import jax

        from psairl_jax.engine.spec import score_final

        k_eval = jax.random.wrap_key_data(k_eval_data)
        return score_final(self.trainer, runner, k_eval, self.eval_modes, self.eval_episodes)


def summarise_metrics(metrics: dict) -> dict:
    """Per-run outputs from training metrics [..., I]: curve, finite, policy_loss (last iteration)."""
    import jax.numpy as jnp

    return {
        "curve": metrics["mean_return"],
        "finite": jnp.all(metrics["finite"], axis=-1),
        "policy_loss": metrics["policy_loss"][..., -1],
    }


def make_program(trainer, eval_modes: tuple = ("stochastic",), eval_episodes: int = 10):
    """`program(key_data [2] uint32, hp: HParams, expert) -> dict` for one whole run (train + score).

    The reference a sweep's batched result must equal: `trainer.train` with k_train, then
    `Pieces.finish`. Outputs: curve [n_iterations] (mean true episode return during training),
    finite [], policy_loss [] (last iteration), policy_norm [] (final policy), score_<mode> [].
    """
    pieces = Pieces(trainer, eval_modes, eval_episodes)

    def program(key_data, hp, expert):
        runner, k_eval = pieces.start(key_data, hp, expert)
        runner, metrics = pieces.run(runner, hp, expert, trainer.config.n_iterations)
        return {**summarise_metrics(metrics), **pieces.finish(runner, k_eval)}

    return program


def run_keys(seeds) -> np.ndarray:
    """Raw key data [S, 2] uint32 for `jax.random.key(seed)` of each seed."""
    import jax

    return np.stack([np.asarray(jax.random.key_data(jax.random.key(int(s)))) for s in seeds])


# --------------------------------------------------------------------------- a group of runs


def train_group(
    trainer,
    hp: dict,
    keys: np.ndarray,
    expert=None,
    *,
    eval_modes: tuple = ("stochastic",),
    eval_episodes: int = 10,
    devices=None,
    max_memory_bytes: int | None = None,
    iterations_per_call: int | None = None,
    log=None,
    strategy: str | None = None,
    pool=None,
    workers: int | None = None,
) -> tuple[dict, dict]:
    """Train and evaluate B runs of one static config by `engine.runs.train_runs`.

    hp: {HParams field: float32 [B]}; keys: uint32 [B, 2] (see run_keys), each split into (k_train,
    k_eval) as `Pieces.start` splits it; expert: Expert or None. strategy, pool, workers, devices,
    max_memory_bytes: the dispatcher's (None: its choice). iterations_per_call: iterations per
    compiled call (the largest divisor of n_iterations not above it; default the whole run).
    No divergence guard: each run's `finite` flag is recorded.
    Returns ({output: numpy [B, ...]}: curve, finite, policy_loss, policy_norm, score_<mode>; info:
    strategy, workers, chunk size, chunks, devices, iterations_per_call, compile and run seconds,
    memory figures (vmap)).
    """
    import jax

    from psairl_jax.engine.runs import Run, stack_outputs, train_runs

    cfg = trainer.config
    per_call = iterations_per_call or cfg.n_iterations
    per_call = max(d for d in range(1, min(per_call, cfg.n_iterations) + 1) if cfg.n_iterations % d == 0)
    runs = []
    for i in range(keys.shape[0]):
        k_train, k_eval = jax.random.split(jax.random.wrap_key_data(np.asarray(keys[i], np.uint32)))
        data = [np.asarray(jax.random.key_data(k)) for k in (k_train, k_eval)]
        runs.append(Run(data[0], {f: float(hp[f][i]) for f in HPARAM_FIELDS}, None, None, data[1]))
    outs, info = train_runs(
        trainer,
        runs,
        expert,
        strategy=strategy,
        chunk=per_call,
        eval_modes=eval_modes,
        eval_episodes=eval_episodes,
        guard=False,
        workers=workers,
        pool=pool,
        devices=devices,
        max_memory_bytes=max_memory_bytes,
        metric_names=("mean_return", "finite", "policy_loss"),
        log=log,
        desc="sweep",
    )
    result = {**summarise_metrics(stack_outputs(outs, "metrics")), **stack_outputs(outs, "scores")}
    result = {k: np.asarray(v) for k, v in result.items()}
    if info["strategy"] != "vmap":  # one run at a time: no chunks of runs, no memory figures
        info = {
            **info,
            "chunk_size": 1,
            "chunks": len(runs),
            "devices": 1,
            "iterations_per_call": per_call,
            "run_s": info["wall_s"] - info["compile_s"],
            "estimated_run_mib": None,
            "xla_chunk_mib_per_device": None,
            "memory_budget_mib": None,
        }
    return result, info
