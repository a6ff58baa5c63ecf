"""The sweep's batched training against the same configurations run one after another.

16 PS-AIRL configurations (4 lr x 4 disc_lr) on Vicsek with N = 10 agents, each trained and
evaluated as `sweep.train_group` trains them:
  batched:    the sweep's CPU strategy (`psairl_jax.engine.runs`): the runs spread over worker processes,
              one per core (XLA on one thread each), each running its share one after another;
  sequential: the same runs one after another in this process (`train_group(..., workers=0)`: each
              run as `run` trains it, XLA's default threads);
  vmapped:    one `jit(vmap(...))` program over the 16 configurations (`train_group(...,
              strategy="vmap")`, one device), measured once.
"With compile" is a cold start: the first call, workers started and programs compiled from
nothing (the workers get a fresh, empty compilation cache); the run time is the best of the
next --repeats calls, programs already compiled. `max_score_difference` compares the batched and
the sequential score of each configuration (same key), `vmapped_max_score_difference` the vmapped
and the sequential one.

    python benchmarks/sweep_speedup.py --json benchmarks/results/sweep_speedup.json
    python benchmarks/sweep_speedup.py --quick   # a smoke run in seconds, same figures (not a measurement)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

import bench_io
import jax
import numpy as np

from psairl_jax import sweep
from psairl_jax.engine import runs as batch
from psairl_jax.engine import workers
from psairl_jax.engine.program import Trainer, expert_from_demos
from psairl_jax.evaluate import expert_act
from psairl_jax.pipeline import collect_demos


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick", action="store_true", help="a smoke run: 2 configurations, 2 iterations of 1 env x 16 steps, 1 repeat"
    )
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--iterations", type=int, default=4)
    p.add_argument("--n-envs", type=int, default=8, help="envs per configuration (default 8, the PS-AIRL default)")
    p.add_argument("--n-steps", type=int, default=100, help="rollout steps per iteration (default 100)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--eval-episodes", type=int, default=4)
    a = p.parse_args(argv)
    started = time.perf_counter()
    if a.quick:
        a.iterations, a.repeats, a.n_envs, a.n_steps, a.eval_episodes = 2, 1, 1, 16, 1

    grid = ["ppo.lr=1e-4,3e-4,1e-3,3e-3", "airl.disc_lr=3e-5,1e-4,3e-4,1e-3"]
    configs = sweep.expand(sweep.parse_grid(["ppo.lr=3e-4,1e-3", "airl.disc_lr=1e-4"] if a.quick else grid))
    base = sweep.train_config("vicsek", "airl", a.agents, 10, None, {})
    base = dataclasses.replace(base, n_iterations=a.iterations, n_envs=a.n_envs, n_steps=a.n_steps)
    if a.quick:  # the shipped 2,000 BC steps in every run's init would be most of a smoke run
        base = base.with_fields(bc_warm_start=20)
    cfgs = [dataclasses.replace(base, hparams=dataclasses.replace(base.hparams, **c)) for c in configs]
    trainer = Trainer(base)
    env, ep = trainer.env, trainer.env_params
    demos = collect_demos(env, ep, expert_act(env, ep), jax.random.key(1), 4, seed=0, score=None, source="rule")
    expert = expert_from_demos(demos, ep)
    hp = sweep.stack_hparams(cfgs)
    keys = np.repeat(sweep.run_keys([0]), len(cfgs), 0)
    modes = ("stochastic",)
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    print(
        f"{len(cfgs)} configs, N = {a.agents}, {a.iterations} iterations of {base.agent_steps_per_iteration} "
        f"agent-steps each, {jax.device_count()} {jax.devices()[0].platform} device(s)",
        file=sys.stderr,
    )
    dev = jax.devices()[:1]
    common = dict(eval_modes=modes, eval_episodes=a.eval_episodes, devices=dev, log=log)

    def timed(repeats, **kw):
        """(cold wall s, best warm wall s, scores [16], info of the cold call)."""
        walls, scores, info0 = [], None, None
        for _ in range(repeats + 1):
            t = time.perf_counter()
            res, info = sweep.train_group(trainer, hp, keys, expert, **common, **kw)
            walls.append(time.perf_counter() - t)
            scores, info0 = res["score_stochastic"], info0 or info
        return walls[0], min(walls[1:]) if repeats else None, np.asarray(scores), info0

    seq_cold, seq_s, seq_scores, _ = timed(a.repeats, strategy="sequential", workers=0)
    # the spread over seeds of one configuration (the first), for scale: 16 seeds, same programs
    seed_hp = {k: np.repeat(v[:1], len(cfgs)) for k, v in hp.items()}
    seed_res, _ = sweep.train_group(
        trainer, seed_hp, sweep.run_keys(range(len(cfgs))), expert, **common, strategy="sequential", workers=0
    )
    seed_scores = np.asarray(seed_res["score_stochastic"])
    n_workers = batch.plan_workers(base, len(cfgs))
    with tempfile.TemporaryDirectory() as cache:
        t = time.perf_counter()
        pool = workers.Pool(max(n_workers, 2), cache=cache) if n_workers >= 2 else None
        start_s = time.perf_counter() - t
        try:
            b_cold, b_s, b_scores, b_info = timed(a.repeats, strategy="workers", pool=pool, workers=n_workers)
        finally:
            if pool is not None:
                pool.close()
    b_cold += start_s
    vm_cold, _, vm_scores, vm_info = timed(0, strategy="vmap")

    out = {
        "configs": len(cfgs),
        "agents": a.agents,
        "iterations": a.iterations,
        "n_envs": a.n_envs,
        "n_steps": a.n_steps,
        "agent_steps_per_config": a.iterations * base.agent_steps_per_iteration,
        "strategy": b_info["strategy"],
        "workers": b_info["workers"],
        "batched_s": b_s,
        "sequential_s": seq_s,
        "speedup": seq_s / b_s,
        "batched_with_compile_s": b_cold,
        "sequential_with_compile_s": seq_cold,
        "speedup_with_compile": seq_cold / b_cold,
        "batched_compile_s": b_cold - b_s,
        "sequential_compile_s": seq_cold - seq_s,
        "max_score_difference": float(np.max(np.abs(b_scores - seq_scores))),
        "vmapped_s": vm_info["run_s"],
        "vmapped_compile_s": vm_info["compile_s"],
        "vmapped_with_compile_s": vm_cold,
        "vmapped_speedup": seq_s / vm_info["run_s"],
        "vmapped_max_score_difference": float(np.max(np.abs(vm_scores - seq_scores))),
        "seed_std_of_scores": float(np.std(seed_scores)),
        "seed_range_of_scores": float(np.ptp(seed_scores)),
        "repeats": a.repeats,
        "device": f"{jax.device_count()} x {jax.devices()[0].device_kind}",
        "cpu_count": os.cpu_count(),
        "usable_cores": len(workers.usable_cores()),
        **bench_io.run_info(a.quick, started),
    }
    print(json.dumps(out, indent=2))
    if a.json:
        bench_io.write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
