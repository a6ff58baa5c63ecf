"""The sweep's programs: on one CPU device the runs go to the batching engine (`psairl_jax.engine.runs`,
`run_group(strategy="batch")`); otherwise one run as pure pieces (start, run, finish), vmapped over
the batch of configurations x seeds, sharded over the devices and split into chunks that fit in memory, each
chunk trained by the vmapped strategy's one host loop (`psairl_jax.engine.vmapped`, shared with
`experiments/common.train_many`). The start (`Trainer.init` with the expert: the BC warm start) runs
run by run on each device (`BatchedStart`), so every run starts exactly as `run` starts it.

Devices: the batch axis is sharded with a one-axis `Mesh` and `NamedSharding(mesh,
PartitionSpec("batch"))`; the batch is padded to a multiple of the device count (the padding runs
are dropped) and the expert data is replicated. Memory: a run's memory is estimated from the batch
sizes, checked against XLA's `compiled.memory_analysis()`, and the batch is split into chunks that
fit the budget; chunks reuse the programs. Multi-host: each process supplies only its own shards
(`jax.make_array_from_callback`) and results are gathered with `multihost_utils.process_allgather`.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS, HParams, TrainConfig
from psairl_jax.engine.vmapped import (
    BatchedStart,
    batch_mesh,
    fetch,
    global_array,
    row_counts,
    step_program,
    train_chunks,
)

# --------------------------------------------------------------------------- one run


class Pieces:
    """The pure functions of one run, for one static config (each is vmapped by `run_group`).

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

        from psairl_jax.engine.runs import score_final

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


# --------------------------------------------------------------------------- memory and chunks


def estimate_run_bytes(cfg: TrainConfig, obs_size: int, eval_episodes: int) -> int:
    """Rough peak memory of one run: the rollout [T, E, N] with its copies in GAE, PPO and the
    discriminator (about six observation-sized arrays per transition), plus evaluation."""
    transitions = cfg.n_steps * cfg.n_envs * cfg.n_agents
    floats = transitions * (6 * obs_size + 24)
    floats += cfg.disc_batch * 4 * (2 * obs_size + 8)
    floats += eval_episodes * cfg.n_agents * (4 * obs_size + cfg.n_agents * 4)
    return int(1.5 * 4 * floats) + (8 << 20)


def default_memory_budget(devices) -> int:
    """Bytes one chunk may use over the local devices: 80 % of accelerator memory, else half the free RAM."""
    local = [d for d in devices if d.process_index == devices[0].client.process_index()]
    if local and local[0].platform != "cpu":
        try:
            limits = [d.memory_stats()["bytes_limit"] for d in local]
            return int(0.8 * sum(limits))
        except Exception:  # noqa: BLE001 - memory_stats is optional on some platforms
            pass
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        avail = 8 << 30
    return int(0.5 * avail)


def _compiled_bytes(compiled) -> int | None:
    try:
        m = compiled.memory_analysis()
        total = m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes
        return int(total)
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def _chunking(n_runs: int, per_device: int, n_dev: int) -> tuple[int, int]:
    """(chunk size, number of chunks): chunks of at most per_device * n_dev runs, padding minimised."""
    cap = max(1, per_device) * n_dev
    n_chunks = max(1, math.ceil(n_runs / cap))
    size = math.ceil(math.ceil(n_runs / n_chunks) / n_dev) * n_dev
    return size, n_chunks


# --------------------------------------------------------------------------- the batched, sharded runs


def _run_batch(trainer, hp: dict, keys: np.ndarray, expert, eval_modes, eval_episodes, per_call, log, pool, workers):
    """run_group's "batch" strategy: each run by `batch.train_batch` (the one host loop), its keys
    split as `Pieces.start` splits them, so a run's result depends only on its key and settings."""
    import jax

    from psairl_jax.engine.runs import Run, stack_outputs, train_batch

    runs = []
    for i in range(keys.shape[0]):
        k_train, k_eval = jax.random.split(jax.random.wrap_key_data(np.asarray(keys[i], np.uint32)))
        h = {f: float(hp[f][i]) for f in HPARAM_FIELDS}
        data = [np.asarray(jax.random.key_data(k)) for k in (k_train, k_eval)]
        runs.append(Run(data[0], h, None, None, data[1]))
    outs, binfo = train_batch(
        trainer,
        runs,
        expert,
        chunk=per_call,
        eval_modes=eval_modes,
        eval_episodes=eval_episodes,
        guard=False,
        pool=pool,
        workers=workers,
        log=log,
        desc="sweep",
    )
    result = {**summarise_metrics(stack_outputs(outs, "metrics")), **stack_outputs(outs, "scores")}
    result = {k: np.asarray(v) for k, v in result.items()}
    info = {
        "chunk_size": 1,
        "chunks": len(runs),
        "devices": 1,
        "iterations_per_call": per_call,
        "compile_s": binfo["compile_s"],
        "run_s": binfo["wall_s"] - binfo["compile_s"],
        "wall_s": binfo["wall_s"],
        "strategy": binfo["strategy"],
        "workers": binfo["workers"],
        "estimated_run_mib": None,
        "xla_chunk_mib_per_device": None,
        "memory_budget_mib": None,
    }
    return result, info


def run_group(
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
    """Train and evaluate B runs of one static config, vmapped and sharded, in memory-sized chunks.

    strategy: "batch" (`batch.train_batch`: worker processes on the cores, or one after another
    here, by `batch.plan_workers`), "vmap" (below), or None: "batch" on one CPU device in one
    process (measured faster there: the module doc of psairl_jax.engine.runs), else "vmap".
    pool: a `workers.Pool` for "batch" (kept open across groups by the caller); workers: overrides
    `batch.plan_workers`' choice (0: one after another in this process).
    hp: {HParams field: float32 [B]}; keys: uint32 [B, 2] (see run_keys); expert: Expert or None.
    Each chunk runs start (initialisation) -> run -> finish (evaluation): the whole training is one
    `jit(vmap(Trainer.run))` call whose batch axis is sharded over `devices`, or a host loop of
    calls of `iterations_per_call` iterations each (`vmap_loop.train_chunks`: progress lines, the
    metrics gathered per call, no divergence guard: each run's `finite` flag is recorded); chunks
    reuse the programs.
    Returns ({output: numpy [B, ...]}, info: chunk size, chunks, compile and run seconds, memory).
    """
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    log = log or (lambda m: None)
    devices = list(devices if devices is not None else jax.devices())
    n_dev = len(devices)
    n_runs = keys.shape[0]
    cfg = trainer.config
    per_call = iterations_per_call or cfg.n_iterations
    per_call = max(d for d in range(1, min(per_call, cfg.n_iterations) + 1) if cfg.n_iterations % d == 0)
    n_calls = cfg.n_iterations // per_call
    if strategy is None:
        one_cpu = n_dev == 1 and devices[0].platform == "cpu" and jax.process_count() == 1
        strategy = "batch" if one_cpu else "vmap"
    if strategy not in ("batch", "vmap"):
        raise ValueError(f"strategy must be batch or vmap, got {strategy!r}")
    if strategy == "batch":
        return _run_batch(trainer, hp, keys, expert, eval_modes, eval_episodes, per_call, log, pool, workers)
    mesh = batch_mesh(devices)
    batch = NamedSharding(mesh, PartitionSpec("batch"))
    repl = NamedSharding(mesh, PartitionSpec())
    pieces = Pieces(trainer, eval_modes, eval_episodes)
    start = BatchedStart(pieces, mesh)
    step = step_program(trainer, per_call, mesh)
    finish = jax.jit(jax.vmap(pieces.finish), in_shardings=(batch, batch), out_shardings=batch)

    n_local = sum(1 for d in devices if d.process_index == jax.process_index())
    budget = max_memory_bytes if max_memory_bytes is not None else default_memory_budget(devices)
    per_device_budget = budget / max(n_local, 1)
    per_run = estimate_run_bytes(cfg, trainer.env.obs_size, eval_episodes)
    size, n_chunks = _chunking(n_runs, max(1, int(per_device_budget // per_run)), n_dev)
    expert_host = expert  # each device's start takes its own copy (BatchedStart)
    if expert is not None:
        expert = jax.tree.map(lambda x: global_array(x, repl), expert)

    def compile_all(size):
        h = HParams(**{f: jax.ShapeDtypeStruct((size,), np.float32, sharding=batch) for f in HPARAM_FIELDS})
        n = jax.ShapeDtypeStruct((size,), np.int32, sharding=batch)
        r_shape, k_shape = start.compile(size, expert_host)
        r_abs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=batch), r_shape)
        c_step = step.lower(r_abs, h, n, expert).compile()
        k_abs = jax.ShapeDtypeStruct(k_shape.shape, k_shape.dtype, sharding=batch)
        c_finish = finish.lower(r_abs, k_abs).compile()
        sizes = [_compiled_bytes(c) for c in (c_step, c_finish)]
        measured = None if None in sizes else max(sizes)
        return (c_step, c_finish), measured

    t0 = time.perf_counter()
    programs, measured = compile_all(size)
    for _ in range(4):  # XLA's figure overrides the estimate when a chunk does not fit
        per_dev_runs = size // n_dev
        if measured is None or measured <= per_device_budget or per_dev_runs <= 1:
            break
        new = min(per_dev_runs - 1, max(1, int(per_dev_runs * per_device_budget / measured)))
        log(f"[sweep]   {measured / 2**20:.0f} MiB per device exceeds the budget; chunks of {new * n_dev} runs")
        size, n_chunks = _chunking(n_runs, new, n_dev)
        programs, measured = compile_all(size)
    if measured is not None and measured > per_device_budget:
        log(f"[sweep]   warning: one run per device needs ~{measured / 2**20:.0f} MiB, above the memory budget")
    compile_s = time.perf_counter() - t0
    mem = f"{measured / 2**20:.0f} MiB per device (XLA)" if measured is not None else "memory unknown"
    log(
        f"[sweep]   compiled in {compile_s:.1f} s; {n_chunks} chunk(s) of {size} runs on {n_dev} device(s), "
        f"{n_calls} call(s) of {per_call} iteration(s) each; {mem}"
    )
    c_step, c_finish = programs

    pad = size * n_chunks - n_runs
    keys_p = np.concatenate([keys, np.repeat(keys[-1:], pad, 0)]) if pad else keys
    hp_p = {k: (np.concatenate([v, np.repeat(v[-1:], pad)]) if pad else v) for k, v in hp.items()}
    n_valid = row_counts(expert_host, size)
    outs = []
    t_run = time.perf_counter()
    for c in range(n_chunks):
        t = time.perf_counter()
        sl = slice(c * size, (c + 1) * size)
        h = HParams(**{f: global_array(np.ascontiguousarray(hp_p[f][sl]), batch) for f in HPARAM_FIELDS})
        runner, k_eval = start(keys_p[sl], {f: hp_p[f][sl] for f in HPARAM_FIELDS}, expert_host, n_valid)
        # the sweep records each run's `finite` flag rather than stopping the batch (guard off)
        runner, metrics, _ = train_chunks(
            c_step,
            runner,
            (h, global_array(n_valid, batch), expert),
            n_iterations=cfg.n_iterations,
            chunk=per_call,
            guard=False,
            names=("mean_return", "finite", "policy_loss"),
            n_runs=min(size, n_runs - c * size),
            first_run=c * size,
            log=log,
            desc="sweep",
            where=f"chunk {c + 1}/{n_chunks}: ",
            every=max(1, n_calls // 4),
        )
        out = fetch(c_finish(runner, k_eval))
        out.update({k: np.asarray(v) for k, v in summarise_metrics(metrics).items()})
        outs.append(out)
        log(f"[sweep]   chunk {c + 1}/{n_chunks} ({size} runs) in {time.perf_counter() - t:.1f} s")
    run_s = time.perf_counter() - t_run
    result = {k: np.concatenate([o[k] for o in outs])[:n_runs] for k in outs[0]}
    info = {
        "chunk_size": size,
        "chunks": n_chunks,
        "devices": n_dev,
        "iterations_per_call": per_call,
        "compile_s": compile_s,
        "run_s": run_s,
        "estimated_run_mib": per_run / 2**20,
        "xla_chunk_mib_per_device": None if measured is None else measured / 2**20,
        "memory_budget_mib": budget / 2**20,
    }
    return result, info
