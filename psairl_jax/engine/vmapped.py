"""The "vmap" strategy of `engine.runs.train_runs`: B runs of one static config side by side in one
`jit(vmap(Trainer.run))` program (accelerators, several devices), in memory-sized chunks of runs
(`train_vmapped`).

The pieces:
- `BatchedStart`: each run's `Trainer.init` (the BC warm start included) run by run on its own
  device, so a run starts exactly as a single run starts, whatever its batch;
- `step_program`: `length` iterations of every run, vmapped over runners [B], HParams [B] and the
  expert's row count n_valid [B] (its data shared), the batch axis sharded over a one-axis mesh;
- `train_chunks`: the engine's one host loop (`host.host_loop`) with the batched step: one
  compiled call per chunk of iterations, metrics gathered per chunk, the batch's divergence guard
  (`host.batch_guard`: `train_run`'s guard run by run, naming the run and the iteration) and a
  progress line through `log`.

Axes: B runs, I iterations, D observation features.
"""

from __future__ import annotations

import functools
import math
import os
import time

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS, HParams, TrainConfig
from psairl_jax.engine.host import Chunk, DivergenceError, batch_divergence, batch_guard, host_loop
from psairl_jax.engine.spec import score_final, to_host


def batch_mesh(devices):
    """One-axis ("batch") mesh over devices."""
    from jax.sharding import Mesh

    return Mesh(np.asarray(list(devices)), ("batch",))


def with_rows(expert, n_valid):
    """expert sampling its first n_valid rows (None stays None: PPO on the environment's reward)."""
    return None if expert is None else expert.with_rows(n_valid)


def row_counts(expert, size: int, n_valid=None) -> np.ndarray:
    """n_valid int32 [size]: each run's expert rows (default all of `expert.rows()`; zeros without an expert)."""
    if expert is None:
        return np.zeros((size,), np.int32)
    if n_valid is None:
        return np.full((size,), int(expert.rows()), np.int32)
    return np.asarray(n_valid, np.int32).reshape(size)


def stacked_hparams(hp, size: int) -> dict:
    """{HParams field: float32 [size]} of one HParams repeated for `size` runs."""
    return {f: np.full((size,), getattr(hp, f), np.float32) for f in HPARAM_FIELDS}


class BatchedStart:
    """Starts the runs of a batch, `pieces.start(key_data [2] uint32, hp, expert)` for each (with
    the expert sampling that run's n_valid rows), as global arrays sharded over the mesh's "batch" axis.

    pieces: an object with `start` (`sweep.Pieces`: `Trainer.init` after splitting off the
    evaluation key) or the start function itself. Each addressable device starts its own runs with
    a single-device program that starts them one after another (lax.map), so a run's initial state is
    what `jax.jit(Trainer.init)` gives it alone, as in `run`, whatever the batch and the device count.
    One SPMD program (shard_map) does not give that: on 2 CPU devices with one run each, the BC warm
    start differed from the single-device one after its first Adam step (2e-3 on a bias: near-zero
    gradients that change sign) and by 5 % in the policy's norm after 2,000 steps. Run by run rather
    than vmapped: a vmapped orthogonal init was a batched LAPACK QR that deadlocked XLA:CPU's
    intra-op threads (jaxlib 0.10.2).

    compile(size, expert) compiles the program for each addressable device and returns the abstract
    output of a chunk of `size` runs; calling the object with keys [size, 2] uint32, hp {HParams
    field: [size]} (numpy), the expert and n_valid [size] (default: all its rows) starts them.
    """

    def __init__(self, pieces, mesh):
        import jax
        from jax.sharding import NamedSharding, PartitionSpec

        start = getattr(pieces, "start", pieces)
        self.mesh, self.batch = mesh, NamedSharding(mesh, PartitionSpec("batch"))
        self.program = jax.jit(
            lambda k, h, n, e: jax.lax.map(lambda a: start(a[0], a[1], with_rows(e, a[2])), (k, h, n))
        )
        self.compiled: dict = {}  # (device, runs on it) -> compiled program
        self.experts: dict = {}  # device -> the expert there

    def _expert_on(self, device, expert):
        import jax

        if device not in self.experts:
            self.experts[device] = jax.device_put(expert, device)
        return self.experts[device]

    def _shards(self, size: int):
        """(device, rows, number of rows) of each addressable device's part of a chunk of `size` runs."""
        for d, (rows,) in self.batch.addressable_devices_indices_map((size,)).items():
            yield d, rows, len(range(*rows.indices(size)))

    @staticmethod
    def _abstract(n: int, sharding=None):
        import jax

        k = jax.ShapeDtypeStruct((n, 2), np.uint32, sharding=sharding)
        h = HParams(**{f: jax.ShapeDtypeStruct((n,), np.float32, sharding=sharding) for f in HPARAM_FIELDS})
        return k, h, jax.ShapeDtypeStruct((n,), np.int32, sharding=sharding)

    def compile(self, size: int, expert):
        import jax
        from jax.sharding import SingleDeviceSharding

        for d, _, n in self._shards(size):
            if (d, n) in self.compiled:
                continue
            on = SingleDeviceSharding(d)
            like = functools.partial(lambda x, on: jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=on), on=on)
            self.compiled[d, n] = self.program.lower(*self._abstract(n, on), jax.tree.map(like, expert)).compile()
        return jax.eval_shape(self.program, *self._abstract(size), expert)

    def __call__(self, keys: np.ndarray, hp, expert, n_valid=None):
        import jax

        size = keys.shape[0]
        hp = hp._asdict() if isinstance(hp, HParams) else hp
        n_valid = row_counts(expert, size, n_valid)
        if any((d, n) not in self.compiled for d, _, n in self._shards(size)):
            self.compile(size, expert)
        parts = []
        for d, rows, _ in self._shards(size):
            put = functools.partial(
                lambda x, rows, d: jax.device_put(np.ascontiguousarray(np.asarray(x)[rows]), d), rows=rows, d=d
            )
            h = HParams(**{f: put(hp[f]) for f in HPARAM_FIELDS})
            n = len(range(*rows.indices(size)))
            parts.append(self.compiled[d, n](put(keys), h, put(n_valid), self._expert_on(d, expert)))  # not awaited
        leaves = [jax.tree.leaves(p) for p in parts]
        treedef = jax.tree.structure(parts[0])
        glued = [
            jax.make_array_from_single_device_arrays((size,) + leaf[0].shape[1:], self.batch, list(leaf))
            for leaf in zip(*leaves, strict=True)
        ]
        return jax.tree.unflatten(treedef, glued)


def step_program(trainer, length: int, mesh):
    """`step(runners [B], hp HParams [B], n_valid int32 [B], expert) -> (runners, metrics {name: [B,
    length]})`: `Trainer.run` of every run, the expert's data shared (replicated) and each run sampling
    its own first n_valid rows; the batch axis sharded over `mesh`, the runners donated."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    batch, repl = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())
    one = lambda r, h, n, e: trainer.run(r, h, with_rows(e, n), length)  # noqa: E731
    return jax.jit(
        jax.vmap(one, in_axes=(0, 0, 0, None)),
        in_shardings=(batch, batch, batch, repl),
        out_shardings=batch,
        donate_argnums=0,
    )


def global_array(x, sharding):
    """numpy x as a global array with `sharding` (each process supplies its own shards)."""
    import jax

    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def fetch(tree):
    """numpy copy of a tree of (global) arrays, gathered over the processes of a multi-host run."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, jax.device_get(tree))


def check_batch(metrics: dict, first_iteration: int, n_iterations: int, n_runs: int, first_run: int = 0) -> None:
    """Raise DivergenceError for the run of `metrics` ({name: numpy [B, chunk]}, runs past n_runs
    are padding) that went non-finite first (ties: the lowest index), named as `train_run` names a
    run of a batch: its index first_run + b, the quantity and the iteration (`host.batch_divergence`)."""
    bad = batch_divergence(metrics, first_iteration, n_iterations, n_runs, first_run)
    if bad is not None:
        raise DivergenceError(bad[1])


def train_chunks(
    step,
    runners,
    args: tuple,
    *,
    n_iterations: int,
    chunk: int,
    names=None,
    guard: bool = True,
    n_runs: int | None = None,
    first_run: int = 0,
    log=None,
    desc: str = "train",
    where: str = "",
    every: int = 1,
):
    """A vmapped batch by the engine's one host loop (`host.host_loop`): `n_iterations // chunk`
    calls of `step(runners, *args) -> (runners, metrics {name: [B, chunk]})` (one compiled program).

    After each call the metrics (only `names`, when given) are gathered to the host (`fetch`), and
    with guard a non-finite one raises DivergenceError naming its run (first_run + index; only the
    first n_runs rows are runs, the rest padding) and iteration (`host.batch_guard`); every
    `every`-th call and the last one log a progress line "[desc]   {where}iteration i/I, s, mean
    training return" (the mean over the runs, padding left out).
    Returns (runners, metrics {name: numpy [B, n_iterations]}, run seconds).
    """

    def progress(c: Chunk) -> None:
        if (c.index + 1) % max(1, every) and c.index + 1 != c.n_calls:
            return
        m = c.metrics
        rows = n_runs if n_runs is not None else next(iter(m.values())).shape[0]
        ret = np.mean(m["mean_return"][:rows, -1]) if "mean_return" in m else float("nan")
        log(
            f"[{desc}]   {where}iteration {c.iteration}/{n_iterations}, {time.perf_counter() - c.loop_started:.0f} s, "
            f"mean training return {ret:.2f}"
        )

    return host_loop(
        lambda r: step(r, *args),
        runners,
        n_iterations=n_iterations,
        chunk=chunk,
        fetch=lambda m: fetch(m if names is None else {k: m[k] for k in names}),
        guard=batch_guard(n_iterations, n_runs, first_run) if guard else None,
        on_chunk=[progress] if log is not None else [],
        iteration_axis=1,
    )


# --------------------------------------------------------------------------- memory-sized chunks of runs


def estimate_run_bytes(cfg: TrainConfig, obs_size: int, eval_episodes: int) -> int:
    """Rough peak memory of one run: the rollout [T, E, N] with its copies in GAE, PPO and the
    discriminator (about six observation-sized arrays per transition), plus evaluation."""
    transitions = cfg.n_steps * cfg.n_envs * cfg.n_agents
    floats = transitions * (6 * obs_size + 24)
    floats += (cfg.airl.disc_batch if cfg.airl is not None else 0) * 4 * (2 * obs_size + 8)  # PS-PPO: no disc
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


def compiled_bytes(compiled) -> int | None:
    """Peak bytes of a compiled program by XLA's memory analysis (None where the backend has none)."""
    try:
        m = compiled.memory_analysis()
        total = m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes
        return int(total)
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def chunking(n_runs: int, per_device: int, n_dev: int) -> tuple[int, int]:
    """(chunk size, number of chunks): chunks of at most per_device * n_dev runs, padding minimised."""
    cap = max(1, per_device) * n_dev
    n_chunks = max(1, math.ceil(n_runs / cap))
    size = math.ceil(math.ceil(n_runs / n_chunks) / n_dev) * n_dev
    return size, n_chunks


# --------------------------------------------------------------------------- the strategy


def train_vmapped(
    trainer,
    runs: list,
    expert=None,
    *,
    chunk: int,
    eval_modes: tuple = (),
    eval_episodes: int = 10,
    keep_runner: bool = False,
    guard: bool = True,
    devices=None,
    max_memory_bytes: int | None = None,
    metric_names=None,
    log=None,
    desc: str = "train",
) -> tuple[list[dict], dict]:
    """Train `runs` (engine.spec.Run, all with one static config) vmapped and sharded over `devices`
    (default: all), in chunks of runs that fit `max_memory_bytes` (default `default_memory_budget`).

    Each chunk: `BatchedStart` (every run's `Trainer.init` alone, its own expert rows), then
    `train_chunks` (one compiled `step_program` of `chunk` iterations per call; with guard a
    non-finite run raises DivergenceError naming it, else its `finite` flags record it), then the
    runs with an eval_key scored by `score_final`. Padding runs (to a multiple of the device count)
    repeat the last run and are dropped. metric_names: the metrics gathered (default all).
    Returns (per run: metrics {name: numpy [n_iterations]}, scores, runner (keep_runner: numpy tree),
    info: strategy, chunk size, chunks, devices, compile_s, run_s, wall_s, memory figures).
    """
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    log = log or (lambda m: None)
    t_wall = time.perf_counter()
    devices = list(devices if devices is not None else jax.devices())
    n_dev, n_runs = len(devices), len(runs)
    cfg = trainer.config
    n_calls = cfg.n_iterations // chunk
    mesh = batch_mesh(devices)
    batch = NamedSharding(mesh, PartitionSpec("batch"))
    repl = NamedSharding(mesh, PartitionSpec())
    evaluate = bool(eval_modes) and all(r.eval_key is not None for r in runs)
    start = BatchedStart(lambda k, h, e: trainer.init(jax.random.wrap_key_data(k), h, e), mesh)
    step = step_program(trainer, chunk, mesh)
    modes = tuple(eval_modes)
    finish = jax.jit(
        jax.vmap(lambda r, k: score_final(trainer, r, jax.random.wrap_key_data(k), modes, eval_episodes)),
        in_shardings=(batch, batch),
        out_shardings=batch,
    )

    n_local = sum(1 for d in devices if d.process_index == jax.process_index())
    budget = max_memory_bytes if max_memory_bytes is not None else default_memory_budget(devices)
    per_device_budget = budget / max(n_local, 1)
    per_run = estimate_run_bytes(cfg, trainer.env.obs_size, eval_episodes if evaluate else 0)
    size, n_chunks = chunking(n_runs, max(1, int(per_device_budget // per_run)), n_dev)
    expert_host = expert  # each device's start takes its own copy (BatchedStart)
    if expert is not None:
        expert = jax.tree.map(lambda x: global_array(x, repl), expert)
    hp_of = lambda r: r.hp if r.hp is not None else {f: getattr(cfg.hparams, f) for f in HPARAM_FIELDS}  # noqa: E731
    keys = np.stack([np.asarray(r.key, np.uint32) for r in runs])
    hp_all = {f: np.asarray([hp_of(r)[f] for r in runs], np.float32) for f in HPARAM_FIELDS}
    n_valid_all = np.asarray(
        [0 if expert_host is None else int(expert_host.rows() if r.n_valid is None else r.n_valid) for r in runs],
        np.int32,
    )
    with_disc = any(r.disc_params is not None for r in runs)

    def compile_all(size):
        h = HParams(**{f: jax.ShapeDtypeStruct((size,), np.float32, sharding=batch) for f in HPARAM_FIELDS})
        n = jax.ShapeDtypeStruct((size,), np.int32, sharding=batch)
        r_shape = start.compile(size, expert_host)
        r_abs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=batch), r_shape)
        compiled = [step.lower(r_abs, h, n, expert).compile()]
        if evaluate:
            k_abs = jax.ShapeDtypeStruct((size, 2), np.uint32, sharding=batch)
            compiled.append(finish.lower(r_abs, k_abs).compile())
        sizes = [compiled_bytes(c) for c in compiled]
        return compiled, (None if None in sizes else max(sizes))

    t0 = time.perf_counter()
    programs, measured = compile_all(size)
    for _ in range(4):  # XLA's figure overrides the estimate when a chunk does not fit
        per_dev_runs = size // n_dev
        if measured is None or measured <= per_device_budget or per_dev_runs <= 1:
            break
        new = min(per_dev_runs - 1, max(1, int(per_dev_runs * per_device_budget / measured)))
        log(f"[{desc}]   {measured / 2**20:.0f} MiB per device exceeds the budget; chunks of {new * n_dev} runs")
        size, n_chunks = chunking(n_runs, new, n_dev)
        programs, measured = compile_all(size)
    if measured is not None and measured > per_device_budget:
        log(f"[{desc}]   warning: one run per device needs ~{measured / 2**20:.0f} MiB, above the memory budget")
    compile_s = time.perf_counter() - t0
    mem = f"{measured / 2**20:.0f} MiB per device (XLA)" if measured is not None else "memory unknown"
    log(
        f"[{desc}]   {n_runs} runs x {cfg.n_iterations} iterations of {cfg.agent_steps_per_iteration} agent-steps "
        f"compiled in {compile_s:.1f} s; {n_chunks} chunk(s) of {size} runs on {n_dev} device(s), "
        f"{n_calls} call(s) of {chunk} iteration(s) each; {mem}"
    )
    c_step = programs[0]

    pad = size * n_chunks - n_runs
    padded = lambda x: np.concatenate([x, np.repeat(x[-1:], pad, 0)]) if pad else x  # noqa: E731
    keys_p, nv_p = padded(keys), padded(n_valid_all)
    hp_p = {f: padded(v) for f, v in hp_all.items()}
    outs: list[dict] = []
    t_run = time.perf_counter()
    for c in range(n_chunks):
        t = time.perf_counter()
        sl = slice(c * size, (c + 1) * size)
        mine = runs[sl]
        h = HParams(**{f: global_array(np.ascontiguousarray(hp_p[f][sl]), batch) for f in HPARAM_FIELDS})
        runner = start(keys_p[sl], {f: hp_p[f][sl] for f in HPARAM_FIELDS}, expert_host, nv_p[sl])
        if with_disc:  # a frozen learned reward per run (padding repeats the chunk's last run)
            trees = [r.disc_params for r in mine] + [mine[-1].disc_params] * (size - len(mine))
            stacked = jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *trees)
            runner = runner.replace(disc_params=jax.tree.map(lambda x: global_array(x, batch), stacked))
        runner, metrics, _ = train_chunks(
            c_step,
            runner,
            (h, global_array(nv_p[sl], batch), expert),
            n_iterations=cfg.n_iterations,
            chunk=chunk,
            guard=guard,
            names=metric_names,
            n_runs=len(mine),
            first_run=c * size,
            log=log,
            desc=desc,
            where=f"chunk {c + 1}/{n_chunks}: ",
            every=max(1, n_calls // 4),
        )
        scores = None
        if evaluate:
            eval_keys = [r.eval_key for r in mine] + [mine[-1].eval_key] * (size - len(mine))
            k_eval = np.stack([np.asarray(k, np.uint32) for k in eval_keys])
            scores = fetch(programs[1](runner, global_array(k_eval, batch)))
        host = to_host(runner) if keep_runner else None
        for j in range(len(mine)):
            out = {"metrics": {k: v[j] for k, v in metrics.items()}}
            if scores is not None:
                out["scores"] = {k: v[j] for k, v in scores.items()}
            if host is not None:
                out["runner"] = jax.tree.map(lambda x, j=j: x[j], host)
            outs.append(out)
        log(f"[{desc}]   chunk {c + 1}/{n_chunks} ({size} runs) in {time.perf_counter() - t:.1f} s")
    run_s = time.perf_counter() - t_run
    info = {
        "strategy": "vmap",
        "workers": 1,
        "runs": n_runs,
        "chunk_size": size,
        "chunks": n_chunks,
        "devices": n_dev,
        "iterations_per_call": chunk,
        "compile_s": compile_s,
        "run_s": run_s,
        "wall_s": time.perf_counter() - t_wall,
        "estimated_run_mib": per_run / 2**20,
        "xla_chunk_mib_per_device": None if measured is None else measured / 2**20,
        "memory_budget_mib": budget / 2**20,
    }
    return outs, info
