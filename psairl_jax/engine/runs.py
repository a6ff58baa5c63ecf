"""The one training dispatcher: `train_runs(trainer, runs, expert, strategy=...)` trains a list of
runs of one static `TrainConfig`, for `run` (through `fit`), `sweep`, the tracks job and every
experiment. Each run has its own training key, `HParams`, count of expert rows
(`Expert.with_rows`), optional frozen-reward parameters and evaluation key (`spec.Run`).

Strategies (one spelling everywhere):
- "sequential": the runs one after another in this process, each by the one host loop
  (`loop.train_run`) with the single-run program, so a run's result depends only on its own
  inputs, never on the batch it is in or its place there; a single run may checkpoint, resume,
  log and show progress (`fit`);
- "workers": the same, in `min(cores, B)` worker processes (`workers.Pool`), each pinned to one
  core with XLA on one thread, each training its share of the runs one after another;
- "vmap": the runs side by side in one `jit(vmap(Trainer.run))` program sharded over the devices,
  in memory-sized chunks of runs (`vmapped.train_vmapped`; accelerators, several devices).
strategy None picks: "vmap" off a single-process CPU; else "workers" where the rule
`plan_workers` gives at least 2 (at least 2 usable cores and runs, and a batch whose estimated
training time, `estimate_seconds`, repays the workers' start, `WORKER_START_S`), else "sequential".
`PSAIRL_WORKERS=n` (or `workers=n`) overrides the rule: 0 or 1 in process, n >= 2 processes.

Divergence, in every strategy: with guard (the default) a non-finite loss, parameter or reward
raises loop.DivergenceError naming the run (its index in the batch), the quantity and the
iteration; with guard=False every run trains to the end and its metrics' `finite` flags say which
diverged (a sweep records them).

Why not vmap on a CPU: measured on the 2-core machine, 16 vmapped PS-AIRL configurations trained
at 0.56x the speed of running them one after another (benchmarks/sweep_speedup.py), and XLA's
intra-op threads barely help a small program (PS-PPO 125 k agent-steps/s on one core, 120 k on
two), so the second core is best used by a second, independent run.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Any, NamedTuple

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS, TrainConfig
from psairl_jax.engine.loop import chunk_length, train_run
from psairl_jax.engine.spec import (  # noqa: F401  (re-exported: the runs' inputs and outputs)
    KeyData,
    Run,
    from_host,
    hp_dict,
    score_final,
    stack_outputs,
    stack_runners,
    to_host,
)

STRATEGIES = ("sequential", "workers", "vmap")
WORKERS_ENV = "PSAIRL_WORKERS"
# One-core training rates used to estimate a batch's time (agent-steps/s, conservative, on the 2-core
# machine: PS-PPO 125 k on one core in benchmarks/train_throughput.py; PS-AIRL about 27 k in a worker
# of benchmarks/sweep_speedup.py, BC warm start excluded), and what starting the workers costs: 6.6 s
# in that benchmark's cold start (batched cold minus warm minus the compile of the sequential run:
# start, import, the expert sent, the second worker waiting for the first one's programs).
# Processes only pay for batches whose parallel saving exceeds it.
CPU_RATE = {"ppo": 100_000, "airl": 25_000}
WORKER_START_S = 7.0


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


def pick_strategy(cfg: TrainConfig, n_runs: int, workers: int | None = None, devices=None) -> str:
    """The strategy None stands for (module doc)."""
    import jax

    devices = list(devices if devices is not None else jax.devices())
    one_cpu = len(devices) == 1 and devices[0].platform == "cpu" and jax.process_count() == 1
    if not one_cpu:
        return "vmap"
    return "workers" if plan_workers(cfg, n_runs, workers, devices[0].platform) >= 2 else "sequential"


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


class Indexed(NamedTuple):
    """A Run with its index in the batch (for messages)."""

    key: np.ndarray
    hp: dict | None = None
    n_valid: int | None = None
    disc_params: Any = None
    eval_key: np.ndarray | None = None
    index: int = 0
    total: int = 1


def train_one(payload: dict, run: Indexed, cache: dict, chan) -> dict:
    """Train (and score) one run by `loop.train_run`: what each worker, or this process, does for
    each run of the "sequential" and "workers" strategies."""
    import jax

    from psairl_jax.engine.program import HParams

    trainer, expert = payload["trainer"], payload["expert"]
    t0 = time.time()
    key = jax.random.wrap_key_data(np.asarray(run.key, np.uint32))
    hp = run.hp
    if isinstance(hp, dict):  # a batch's runs: float32, whatever the caller's types
        hp = HParams(**{f: np.float32(hp[f]) for f in HPARAM_FIELDS})
    if expert is not None and run.n_valid is not None:
        expert = expert.with_rows(np.int32(run.n_valid))
    label = "" if payload.get("single") else f" (run {run.index} of the batch)"
    runner, metrics, history, tm = train_run(
        trainer,
        key,
        hp,
        expert,
        disc_params=run.disc_params,
        chunk=payload["chunk"],
        programs=cache,
        label=label,
        guard=payload["guard"],
        **payload.get("single", {}),
    )
    out = {"metrics": metrics, "compile_s": tm["compile_s"], "run_s": tm["run_s"], "timings": tm}
    if payload.get("single"):
        out["history"] = history
    if run.eval_key is not None and payload["eval_modes"]:
        if "finish" not in cache:
            modes, episodes = tuple(payload["eval_modes"]), payload["eval_episodes"]
            cache["finish"] = jax.jit(lambda r, k: score_final(trainer, r, k, modes, episodes))
        k_eval = jax.random.wrap_key_data(np.asarray(run.eval_key, np.uint32))
        out["scores"] = {k: np.asarray(v) for k, v in jax.device_get(cache["finish"](runner, k_eval)).items()}
    if payload["keep_runner"]:
        out["runner"] = runner if payload.get("single") else to_host(runner)
    out["t_start"], out["t_end"] = t0, time.time()
    ret = float(metrics["mean_return"][-1]) if "mean_return" in metrics else float("nan")
    if not payload.get("single"):
        chan.log(
            f"[{payload['desc']}]   run {run.index + 1}/{run.total} in {out['t_end'] - t0:.1f} s "
            f"(compile {tm['compile_s']:.1f} s), final training return {ret:.2f}"
        )
    return out


def train_runs(
    trainer,
    runs: list[Run],
    expert=None,
    *,
    strategy: str | None = None,
    chunk: int | None = None,
    eval_modes: tuple = (),
    eval_episodes: int = 10,
    keep_runner: bool = False,
    guard: bool = True,
    workers: int | None = None,
    pool=None,
    devices=None,
    max_memory_bytes: int | None = None,
    metric_names=None,
    single: dict | None = None,
    log=None,
    desc: str = "train",
) -> tuple[list[dict], dict]:
    """Train B = len(runs) runs of trainer.config under `strategy` (module doc; None: picked).

    expert: Expert (numpy or jax arrays) shared by the runs, or None. chunk: iterations per compiled
    call (default `loop.chunk_length`). eval_modes/eval_episodes: each run with an eval_key is scored
    by `score_final`. pool: a `workers.Pool` for "workers" (kept open by the caller across batches).
    devices, max_memory_bytes, metric_names: the "vmap" strategy's (`vmapped.train_vmapped`).
    single: `loop.train_run`'s options of one run in this process (ckpt_dir, resume, log_path,
    checkpoint_every, on_start, on_chunk; "sequential" with one run only, see `fit`).
    Returns ([per run: metrics {name: numpy [iterations trained]}, scores {score_<mode>,
    policy_norm}, runner (with keep_runner: numpy tree, `from_host` rebuilds it; a single run's is
    the runner itself), compile_s, run_s, timings, history (single)], info: strategy, workers, runs,
    wall_s, compile_s (the longest first-run compile of any worker), run_s ...).
    A diverged run raises loop.DivergenceError naming it, unless guard=False (module doc).
    """
    log = log or (lambda m: None)
    cfg = trainer.config
    chunk = chunk or chunk_length(cfg.n_iterations)
    if strategy is not None and strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    if single and (len(runs) != 1 or strategy not in (None, "sequential")):
        raise ValueError("checkpointing, logging and progress of a run need one run trained sequentially")
    strategy = strategy or ("sequential" if single else pick_strategy(cfg, len(runs), workers, devices))
    if pool is not None and strategy != "vmap":
        strategy = "workers"
    if strategy == "vmap":
        from psairl_jax.engine.vmapped import train_vmapped

        if cfg.n_iterations % chunk:
            chunk = max(d for d in range(1, min(chunk, cfg.n_iterations) + 1) if cfg.n_iterations % d == 0)
        return train_vmapped(
            trainer,
            runs,
            expert,
            chunk=chunk,
            eval_modes=eval_modes,
            eval_episodes=eval_episodes,
            keep_runner=keep_runner,
            guard=guard,
            devices=devices,
            max_memory_bytes=max_memory_bytes,
            metric_names=metric_names,
            log=log,
            desc=desc,
        )
    import jax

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
    items = [Indexed(*r, index=i, total=len(runs)) for i, r in enumerate(runs)]
    n_workers = 0
    if strategy == "workers":
        n_workers = pool.size if pool is not None else max(2, plan_workers(cfg, len(runs), workers))
    t0 = time.perf_counter()
    # a single run (fit) compiles its own programs: no pickling of its (possibly large) expert
    fp = None if single else fingerprint(payload)
    if fp is None and n_workers >= 2 and pool is None:
        log(f"[{desc}] the trainer does not pickle (a lambda in it?): the runs stay in this process")
        n_workers, strategy = 0, "sequential"
    if n_workers >= 2:
        from psairl_jax.engine.workers import Pool

        log(f"[{desc}] {len(runs)} runs on {n_workers} worker processes (one core, one XLA thread each)")
        own = pool is None
        pool = pool or Pool(n_workers)
        try:
            outs = pool.map(train_one, payload, items, log, fingerprint=fp)
        finally:
            if own:
                pool.close()
    else:
        from psairl_jax.engine.workers import Channel

        if len(runs) > 1:
            log(f"[{desc}] {len(runs)} runs in this process, one after another")
        if single:
            cache = {}
        else:
            if fp is None or fp != _LOCAL["fingerprint"]:
                _LOCAL.update(fingerprint=fp, cache={})
            cache = _LOCAL["cache"]
        payload["expert"] = expert
        if single:
            payload["single"] = single
        outs = [train_one(payload, it, cache, Channel(log=log)) for it in items]
    wall = time.perf_counter() - t0
    info = {
        "strategy": strategy,
        "workers": max(1, n_workers),
        "runs": len(runs),
        "wall_s": wall,
        "run_window_s": max(o["t_end"] for o in outs) - min(o["t_start"] for o in outs),
        "compile_s": max(o["compile_s"] for o in outs),
        "run_s": sum(o["run_s"] for o in outs),
    }
    if len(runs) > 1:
        log(f"[{desc}] {len(runs)} runs done in {wall:.1f} s ({strategy}, {info['workers']} worker(s))")
    return outs, info


def fit(
    trainer,
    key,
    hp=None,
    expert=None,
    *,
    ckpt_dir: str | None = None,
    resume: bool = False,
    log_path: str | None = None,
    progress: bool = True,
    desc: str = "train",
    checkpoint_every: int = 1,
    chunk: int | None = None,
):
    """Train one run to `config.n_iterations` with a progress bar; returns (runner, history rows, timings).

    `train_runs` of one run, sequentially, with the host loop's checkpoint, log and progress
    callbacks. timings: compile_s, run_s and agent_steps_per_s (None when the checkpoint had
    already finished). The runner is checkpointed after every `checkpoint_every`-th chunk (counted
    from iteration 0, so a resumed run checkpoints at the same iterations) and after the last one.
    A non-finite loss, parameter or reward raises DivergenceError naming it and its iteration; no
    checkpoint is written for the diverged chunk, so the last good one is kept.
    """
    import jax

    cfg: TrainConfig = trainer.config
    chunk = chunk or chunk_length(cfg.n_iterations)
    bars: list = []

    def on_start(iteration):
        from tqdm.auto import tqdm

        bars.append(
            tqdm(total=cfg.n_iterations, initial=iteration, desc=desc, unit="it", file=sys.stderr, dynamic_ncols=True)
        )

    def on_chunk(iteration, seconds, row):
        rate = chunk * cfg.agent_steps_per_iteration / max(seconds, 1e-9)
        bars[0].set_postfix_str(f"agent-steps/s {rate:,.0f} return {row.get('mean_return', math.nan):.2f}")
        bars[0].update(chunk)

    single = {"ckpt_dir": ckpt_dir, "resume": resume, "log_path": log_path, "checkpoint_every": checkpoint_every}
    if progress:
        single.update(on_start=on_start, on_chunk=on_chunk)
    run = Run(np.asarray(jax.random.key_data(key)), hp)
    try:
        (out,), _ = train_runs(
            trainer, [run], expert, strategy="sequential", chunk=chunk, keep_runner=True, single=single, desc=desc
        )
    finally:
        for bar in bars:
            bar.close()
    return out["runner"], out["history"], out["timings"]
