"""The job's BC budget (issue 26 item 3): BC that costs what it needs.

    python experiments/screens/bc_budget_screen.py --out FILE [--agents 10,20] [--seeds 0,1,2] [--demos 100]

For each Vicsek N and seed, the job's demonstrations (`pipeline.collect_demos` of the rule expert
with the job's demonstration key, `--demos` episodes) are cloned by the job's BC stage
(`bc.clone_demos`, the censored likelihood, whole held-out episodes) under each candidate of
SETTINGS, and each clone is scored as the job scores it (`evaluate` with the job's evaluation key,
5 x 10 episodes, stochastic as the job's default), normalised by the rule expert and random actions scored the same
way. FILE (JSON) gets one row per (N, seed, candidate): wall time, checks run, samples seen, best
validation loss, score and normalised score. The candidates were chosen here; the rendezvous job
(another scenario and expert, `benchmarks/first_run.py`) checks the one shipped.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

from psairl_jax.bc import clone_demos
from psairl_jax.config import job_keys
from psairl_jax.defaults import default_airl_config
from psairl_jax.envs import make
from psairl_jax.evaluate import evaluate, expert_act, random_act
from psairl_jax.io import write_json
from psairl_jax.pipeline import collect_demos
from psairl_jax.train import Trainer

# the job's settings before this screen (60 epochs, patience 5 epochs) and the budgeted ones
SETTINGS = {
    "epochs": {"batch_size": 1024, "max_epochs": 60, "patience": 5},
    "budget_4M": {
        "batch_size": 1024,
        "max_epochs": 60,
        "patience": 5,
        "max_samples": 4_000_000,
        "check_every": 131_072,
        "min_delta": 1e-3,
    },
    "budget_2M": {
        "batch_size": 1024,
        "max_epochs": 60,
        "patience": 3,
        "max_samples": 2_000_000,
        "check_every": 131_072,
        "min_delta": 2e-3,
    },
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--agents", default="10,20")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--settings", default=",".join(SETTINGS))
    args = p.parse_args(argv)
    rows = []
    for n in (int(x) for x in args.agents.split(",")):
        env, params = make("vicsek", n_agents=n, n_neighbours=10)
        cfg = default_airl_config("vicsek", n)
        for seed in (int(x) for x in args.seeds.split(",")):
            keys = job_keys(seed)
            refs = {
                k: evaluate(env, params, a, keys.eval, 5, 10)["mean"]
                for k, a in (("random", random_act(env, params)), ("expert", expert_act(env, params)))
            }
            demos = collect_demos(
                env,
                params,
                expert_act(env, params),
                keys.demos,
                args.demos,
                seed=seed,
                score=refs["expert"],
                source="rule",
            )
            for name in args.settings.split(","):
                t0 = time.perf_counter()
                bc_params, info = clone_demos(
                    keys.bc,
                    demos,
                    params,
                    hidden=cfg.ppo.hidden,
                    settings=SETTINGS[name],
                    likelihood=cfg.action_likelihood,
                )
                jax.block_until_ready(bc_params)
                wall = time.perf_counter() - t0
                act = Trainer(cfg.with_fields(normalize_obs=False)).act_fn({"policy": bc_params}, None, False)
                score = evaluate(env, params, act, keys.eval, 5, 10)["mean"]
                norm = (score - refs["random"]) / (refs["expert"] - refs["random"])
                row = dict(
                    agents=n,
                    seed=seed,
                    setting=name,
                    settings=SETTINGS[name],
                    wall_s=wall,
                    **info,
                    score=score,
                    normalised=norm,
                    **refs,
                )
                rows.append(row)
                print(
                    f"N={n} seed={seed} {name:10s} {wall:6.1f} s  checks {info['epochs_run']:3d}  "
                    f"val {info['best_val_loss']:.4f}  normalised {norm:.3f}",
                    flush=True,
                )
                write_json(
                    args.out, {"date": time.strftime("%Y-%m-%d", time.gmtime()), "rows": rows, "demos": args.demos}
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
