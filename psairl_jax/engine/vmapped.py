"""The vmapped batch strategy's one host loop: B runs of one static config side by side in one
`jit(vmap(Trainer.run))` program (accelerators, several devices), for `sweep.run_group(
strategy="vmap")` and `experiments/common.train_many(batch_mode="vmap")` alike.

The pieces, composed by the callers (the sweep adds memory-sized chunks of runs and evaluation):
- `BatchedStart`: each run's `Trainer.init` (the BC warm start included) run by run on its own
  device, so a run starts exactly as a single run starts, whatever its batch;
- `step_program`: `length` iterations of every run, vmapped over runners [B], HParams [B] and the
  expert's row count n_valid [B] (its data shared), the batch axis sharded over a one-axis mesh;
- `train_chunks`: the host loop, one compiled step per chunk of iterations, metrics gathered per
  chunk, a progress line through `log`, and the divergence guard of `loop.train_run` run per run
  (`loop.divergence_message`), naming the run and the iteration.

Axes: B runs, I iterations, D observation features.
"""

from __future__ import annotations

import functools
import time

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS, HParams
from psairl_jax.engine.loop import DivergenceError, divergence_message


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
    """Raise loop.DivergenceError for the run of `metrics` ({name: numpy [B, chunk]}, runs past
    n_runs are padding) that went non-finite first (ties: the lowest index), named as `train_run`
    names a run of a batch: its index first_run + b, the quantity and the iteration."""
    found = []
    for b in range(n_runs):
        one = {k: v[b] for k, v in metrics.items()}
        msg = divergence_message(one, first_iteration, n_iterations, f" (run {first_run + b} of the batch)")
        if msg is not None:
            found.append((msg[0], b, msg[1]))
    if found:
        raise DivergenceError(min(found)[2])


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
    """The host loop of a vmapped batch: `n_iterations // chunk` calls of `step(runners, *args) ->
    (runners, metrics {name: [B, chunk]})` (one compiled program).

    After each call the metrics (only `names`, when given) are gathered to the host (`fetch`), and
    with guard a non-finite one raises DivergenceError naming its run (first_run + index; only the
    first n_runs rows are runs, the rest padding) and iteration (`check_batch`); every `every`-th call
    and the last one log a progress line "[desc]   {where}iteration i/I, s, mean training return".
    Returns (runners, metrics {name: numpy [B, n_iterations]}, run seconds).
    """
    n_calls = n_iterations // chunk
    parts = []
    t0 = time.perf_counter()
    for i in range(n_calls):
        runners, m = step(runners, *args)
        m = fetch(m if names is None else {k: m[k] for k in names})
        b = n_runs if n_runs is not None else next(iter(m.values())).shape[0]
        if guard:
            check_batch(m, i * chunk, n_iterations, b, first_run)
        parts.append(m)
        if log is not None and ((i + 1) % max(1, every) == 0 or i + 1 == n_calls):
            ret = np.mean(m["mean_return"][:b, -1]) if "mean_return" in m else float("nan")
            log(
                f"[{desc}]   {where}iteration {(i + 1) * chunk}/{n_iterations}, {time.perf_counter() - t0:.0f} s, "
                f"mean training return {ret:.2f}"
            )
    metrics = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
    return runners, metrics, time.perf_counter() - t0
