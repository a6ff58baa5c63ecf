"""The sweep's results: rows per configuration x seed, the leaderboard (mean ± std over seeds,
best first), best_config.json for `python -m psairl_jax.run --config`, and the output files.

Output in --out, each written atomically: results.jsonl (one line per configuration x seed:
config, seed, score, normalised, curve), leaderboard.md, sweep.png (learning curves of the best
configurations), best_config.json and sweep.json (references, groups, timings).
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

from psairl_jax.engine.config import HPARAM_FIELDS
from psairl_jax.evaluate import normalised
from psairl_jax.io import atomic_write, jsonl, write_json
from psairl_jax.sweep.grid import STATIC_FIELDS, describe, run_budget
from psairl_jax.sweep.plan import Plan


def _mean_std(x) -> tuple[float, float]:
    """(mean, std) of the finite values of x [S]; (nan, nan) when there are none."""
    x = np.asarray(x, np.float64)
    ok = x[np.isfinite(x)]
    if not ok.size:
        return float("nan"), float("nan")
    return float(ok.mean()), float(ok.std())


def _nan(x) -> float:
    """A row's number back as float: None (not finite) -> nan."""
    return np.nan if x is None else float(x)


def _num(x):
    """x as a float for a row, None when it is not finite."""
    x = float(x)
    return x if math.isfinite(x) else None


def result_row(plan: Plan, config_id: int, seed: int, out: dict, ref: dict, steps: np.ndarray) -> dict:
    """The results.jsonl line of one run.

    out: train_group's outputs for this run (score_<mode> [], finite [], policy_norm [], curve [I]);
    ref: the swarm's references (scores normalised: random 0, expert 1); steps [I]: the agent-steps
    of the curve points. Non-finite numbers become None.
    """
    lo, hi = ref["random"]["mean"], ref["expert"]["mean"]
    row = {"config_id": config_id, "config": dict(plan.configs[config_id]), "seed": seed, "finite": bool(out["finite"])}
    for m in plan.eval_modes:
        s = float(out[f"score_{m}"])
        row[f"score_{m}"] = _num(s)
        row[f"normalised_{m}"] = _num(normalised(s, lo, hi)) if math.isfinite(s) else None
    row["score"] = row[f"score_{plan.eval_modes[0]}"]
    row["normalised"] = row[f"normalised_{plan.eval_modes[0]}"]
    row["eval"] = plan.eval_modes[0]
    row["policy_norm"] = float(out["policy_norm"])  # fingerprint of the final parameters
    row["curve_agent_steps"] = [int(x) for x in steps]
    row["curve"] = [_num(x) for x in out["curve"]]
    return row


def leaderboard_rows(rows: list[dict], configs: list[dict], modes: tuple) -> list[dict]:
    """Per configuration: mean ± std over seeds per evaluation mode, sorted by the first mode's normalised mean."""
    table = []
    for i, c in enumerate(configs):
        mine = [r for r in rows if r["config_id"] == i]
        entry = {"config_id": i, "config": c, "seeds": len(mine), "diverged": sum(not r["finite"] for r in mine)}
        for mode in modes:
            entry[mode] = {
                "score": _mean_std([_nan(r[f"score_{mode}"]) for r in mine]),
                "normalised": _mean_std([_nan(r[f"normalised_{mode}"]) for r in mine]),
            }
        table.append(entry)
    primary = modes[0]

    def rank(e):
        norm, score = e[primary]["normalised"][0], e[primary]["score"][0]
        return (
            -norm if math.isfinite(norm) else math.inf,
            -score if math.isfinite(score) else math.inf,
            e["config_id"],
        )

    table.sort(key=rank)
    return table


def leaderboard_markdown(table: list[dict], meta: dict) -> str:
    """leaderboard.md: the references, then one table row per configuration, best first."""
    modes = meta["eval_modes"]
    pm = lambda ms: "nan" if not math.isfinite(ms[0]) else f"{ms[0]:.3f} ± {ms[1]:.3f}"  # noqa: E731
    lines = [f"# Sweep: {meta['scenario']}, {meta['algo_name']}, {meta['metric'].replace('_', ' ')}", ""]
    for r in meta["references"]:
        lines.append(
            f"- N = {r['agents']}: random {r['random']['mean']:.3f}, expert {r['expert']['mean']:.3f} "
            f"({r['expert_source']})"
        )
    lines += [
        f"- {meta['n_configs']} configurations x {meta['n_seeds']} seeds, {meta['budget']} agent-steps per run; "
        f"mean ± std over seeds; normalised: random 0, expert 1; ranked by the {modes[0]} policy.",
        "",
    ]
    head = "| rank | configuration |"
    rule = "|---|---|"
    for m in modes:
        head += f" {m} normalised | {m} score |"
        rule += "---|---|"
    head += " seeds | diverged |"
    rule += "---|---|"
    lines += [head, rule]
    for rank, e in enumerate(table, 1):
        row = f"| {rank} | {describe(e['config'])} |"
        for m in modes:
            row += f" {pm(e[m]['normalised'])} | {pm(e[m]['score'])} |"
        row += f" {e['seeds']} | {e['diverged']} |"
        lines.append(row)
    return "\n".join(lines) + "\n"


def best_config_json(plan: Plan, best: dict) -> dict:
    """The best configuration in the format `python -m psairl_jax.run --config PATH` accepts."""
    args = plan.args
    c = best["config"]
    cfg = plan.cfgs[best["config_id"]]
    job = {
        "scenario": args.scenario,
        "agents": cfg.n_agents,
        "neighbours": cfg.n_neighbours,
        "demos": plan.demos,
        "seed": args.seed,
        "budget": run_budget(cfg),
        "eval_deterministic": plan.eval_modes[0] == "deterministic",
    }
    if args.demos_file:
        job["demos_file"] = os.path.abspath(args.demos_file)
    ps_airl = {k: float(getattr(cfg.hparams, k)) for k in HPARAM_FIELDS}
    ps_airl.update({k: v for k, v in c.items() if k not in ("agents", "neighbours") and k in STATIC_FIELDS})
    return {"job": job, "ps_airl": ps_airl}


def write_outputs(out: str, plan: Plan, rows: list[dict], meta: dict, curves: dict) -> dict:
    """results.jsonl, leaderboard.md, sweep.png, best_config.json and sweep.json (each written
    atomically; widths, tuples in memory, are written as JSON lists). curves: {config_id: (x [I],
    y [seeds, I])}. Returns the best leaderboard entry."""
    os.makedirs(out, exist_ok=True)
    atomic_write(os.path.join(out, "results.jsonl"), jsonl(rows))
    table = leaderboard_rows(rows, plan.configs, plan.eval_modes)
    atomic_write(os.path.join(out, "leaderboard.md"), leaderboard_markdown(table, meta))
    best = table[0]
    write_json(os.path.join(out, "best_config.json"), best_config_json(plan, best))
    meta = dict(
        meta,
        leaderboard=[
            {
                "config_id": e["config_id"],
                "config": e["config"],
                **{m: e[m] for m in plan.eval_modes},
            }
            for e in table
        ],
    )
    write_json(os.path.join(out, "sweep.json"), meta)
    try:
        from psairl_jax.plots import plot_learning_curves

        top = table[: plan.args.top]
        sel = {describe(e["config"]): curves[e["config_id"]] for e in top}
        hl = {}
        if len(meta["references"]) == 1:
            r = meta["references"][0]
            hl = {"expert": r["expert"]["mean"], "random": r["random"]["mean"]}
        plot_learning_curves(
            os.path.join(out, "sweep.png"),
            sel,
            xlabel="agent-steps",
            ylabel=f"{meta['metric'].replace('_', ' ')} (training)",
            hlines=hl,
            title=f"sweep: {meta['scenario']}, best {len(top)} of {len(table)}",
        )
    except ValueError as e:  # a plot problem should not lose the results
        print(f"warning: sweep.png not drawn ({e})", file=sys.stderr)
    return best
