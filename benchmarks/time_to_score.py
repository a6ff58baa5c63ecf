"""Wall time for PS-AIRL to reach a normalised score on Vicsek (compile included).

    python benchmarks/time_to_score.py [--quick] [--json PATH] [--agents 10] [--demos 100] [--target 0.9]
                                       [--set FIELD=VALUE ...]

--quick is a smoke run in seconds that writes the same record (not a measurement): 5 demonstrations,
1 env x 16 steps, a 20-step BC warm start, 2 chunks, 2 evaluation episodes.

--compile-cache DIR compiles through the persistent XLA compilation cache in DIR, as `run` does by
default (without it nothing is cached, and every program is compiled): the record says whether DIR
was empty before (a cold cache: everything compiled and written) or not (warm: read back). Run it
twice on a fresh DIR for the time a user's second run takes.

--set overrides a TrainConfig or HParams field of the PS-AIRL config (e.g. --set disc_steps=4), to
measure how a setting changes the time to the target.

Trains with the pipeline's default PS-AIRL config in chunks; after each chunk the current policy is
scored (stochastic, 10 episodes, same key every time) and the clock is paused while scoring, so the
reported time is training + compilation only. Records: benchmark, scenario, n_agents, demos, target,
reached, train_wall_s (compile included) to the first chunk at or above the target, compile_s,
agent_steps, normalised curve. The run goes on to the end of its budget after reaching the target
(`--stop-at-target` stops there), so that `min_after_reached` (the lowest score of the chunks after
the first one at the target) and `final_normalised` say whether the score held: a warm-started
policy that reaches the target and then falls away has not learned the task.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
from bench_io import write_json


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a smoke run in seconds (same record, not a measurement)")
    p.add_argument("--json", default=None)
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--target", type=float, default=0.9)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stop-at-target", action="store_true", help="stop at the first chunk at the target")
    p.add_argument("--compile-cache", metavar="DIR", default=None, help="compile through the XLA cache in DIR")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a TrainConfig / HParams field (JSON value), repeatable",
    )
    args = p.parse_args(argv)
    from psairl_jax.cli import UsageError, field_overrides

    try:
        overrides = field_overrides(args.set)
    except UsageError as e:
        p.error(str(e))

    cache_state = None
    if args.compile_cache:
        from psairl_jax import compile_cache

        cache_state = "warm" if os.path.isdir(args.compile_cache) and os.listdir(args.compile_cache) else "cold"
        if compile_cache.enable(args.compile_cache) is None:
            p.error(f"--compile-cache {args.compile_cache} is not writable")

    from psairl_jax.config import apply_overrides, default_airl_config, with_budget
    from psairl_jax.evaluate import evaluate, expert_act, normalised, random_act
    from psairl_jax.pipeline import collect_demos
    from psairl_jax.train import Trainer, expert_from_demos

    demos_n = 5 if args.quick else args.demos
    chunk = 5
    cfg = default_airl_config("vicsek", args.agents)
    budget = cfg.n_iterations * cfg.agent_steps_per_iteration  # the default budget (its lr schedule too)
    cfg = apply_overrides(cfg, overrides)
    if args.quick:
        cfg = cfg.with_fields(n_envs=1, n_steps=16, bc_warm_start=20)
        budget = 2 * chunk * cfg.agent_steps_per_iteration
    cfg = with_budget(cfg, budget)
    trainer = Trainer(cfg)
    env, params = trainer.env, trainer.env_params
    key = jax.random.key(args.seed)
    k_demo, k_train, k_eval = jax.random.split(key, 3)
    n_eval = 2 if args.quick else 10
    score = lambda act: evaluate(env, params, act, k_eval, 1, n_eval)["mean"]  # noqa: E731
    expert_score, random_score = score(expert_act(env, params)), score(random_act(env, params))
    demos = collect_demos(
        env, params, expert_act(env, params), k_demo, demos_n, seed=args.seed, score=expert_score, source="rule"
    )
    expert = expert_from_demos(demos, params)

    t0 = time.perf_counter()
    runner = jax.jit(trainer.init)(k_train, cfg.hparams, expert)
    run = jax.jit(trainer.run, static_argnums=3).lower(runner, cfg.hparams, expert, chunk).compile()
    compile_s = time.perf_counter() - t0
    train_s = compile_s
    curve, reached_s, reached_steps = [], None, None
    while int(runner.iteration) < cfg.n_iterations:
        t = time.perf_counter()
        runner, _ = run(runner, cfg.hparams, expert)
        jax.block_until_ready(runner.params)
        train_s += time.perf_counter() - t
        steps = int(runner.iteration) * cfg.agent_steps_per_iteration
        norm = normalised(score(trainer.act_fn(runner.params, runner.norm)), random_score, expert_score)
        curve.append({"agent_steps": steps, "train_wall_s": round(train_s, 3), "normalised": round(norm, 4)})
        print(f"{steps:>9} agent-steps  {train_s:6.1f} s  normalised {norm:.3f}", flush=True)
        if norm >= args.target and reached_s is None:
            reached_s, reached_steps = train_s, steps
            if args.stop_at_target:
                break
    after = [c["normalised"] for c in curve if reached_steps is not None and c["agent_steps"] > reached_steps]
    record = {
        "benchmark": "time_to_score",
        "scenario": "vicsek",
        "n_agents": args.agents,
        "demos": demos_n,
        "target": args.target,
        "reached": reached_s is not None,
        "train_wall_s": reached_s,
        "agent_steps": reached_steps,
        "compile_s": compile_s,
        "min_after_reached": min(after) if after else None,
        "final_normalised": curve[-1]["normalised"],
        "expert_score": expert_score,
        "random_score": random_score,
        "overrides": overrides,
        "compile_cache": cache_state,
        "curve": curve,
        "quick": args.quick,
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "load_average": os.getloadavg()[0],
    }
    print(json.dumps({k: v for k, v in record.items() if k != "curve"}, indent=2))
    if args.json:
        write_json(args.json, [record], indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
