"""PS-AIRL on Vicsek over several seeds, the shipped defaults with optional overrides: the score of
the BC warm start, the final score, and the dip of the training rollouts' order parameter after the
freeze (what `policy_warmup` and `target_kl` are meant to remove).

    python experiments/screens/policy_step_screen.py --agents 10 --seeds 0,1,2,3,4 --out FILE.jsonl
        [--set FIELD=VALUE ...]

Per seed: 100 demonstration episodes of the rule expert (key split of the seed as in
benchmarks/time_to_score.py), one PS-AIRL training with the shipped budget, the policy scored
stochastically on 10 episodes (random 0, expert 1). One JSON line per seed is appended to --out:
n, seed, overrides, warm (the warm-started policy before any PPO update), final,
min_order_after_freeze and order_last10 (mean order parameter of the training rollouts), wall_s.
"""

from __future__ import annotations

import json
import sys
import time

import jax
import numpy as np

from psairl_jax.cli import Parser, UsageError, field_overrides
from psairl_jax.config import apply_overrides, default_airl_config, with_budget
from psairl_jax.evaluate import evaluate, expert_act, normalised, random_act
from psairl_jax.pipeline import collect_demos
from psairl_jax.train import Trainer, expert_from_demos


def parse(argv=None):
    p = Parser(prog="python experiments/screens/policy_step_screen.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = p.parse_args(argv)
    try:
        args.seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        raise UsageError(f"--seeds takes integers separated by commas, got {args.seeds!r}") from None
    args.overrides = field_overrides(args.set)
    return args


def main(argv=None) -> int:
    try:
        args = parse(argv)
        if args.agents < 2:
            raise UsageError(f"--agents must be at least 2, got {args.agents}")
        cfg = default_airl_config("vicsek", args.agents)
        budget = cfg.n_iterations * cfg.agent_steps_per_iteration  # the shipped budget and lr schedule
        cfg = with_budget(apply_overrides(cfg, args.overrides), budget)
        trainer = Trainer(cfg)
    except ValueError as e:  # UsageError is one
        print(f"policy_step_screen: {e}", file=sys.stderr)
        return 2
    env, params = trainer.env, trainer.env_params
    init, train = jax.jit(trainer.init), jax.jit(trainer.train)
    for seed in args.seeds:
        t0 = time.perf_counter()
        k_demo, k_train, k_eval = jax.random.split(jax.random.key(seed), 3)
        score = lambda act, k=k_eval: evaluate(env, params, act, k, 1, 10)["mean"]  # noqa: E731
        hi, lo = score(expert_act(env, params)), score(random_act(env, params))
        demos = collect_demos(env, params, expert_act(env, params), k_demo, 100, seed=seed, score=hi, source="rule")
        expert = expert_from_demos(demos, params)
        r0 = init(k_train, cfg.hparams, expert)
        warm = normalised(score(trainer.act_fn(r0.params, r0.norm)), lo, hi)
        r, m = train(k_train, cfg.hparams, expert)
        final = normalised(score(trainer.act_fn(r.params, r.norm)), lo, hi)
        order = np.asarray(m["true_reward"])
        rec = {
            "n": args.agents,
            "seed": seed,
            "overrides": args.overrides,
            "warm": round(warm, 4),
            "final": round(final, 4),
            "min_order_after_freeze": float(order[cfg.airl.policy_freeze :].min()),
            "order_last10": float(order[-10:].mean()),
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        print(json.dumps(rec), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
