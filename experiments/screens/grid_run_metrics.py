"""One PS-AIRL run of the paper grid, re-trained alone, with its per-iteration diagnostics.

    python experiments/screens/grid_run_metrics.py --agents 5 --demos 150 --seed 1 --out FILE [--set FIELD=VALUE ...]

Re-trains the Vicsek PS-AIRL run that `paper_tables.py --profile pipeline` trains for (N, M, seed):
the same demonstrations, training key and configuration, on one XLA thread as the batching
engine's workers run it (so it reproduces the grid's run up to float reduction order), then scores
it with the grid's evaluation key. FILE (JSON) gets the score, normalised by the grid's expert and
random references, and one row per iteration: training return, approximate KL, policy entropy,
discriminator accuracy on expert and policy samples, mean AIRL reward and log pi. It is how a
failed cell of the grid is looked into (docs/results.md, "A collapse at N = 5").
"""

from __future__ import annotations

import os
import sys

os.environ["XLA_FLAGS"] = (
    f"{os.environ.get('XLA_FLAGS', '')} --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # experiments/

import common  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402
from paper_tables import eval_keys  # noqa: E402

from psairl_jax.cli import Parser, UsageError, field_overrides  # noqa: E402
from psairl_jax.config import with_overrides  # noqa: E402
from psairl_jax.evaluate import random_act  # noqa: E402
from psairl_jax.io import write_json  # noqa: E402
from psairl_jax.loop import train_run  # noqa: E402
from psairl_jax.train import Trainer  # noqa: E402

GRID_SEEDS = 5  # paper_tables.py's default --seeds: its evaluation keys are split for that many
DIAGNOSTICS = (
    "mean_return",
    "approx_kl",
    "entropy",
    "disc_expert_accuracy",
    "disc_policy_accuracy",
    "airl_reward",
    "policy_log_pi",
    "policy_updates",
)


def parse(argv=None):
    p = Parser(prog="python experiments/screens/grid_run_metrics.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=5)
    p.add_argument("--demos", type=int, default=150)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a PS-AIRL TrainConfig / HParams field (as paper_tables.py --set)",
    )
    a = p.parse_args(argv)
    for name, v, low in (("agents", a.agents, 2), ("demos", a.demos, 1), ("seed", a.seed, 0)):
        if v < low:
            raise UsageError(f"--{name} must be at least {low}, got {v}")
    if a.seed >= GRID_SEEDS:
        raise UsageError(
            f"--seed must be below {GRID_SEEDS} (the grid's evaluation keys are for its {GRID_SEEDS} "
            f"seeds), got {a.seed}"
        )
    a.overrides = field_overrides(a.set)
    return a


def grid_config(n: int, overrides: dict):
    """paper_tables.run_group's config: the shipped one, overrides applied at the same budget."""
    return with_overrides(common.airl_config("vicsek", n, None, "pipeline"), overrides)


def main(argv=None) -> int:
    try:
        a = parse(argv)
        cfg = grid_config(a.agents, a.overrides)
    except ValueError as e:  # UsageError is one
        print(f"grid_run_metrics: {e}", file=sys.stderr)
        return 2
    trainer = Trainer(cfg)
    env, ep = trainer.env, trainer.env_params
    act, source = common.expert_for("vicsek", a.agents, None, None, env, ep)
    k_eval = eval_keys(GRID_SEEDS)
    refs = {
        name: float(np.mean(common.score_fn(env, ep, f, k_eval, 10)))
        for name, f in (("expert", act), ("random", random_act(env, ep)))
    }
    demos = common.demos_for(env, ep, act, max(150, a.demos), expert_score=refs["expert"], source=source)
    expert = common.prefix_expert(demos, ep).with_rows(common.rows_of(a.demos, demos.n_steps, a.agents))
    runner, metrics, _, timings = train_run(trainer, common.train_key(a.seed), None, expert)
    one = jax.tree.map(lambda x: x[None], runner)
    score = float(np.mean(common.score_runners(trainer, one, k_eval[a.seed : a.seed + 1], 10)))
    rows = [
        {"iteration": i + 1, **{k: float(metrics[k][i]) for k in DIAGNOSTICS if k in metrics}}
        for i in range(len(metrics["mean_return"]))
    ]
    normalised = common.normalised(score, refs["random"], refs["expert"])
    write_json(
        a.out,
        {
            "agents": a.agents,
            "demos": a.demos,
            "seed": a.seed,
            "overrides": a.overrides,
            "policy_freeze": cfg.airl.policy_freeze,
            "score": score,
            "normalised": normalised,
            "references": refs,
            "train_wall_s": timings["compile_s"] + timings["run_s"],
            "iterations": rows,
        },
    )
    kl = max(r["approx_kl"] for r in rows)
    print(
        f"vicsek N={a.agents} M={a.demos} seed {a.seed}: score {score:.2f} (normalised {normalised:.3f}); "
        f"largest approximate KL {kl:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
