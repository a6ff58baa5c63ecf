"""`python -m psairl_jax.sweep`: the command. Plans (every flag checked), runs each group of
configurations as one batched program, writes the outputs (process 0 only) and prints the best
configuration as one JSON line on stdout.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import time

import numpy as np

from psairl_jax import compile_cache
from psairl_jax.errors import EXIT_BAD_INPUT, interrupted, one_line, sigterm_as_interrupt
from psairl_jax.io import dumps
from psairl_jax.sweep.grid import STATIC_FIELDS, SweepError, describe, fmt_value, run_budget, stack_hparams
from psairl_jax.sweep.plan import Plan, build_parser, plan_from_args, references_and_expert
from psairl_jax.sweep.program import run_keys, train_group
from psairl_jax.sweep.report import result_row, write_outputs


def run_plan(plan: Plan, log) -> dict:
    """Collect references and demonstrations, run every group, write the outputs. Returns the best entry."""
    import jax

    from psairl_jax.engine.program import Trainer
    from psairl_jax.evaluate import METRICS

    args = plan.args
    devices = jax.devices()
    budget = None if args.max_memory_gb is None else int(args.max_memory_gb * 2**30)
    log(
        f"[sweep] {len(plan.configs)} configurations x {len(plan.seeds)} seeds in {len(plan.groups)} compiled "
        f"program(s) on {len(devices)} {devices[0].platform} device(s)"
    )
    t_start = time.perf_counter()
    rows: list = [None] * (len(plan.configs) * len(plan.seeds))
    curves: dict = {}
    refs: dict = {}
    groups_info = []
    keys_one = run_keys(plan.seeds)
    for gi, (gcfg, idx) in enumerate(plan.groups):
        swarm = (gcfg.n_agents, gcfg.n_neighbours)
        if swarm not in refs:
            refs[swarm] = references_and_expert(plan, gcfg, log)
            r = refs[swarm][0]
            log(
                f"[sweep] references N = {gcfg.n_agents}: random {r['random']['mean']:.3f}, expert "
                f"{r['expert']['mean']:.3f} ({r['expert_source']})"
            )
        ref, expert = refs[swarm]
        statics = {k: fmt_value(plan.configs[idx[0]][k]) for k in STATIC_FIELDS if k in plan.configs[idx[0]]}
        log(
            f"[sweep] group {gi + 1}/{len(plan.groups)} {statics or ''}: {len(idx)} configurations x "
            f"{len(plan.seeds)} seeds, {gcfg.n_iterations} iterations of {gcfg.agent_steps_per_iteration} agent-steps"
        )
        cfgs = [plan.cfgs[i] for i in idx for _ in plan.seeds]
        hp = stack_hparams(cfgs)
        keys = np.concatenate([keys_one] * len(idx))
        res, info = train_group(
            Trainer(gcfg),
            hp,
            keys,
            expert,
            eval_modes=plan.eval_modes,
            eval_episodes=args.eval_episodes,
            devices=devices,
            max_memory_bytes=budget,
            iterations_per_call=args.iterations_per_call,
            log=log,
        )
        groups_info.append(dict(info, configs=len(idx), static=statics, n_iterations=gcfg.n_iterations))
        steps = (np.arange(gcfg.n_iterations) + 1) * gcfg.agent_steps_per_iteration
        n_seeds = len(plan.seeds)
        for j, ci in enumerate(idx):  # res is configuration-major: run j * n_seeds + si
            curves[ci] = (steps, res["curve"][j * n_seeds : (j + 1) * n_seeds])
            for si, seed in enumerate(plan.seeds):
                out = {k: v[j * n_seeds + si] for k, v in res.items()}
                rows[ci * n_seeds + si] = result_row(plan, ci, seed, out, ref, steps)
    wall = time.perf_counter() - t_start
    meta = {
        "scenario": args.scenario,
        "algo": args.algo,
        "algo_name": "PS-AIRL" if args.algo == "airl" else "PS-PPO",
        "metric": METRICS[args.scenario],
        "grid": plan.grid,
        "random": args.random,
        "n_configs": len(plan.configs),
        "n_seeds": len(plan.seeds),
        "seeds": plan.seeds,
        "budget": args.budget or run_budget(plan.cfgs[0]),
        "eval_modes": list(plan.eval_modes),
        "eval_episodes": args.eval_episodes,
        "demos": plan.demos,
        "demos_file": args.demos_file,
        "devices": [str(d) for d in devices],
        "references": [dict(r[0], agents=a, neighbours=k) for (a, k), r in refs.items()],
        "groups": groups_info,
        "wall_s": wall,
    }
    if jax.process_index() != 0:
        return {}
    best = write_outputs(args.out, plan, rows, meta, curves)
    log(
        f"[sweep] done in {wall:.1f} s; best: {describe(best['config'])} (normalised "
        f"{best[plan.eval_modes[0]]['normalised'][0]:.3f}); outputs in {args.out}"
    )
    if args.algo == "ppo":
        log("[sweep] note: best_config.json holds PS-PPO hyperparameters; `run --config` applies them to PS-AIRL")
    return best


def main(argv=None) -> int:
    """The command: 0 done, 2 bad input (one line on stderr, nothing compiled), 130 interrupted
    (Ctrl-C), 143 terminated (SIGTERM, handled as Ctrl-C is)."""
    with sigterm_as_interrupt():
        return _main(argv)


def _main(argv) -> int:
    with contextlib.ExitStack() as claim:
        return _claimed_main(argv, claim)


def _claimed_main(argv, claim: contextlib.ExitStack) -> int:
    from psairl_jax.cache import describe_holder, holder, try_claim

    try:
        args = build_parser().parse_args(argv)
        if args.distributed:  # before anything touches a backend
            import jax

            jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        compile_cache.use(not args.no_compile_cache)  # before the demonstrations file is read (its rebuild compiles)
        plan = plan_from_args(args)
        log = (lambda m: None) if args.no_progress else (lambda m: print(m, file=sys.stderr, flush=True))
        if not args.distributed or jax.process_index() == 0:
            # the output folder is claimed first: a second sweep started into it meanwhile stops here
            if not claim.enter_context(try_claim(args.out, f"the sweep into {os.path.abspath(args.out)}")):
                raise SweepError(f"output directory {args.out} is being written by {describe_holder(holder(args.out))}")
            if os.path.isdir(args.out) and args.force:
                shutil.rmtree(args.out)
            os.makedirs(args.out, exist_ok=True)
    except (SweepError, ValueError, OSError) as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        best = run_plan(plan, log)
    except KeyboardInterrupt as e:
        return interrupted(e, "no outputs were written")
    if best:
        print(dumps({"best": best["config"], "normalised": best[plan.eval_modes[0]]["normalised"][0], "out": args.out}))
    return 0
