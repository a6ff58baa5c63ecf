"""Vmapped sweep against the same configurations run one after another.

16 PS-AIRL configurations (4 lr x 4 disc_lr) on Vicsek with N = 10 agents, each trained and
evaluated by `sweep.make_program`:
  vmapped:    one `jit(vmap(program))` call over the 16 configurations (sweep.run_group, one device);
  sequential: one `jit(program)` compiled once (all shapes are equal) and called 16 times.
Reports run time without compile (best of --repeats) and with compile, and their ratio.

    python benchmarks/sweep_speedup.py --quick --json benchmarks/results/sweep_speedup.json
    python benchmarks/sweep_speedup.py --iterations 10 --n-envs 8 --n-steps 100
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import jax
import numpy as np

from psairl_jax import sweep
from psairl_jax.evaluate import expert_act
from psairl_jax.pipeline import collect_demos
from psairl_jax.train import HParams, Trainer, expert_from_demos


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="2 iterations, 1 repeat")
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--iterations", type=int, default=4)
    p.add_argument("--n-envs", type=int, default=8, help="envs per configuration (default 8, the PS-AIRL default)")
    p.add_argument("--n-steps", type=int, default=100, help="rollout steps per iteration (default 100)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--eval-episodes", type=int, default=4)
    a = p.parse_args(argv)
    if a.quick:
        a.iterations, a.repeats = 2, 1

    grid = sweep.parse_grid(["ppo.lr=1e-4,3e-4,1e-3,3e-3", "airl.disc_lr=3e-5,1e-4,3e-4,1e-3"])
    configs = sweep.expand(grid)
    base = sweep.train_config("vicsek", "airl", a.agents, 10, None, {})
    base = dataclasses.replace(base, n_iterations=a.iterations, n_envs=a.n_envs, n_steps=a.n_steps)
    cfgs = [dataclasses.replace(base, hparams=dataclasses.replace(base.hparams, **c)) for c in configs]
    trainer = Trainer(base)
    env, ep = trainer.env, trainer.env_params
    demos = collect_demos(env, ep, expert_act(env, ep), jax.random.key(1), 4, seed=0, score=None, source="rule")
    expert = expert_from_demos(demos, ep)
    hp = sweep.stack_hparams(cfgs)
    keys = np.repeat(sweep.run_keys([0]), len(cfgs), 0)
    modes = ("stochastic",)
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    print(f"{len(cfgs)} configs, N = {a.agents}, {a.iterations} iterations of {base.agent_steps_per_iteration} "
          f"agent-steps each, {jax.device_count()} {jax.devices()[0].platform} device(s)", file=sys.stderr)  # fmt: skip

    # vmapped: sweep.run_group on one device (it reports compile and run time apart); best of repeats
    dev = jax.devices()[:1]
    vm_runs, vm_compile = [], None
    for _ in range(a.repeats):
        res_v, info = sweep.run_group(trainer, hp, keys, expert, eval_modes=modes, eval_episodes=a.eval_episodes,
                                      devices=dev, log=log)  # fmt: skip
        vm_compile = info["compile_s"] if vm_compile is None else vm_compile
        vm_runs.append(info["run_s"])
    vmapped_s = min(vm_runs)
    program = sweep.make_program(trainer, modes, a.eval_episodes)

    # sequential: one jitted single-config program, compiled once, called for each configuration
    sfn = jax.jit(program)
    one = lambda i: HParams(**{k: np.float32(v[i]) for k, v in hp.items()})  # noqa: E731
    t = time.perf_counter()
    scomp = sfn.lower(keys[0], one(0), expert).compile()
    seq_compile = time.perf_counter() - t
    seq_runs, scores = [], None
    for _ in range(a.repeats):
        t = time.perf_counter()
        outs = [jax.block_until_ready(scomp(keys[i], one(i), expert)) for i in range(len(cfgs))]
        seq_runs.append(time.perf_counter() - t)
        scores = np.array([float(o["score_stochastic"]) for o in outs])
    sequential_s = min(seq_runs)
    max_diff = float(np.max(np.abs(scores - res_v["score_stochastic"])))

    out = {
        "configs": len(cfgs),
        "agents": a.agents,
        "iterations": a.iterations,
        "n_envs": a.n_envs,
        "n_steps": a.n_steps,
        "agent_steps_per_config": a.iterations * base.agent_steps_per_iteration,
        "vmapped_s": vmapped_s,
        "sequential_s": sequential_s,
        "speedup": sequential_s / vmapped_s,
        "vmapped_compile_s": vm_compile,
        "sequential_compile_s": seq_compile,
        "vmapped_with_compile_s": vm_compile + vmapped_s,
        "sequential_with_compile_s": seq_compile + sequential_s,
        "speedup_with_compile": (seq_compile + sequential_s) / (vm_compile + vmapped_s),
        "max_score_difference": max_diff,
        "repeats": a.repeats,
        "quick": a.quick,
        "device": f"{jax.device_count()} x {jax.devices()[0].device_kind}",
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
    }
    print(json.dumps(out, indent=2))
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
            f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
