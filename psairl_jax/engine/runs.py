"""One batching strategy for every batch of runs (sweeps, the paper grid, the experiments).

A batch is B runs of one static `TrainConfig`; each run has its own training key, `HParams`,
count of expert rows (`Expert.with_rows`), optional frozen-reward parameters and evaluation key
(`Run`). Every run is trained by the one host loop, `loop.train_run`, with the single-run
program, so a run's result depends only on its own inputs, never on the batch it is in or its
place there.

Where the runs go (`plan_workers`, a rule):
- on a CPU with at least 2 usable cores and 2 runs: `min(cores, B)` worker processes
  (`workers.Pool`), each pinned to one core with XLA on one thread, each training its share of the
  runs one after another, when the batch's estimated training time (`estimate_seconds`) is long
  enough for the parallel part to repay the workers' start (`WORKER_START_S`);
- otherwise (one core, one run, a short batch, or a GPU/TPU backend) in this process, the runs one
  after another. (On an accelerator the callers that can vmap a batch, `sweep.run_group` on several
  devices and `experiments/common.train_many` with batch_mode "vmap", keep their vmapped programs,
  both through the vmapped strategy's one host loop, `psairl_jax.engine.vmapped`.)
`PSAIRL_WORKERS=n` (or `workers=n`) overrides the rule: 0 or 1 in process, n >= 2 processes.

Why not vmap on a CPU: measured on the 2-core machine, 16 vmapped PS-AIRL configurations trained
at 0.56x the speed of running them one after another (benchmarks/sweep_speedup.py), and XLA's
intra-op threads barely help a small program (PS-PPO 125 k agent-steps/s on one core, 120 k on
two), so the second core is best used by a second, independent run.
"""

from __future__ import annotations

import os
import time
from typing import Any, NamedTuple

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS, TrainConfig

WORKERS_ENV = "PSAIRL_WORKERS"
# One-core training rates used to estimate a batch's time (agent-steps/s, conservative, on the 2-core
# machine: PS-PPO 125 k on one core in benchmarks/train_throughput.py; PS-AIRL about 27 k in a worker
# of benchmarks/sweep_speedup.py, BC warm start excluded), and what starting the workers costs: 6.6 s
# in that benchmark's cold start (batched cold minus warm minus the compile of the sequential run:
# start, import, the expert sent, the second worker waiting for the first one's programs).
# Processes only pay for batches whose parallel saving exceeds it.
CPU_RATE = {"ppo": 100_000, "airl": 25_000}
WORKER_START_S = 7.0


class Run(NamedTuple):
    """One run's own inputs: key uint32 [2] (key data of its training key), hp {HParams field:
    float}, n_valid (expert rows it samples from; None: all), disc_params (numpy tree replacing the
    initial discriminator parameters, a frozen learned reward; None: keep), eval_key uint32 [2]
    (key data of its evaluation key; None: no evaluation)."""

    key: np.ndarray
    hp: dict
    n_valid: int | None = None
    disc_params: Any = None
    eval_key: np.ndarray | None = None


class _KeyData(NamedTuple):
    """A typed PRNG key sent between processes as its raw key data."""

    data: np.ndarray


def to_host(tree):
    """numpy copy of a tree (typed keys as _KeyData), picklable without jax."""
    import jax

    def one(x):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return _KeyData(np.asarray(jax.random.key_data(x)))
        return np.asarray(x)

    return jax.tree.map(one, tree)


def from_host(tree):
    """Inverse of to_host: jax arrays, typed keys rebuilt."""
    import jax
    import jax.numpy as jnp

    def one(x):
        return jax.random.wrap_key_data(jnp.asarray(x.data)) if isinstance(x, _KeyData) else jnp.asarray(x)

    return jax.tree.map(one, tree, is_leaf=lambda x: isinstance(x, _KeyData))


def score_final(trainer, runner, k_eval, eval_modes: tuple, eval_episodes: int) -> dict:
    """{score_<mode> [], policy_norm []}: the final policy scored on `eval_episodes` fresh episodes
    per evaluation mode (deterministic: the mean action); jittable, vmappable."""
    import jax.numpy as jnp
    import optax

    from psairl_jax.rollout import score_episodes

    out = {"policy_norm": optax.global_norm(runner.params["policy"])}
    for mode in eval_modes:
        act = trainer.act_fn(runner.params, runner.norm, deterministic=mode == "deterministic")
        out[f"score_{mode}"] = jnp.mean(score_episodes(trainer.env, trainer.env_params, act, k_eval, eval_episodes))
    return out


def hp_dict(hp) -> dict:
    """{HParams field: float} of an HParams (or of a dict with those fields)."""
    return {f: float(hp[f] if isinstance(hp, dict) else getattr(hp, f)) for f in HPARAM_FIELDS}


def estimate_seconds(cfg: TrainConfig, n_runs: int) -> float:
    """Rough one-core time of a batch's training: its agent-steps at CPU_RATE."""
    return n_runs * cfg.n_iterations * cfg.agent_steps_per_iteration / CPU_RATE.get(cfg.algo, CPU_RATE["airl"])


def plan_workers(cfg: TrainConfig, n_runs: int, workers: int | None = None, platform: str | None = None) -> int:
    """How many worker processes a batch gets (0: in this process), by the rule in the module doc."""
    from psairl_jax.engine.workers import usable_cores

    if workers is None and os.environ.get(WORKERS_ENV, "").strip():
        try:
            workers = int(os.environ[WORKERS_ENV])
        except ValueError:
            raise ValueError(f"{WORKERS_ENV} must be an integer, got {os.environ[WORKERS_ENV]!r}") from None
    if workers is not None:
        return 0 if workers <= 1 else int(workers)
    if platform is None:
        import jax

        platform = jax.default_backend()
    w = min(len(usable_cores()), n_runs)
    if platform != "cpu" or w < 2:
        return 0
    est = estimate_seconds(cfg, n_runs)
    return w if est / w + WORKER_START_S < est else 0


_LOCAL: dict = {"fingerprint": None, "cache": {}}  # this process's programs for the last payload


def fingerprint(payload) -> str | None:
    """sha1 of the pickled payload (same trainer, expert and options: the compiled programs fit),
    or None when it does not pickle."""
    import hashlib
    import pickle

    try:
        return hashlib.sha1(pickle.dumps(payload, protocol=4)).hexdigest()
    except Exception:  # noqa: BLE001 - e.g. a trainer holding a lambda: no reuse, still correct
        return None


def _one_run(payload: dict, run: Run, cache: dict, chan) -> dict:
    """Train (and score) one run: what each worker, or this process, does for each run."""
    import jax

    from psairl_jax.engine.loop import train_run
    from psairl_jax.engine.program import HParams

    trainer, expert = payload["trainer"], payload["expert"]
    t0 = time.time()
    key = jax.random.wrap_key_data(np.asarray(run.key, np.uint32))
    hp = HParams(**{f: np.float32(run.hp[f]) for f in HPARAM_FIELDS})
    if expert is not None and run.n_valid is not None:
        expert = expert.with_rows(np.int32(run.n_valid))
    label = f" (run {run.index} of the batch)"
    runner, metrics, _, tm = train_run(
        trainer,
        key,
        hp,
        expert,
        disc_params=run.disc_params,
        chunk=payload["chunk"],
        programs=cache,
        label=label,
        guard=payload["guard"],
    )
    out = {"metrics": metrics, "compile_s": tm["compile_s"], "run_s": tm["run_s"]}
    if run.eval_key is not None and payload["eval_modes"]:
        if "finish" not in cache:
            modes, episodes = tuple(payload["eval_modes"]), payload["eval_episodes"]
            cache["finish"] = jax.jit(lambda r, k: score_final(trainer, r, k, modes, episodes))
        k_eval = jax.random.wrap_key_data(np.asarray(run.eval_key, np.uint32))
        out["scores"] = {k: np.asarray(v) for k, v in jax.device_get(cache["finish"](runner, k_eval)).items()}
    if payload["keep_runner"]:
        out["runner"] = to_host(runner)
    out["t_start"], out["t_end"] = t0, time.time()
    ret = float(metrics["mean_return"][-1]) if "mean_return" in metrics else float("nan")
    chan.log(
        f"[{payload['desc']}]   run {run.index + 1}/{run.total} in {out['t_end'] - t0:.1f} s "
        f"(compile {tm['compile_s']:.1f} s), final training return {ret:.2f}"
    )
    return out


def train_batch(
    trainer,
    runs: list[Run],
    expert=None,
    *,
    chunk: int | None = None,
    eval_modes: tuple = (),
    eval_episodes: int = 10,
    keep_runner: bool = False,
    guard: bool = True,
    workers: int | None = None,
    pool=None,
    log=None,
    desc: str = "batch",
) -> tuple[list[dict], dict]:
    """Train B = len(runs) runs of trainer.config, each by `loop.train_run`, spread by `plan_workers`.

    expert: Expert (numpy or jax arrays) shared by the runs, or None. chunk: iterations per compiled
    call (default `loop.chunk_length`). eval_modes/eval_episodes: each run with an eval_key is
    scored by `score_final`. pool: a `workers.Pool` to use (kept open by the caller across batches).
    Returns ([per run: metrics {name: numpy [n_iterations]}, scores {score_<mode>, policy_norm},
    runner (with keep_runner: numpy tree, `from_host` rebuilds it), compile_s, run_s], info:
    strategy, workers, wall_s, run_window_s (first run's start to last run's end in the workers),
    compile_s (the longest first-run compile of any worker)).
    A diverged run raises loop.DivergenceError naming it (its index in the batch); with guard=False
    every run trains to the end and its metrics' `finite` flags say which diverged.
    """
    import jax

    from psairl_jax.engine.loop import chunk_length

    log = log or (lambda m: None)
    cfg = trainer.config
    chunk = chunk or chunk_length(cfg.n_iterations)
    host_expert = None if expert is None else jax.tree.map(np.asarray, expert)
    payload = {
        "trainer": trainer,
        "expert": host_expert,
        "chunk": chunk,
        "eval_modes": tuple(eval_modes),
        "eval_episodes": eval_episodes,
        "keep_runner": keep_runner,
        "guard": guard,
        "desc": desc,
    }
    items = [_Indexed(*r, index=i, total=len(runs)) for i, r in enumerate(runs)]
    n_workers = pool.size if pool is not None else plan_workers(cfg, len(runs), workers)
    t0 = time.perf_counter()
    fp = fingerprint(payload)
    if fp is None and n_workers >= 2 and pool is None:
        log(f"[{desc}] the trainer does not pickle (a lambda in it?): the runs stay in this process")
        n_workers = 0
    if n_workers >= 2:
        from psairl_jax.engine.workers import Pool

        log(f"[{desc}] {len(runs)} runs on {n_workers} worker processes (one core, one XLA thread each)")
        own = pool is None
        pool = pool or Pool(n_workers)
        try:
            outs = pool.map(_one_run, payload, items, log, fingerprint=fp)
        finally:
            if own:
                pool.close()
        strategy = "processes"
    else:
        log(f"[{desc}] {len(runs)} runs in this process, one after another")
        from psairl_jax.engine.workers import Channel

        if fp is None or fp != _LOCAL["fingerprint"]:
            _LOCAL.update(fingerprint=fp, cache={})
        cache = _LOCAL["cache"]
        payload["expert"] = expert
        outs = [_one_run(payload, it, cache, Channel(log=log)) for it in items]
        strategy = "in-process"
    wall = time.perf_counter() - t0
    firsts: dict = {}
    for o in outs:  # a worker's first run carries its compile time; the others reuse the programs
        firsts.setdefault(round(o["t_start"], 3), o["compile_s"])
    info = {
        "strategy": strategy,
        "workers": max(1, n_workers),
        "runs": len(runs),
        "wall_s": wall,
        "run_window_s": max(o["t_end"] for o in outs) - min(o["t_start"] for o in outs),
        "compile_s": max(o["compile_s"] for o in outs),
        "run_s": sum(o["run_s"] for o in outs),
    }
    log(f"[{desc}] {len(runs)} runs done in {wall:.1f} s ({strategy}, {info['workers']} worker(s))")
    return outs, info


class _Indexed(NamedTuple):
    """A Run with its index in the batch (for messages)."""

    key: np.ndarray
    hp: dict
    n_valid: int | None = None
    disc_params: Any = None
    eval_key: np.ndarray | None = None
    index: int = 0
    total: int = 1


def stack_outputs(outs: list[dict], name: str) -> dict:
    """{field: numpy [B, ...]} of one per-run output ("metrics" or "scores") over the batch."""
    return {k: np.stack([np.asarray(o[name][k]) for o in outs]) for k in outs[0][name]}


def stack_runners(outs: list[dict]):
    """The runs' final runners as one tree with a leading [B] axis (jax arrays, typed keys)."""
    import jax

    trees = [from_host(o["runner"]) for o in outs]
    return jax.tree.map(lambda *x: jax.numpy.stack(x), *trees)
