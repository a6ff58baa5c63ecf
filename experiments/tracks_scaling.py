"""Known-rule recovery and a data-scaling curve (issue 24): synthetic schools from two interaction models
at three recording lengths and two group sizes, the tracks job on each, and the generating rule itself.

    python experiments/tracks_scaling.py --out experiments/results/tracks/scaling          # the full grid
    python experiments/tracks_scaling.py --out /tmp/scaling --quick                         # tiny, a minute or two
    python experiments/tracks_scaling.py --out DIR --report                                 # tables from finished cells

Cells: every model (tracks.synthetic.MODELS: "zonal", "fov") x --animals (30, 80) x --frames (600, 6,000,
60,000), about 5 % of the detections knocked out (--missing). Each cell DIR/<model>_n<animals>_f<frames>/
holds school.npy (school seed 0), the tracks job's files (`python -m psairl_jax.run --scenario tracks`
with the given --seeds and --algos, through tracks_pipeline.run_tracks; PS-AIRL, BC, the fitted Vicsek
rule and random actions) and reference.json: the generating rule run from the same held-out start
frames (tracks.synthetic.model_rollout, with its noise; one rollout set per seed), scored like the
methods (each statistic's Wasserstein-1 distance to the held-out data over random's in the same seed),
and its noise-free turning side (model_turns) on the job's pairs: the noise floor of every metric.
A cell whose results.json and reference.json exist is skipped, so a killed run continues where it
stopped (the job itself resumes PS-AIRL from its checkpoints). Then DIR/scaling.json (one row per
cell and method, and the learned reward's zone radii against the model's true ones), DIR/scaling.md
and DIR/scaling.png (mean normalised distance and turning-side accuracy at 1 s against the recording
length, one line per method, one column per model and group size).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

METHODS = ("ps_airl", "bc", "vicsek", "random", "reference")
LABELS = {
    "ps_airl": "PS-AIRL",
    "bc": "BC",
    "vicsek": "Vicsek (fitted)",
    "random": "Random",
    "reference": "generating rule",
}
FULL = {"models": "zonal,fov", "animals": "30,80", "frames": "600,6000,60000"}
QUICK = {"models": "zonal,fov", "animals": "5", "frames": "150,300"}
SIDE_HORIZON = "1"  # the turning-side horizon plotted, seconds (Heras et al. 2019)


def _ints(text: str) -> list[int] | None:
    """A comma-separated list of positive integers, or None."""
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        return None
    return out if out and min(out) >= 1 else None


def cell_name(model: str, animals: int, frames: int) -> str:
    return f"{model}_n{animals}_f{frames}"


def job_settings(args):
    """(JobConfig, TracksOptions) of every cell: the tracks job's defaults, tiny ones with --quick."""
    from psairl_jax.config import JobConfig
    from psairl_jax.tracks.options import TracksOptions

    algos = tuple(a for a in args.algos.split(",") if a)
    if args.quick:
        over = (("disc_batch", 256), ("disc_steps", 2), ("n_envs", 2), ("n_epochs", 1), ("n_steps", 10))
        job = JobConfig(scenario="tracks", algos=algos, budget=1, eval_seeds=1, eval_episodes=3, airl_overrides=over)
        options = TracksOptions(
            seeds=args.seeds,
            episode_steps=10,
            turn_pairs=60,
            vicsek_radius_factors=(1.0,),
            vicsek_noises=(0.5,),
            vicsek_align_rates=(1.0,),
            vicsek_wall_factors=(1.0,),
            vicsek_fit_episodes=2,
        )
    else:
        job, options = JobConfig(scenario="tracks", algos=algos), TracksOptions(seeds=args.seeds)
    return job, options


def reference_scores(school_path: str, model: str, results: dict, job, options) -> dict:
    """The generating rule as a method: per seed, its mean normalised distance (its rollouts from
    held-out start frames, each statistic's W1 over the job's random W1 of that seed), and its
    noise-free turning side at the job's horizons (side_scores on the job's pairs)."""
    from psairl_jax import swarm_stats
    from psairl_jax.tracks.data import prepare_tracks, track_positions
    from psairl_jax.tracks.stats import pooled_statistics
    from psairl_jax.tracks.synthetic import MODELS, model_rollout, model_turns
    from psairl_jax.tracks.turning import side_scores, turning_pairs

    m = MODELS[model]
    data = prepare_tracks(school_path, options)
    dt = data.clean.dt
    real = pooled_statistics([track_positions(data.test)], dt)
    n_eval = job.eval_seeds * job.eval_episodes
    steps = options.eval_steps or options.episode_steps
    per_seed = []
    for r in results["per_seed"]:
        rng = np.random.default_rng(r["seed"])
        idx = rng.integers(0, data.test_starts.shape[0], n_eval)
        sims = pooled_statistics(list(model_rollout(m, data.test_starts[idx], steps, dt, r["seed"])), dt)
        rand = r["distances"]["random"]
        norm = {
            k: swarm_stats.wasserstein_1d(sims[k], real[k]) / rand[k]
            for k in rand
            if sims[k].size and real[k].size and rand[k] > 0
        }
        per_seed.append({"seed": r["seed"], "normalised_distances": norm, "mean": float(np.mean(list(norm.values())))})
    replay = np.array(data.test.frames, np.float64)
    replay[..., :2] = np.where(data.test.present[..., None], replay[..., :2], 1e6)  # absent: out of reach
    side = {}
    for h in results["turning_side"].get("by_horizon") or {f"{results['turning_side']['horizon_s']:g}": None}:
        pairs = turning_pairs(data.test, dt, float(h), options.turn_pairs)
        side[h] = side_scores(model_turns(m, replay, pairs.frames, pairs.horizon, dt), pairs)
    means = [p["mean"] for p in per_seed]
    return {
        "model": model,
        "per_seed": per_seed,
        "mean_normalised_distance": float(np.mean(means)),
        "mean_normalised_distance_std": float(np.std(means, ddof=1)) if len(means) > 1 else None,
        "turning_side": side,
    }


def run_cell(out: str, model: str, animals: int, frames: int, args, log=print) -> bool:
    """Generate, run and score one cell unless it is finished; True when it ran."""
    from psairl_jax.io import write_json
    from psairl_jax.tracks.synthetic import synthetic_school
    from psairl_jax.tracks_pipeline import run_tracks

    d = os.path.join(out, cell_name(model, animals, frames))
    res_path, ref_path = os.path.join(d, "results.json"), os.path.join(d, "reference.json")
    if os.path.exists(res_path) and os.path.exists(ref_path):
        log(f"[scaling] {cell_name(model, animals, frames)}: finished, skipped")
        return False
    os.makedirs(d, exist_ok=True)
    school = os.path.join(d, "school.npy")
    if not os.path.exists(school):
        np.save(school, synthetic_school(animals, frames, seed=0, missing=args.missing, model=model), allow_pickle=True)
    job, options = job_settings(args)
    t = time.perf_counter()
    if not os.path.exists(res_path):
        log(f"[scaling] {cell_name(model, animals, frames)}: the tracks job")
        run_tracks(school, d, job, resume=True, progress=args.progress, log=log, options=options)
    with open(res_path, encoding="utf-8") as f:
        results = json.load(f)
    write_json(ref_path, reference_scores(school, model, results, job, options))
    log(f"[scaling] {cell_name(model, animals, frames)}: done in {time.perf_counter() - t:.0f} s")
    return True


def collect(out: str) -> list[dict]:
    """One row per finished cell and method: distance and turning side (mean, std over seeds)."""
    rows = []
    for name in sorted(os.listdir(out)) if os.path.isdir(out) else []:
        d = os.path.join(out, name)
        try:
            with open(os.path.join(d, "results.json"), encoding="utf-8") as f:
                res = json.load(f)
            with open(os.path.join(d, "reference.json"), encoding="utf-8") as f:
                ref = json.load(f)
        except (OSError, ValueError):
            continue
        model, n, fr = name.rsplit("_", 2)
        base = {"cell": name, "model": model, "animals": int(n[1:]), "frames": int(fr[1:]), "seeds": res["seeds"]}
        by_h = res["turning_side"].get("by_horizon", {})
        for m in METHODS:
            if m == "reference":
                dist, sd = ref["mean_normalised_distance"], ref["mean_normalised_distance_std"]
                side = {
                    h: {"accuracy": s["accuracy"], "accuracy_std": None, "auc": s["auc"]}
                    for h, s in ref["turning_side"].items()
                }
            elif m in res["mean_normalised_distance"]:
                dist, sd = res["mean_normalised_distance"][m], res["mean_normalised_distance_std"][m]
                side = {
                    h: {
                        "accuracy": r["accuracy"].get(m),
                        "accuracy_std": r["accuracy_std"].get(m),
                        "auc": r["auc"].get(m),
                    }
                    for h, r in by_h.items()
                }
            else:
                continue
            if m == "random":
                side = {h: {"accuracy": 0.5, "accuracy_std": None, "auc": 0.5} for h in by_h}
            majority = {h: r["majority"] for h, r in by_h.items()}
            rows.append(
                {**base, "method": m, "distance": dist, "distance_std": sd, "turning_side": side, "majority": majority}
            )
    return rows


def true_radii(model: str) -> dict:
    """The generating model's zone radii (body lengths): repulsion, attraction and, if it aligns, alignment."""
    from psairl_jax.tracks.synthetic import MODELS

    m = MODELS[model]
    out = {"repulsion": m.repulsion, "attraction": m.attraction}
    return {**out, "alignment": m.alignment} if m.alignment > 0 else out


def collect_zones(out: str) -> list[dict]:
    """Per finished cell with a learned reward: its zone radii against the generating model's
    (tracks.zones.compare_radii on results.json's reward_zones)."""
    from psairl_jax.tracks.zones import compare_radii

    rows = []
    for name in sorted(os.listdir(out)) if os.path.isdir(out) else []:
        try:
            with open(os.path.join(out, name, "results.json"), encoding="utf-8") as f:
                zones = json.load(f).get("reward_zones")
        except (OSError, ValueError):
            continue
        if zones:
            model, n, fr = name.rsplit("_", 2)
            rows.append(
                {
                    "cell": name,
                    "model": model,
                    "animals": int(n[1:]),
                    "frames": int(fr[1:]),
                    "radii": compare_radii(zones, true_radii(model)),
                }
            )
    return rows


def zones_markdown(rows: list[dict]) -> str:
    """The learned reward's zone radii against the true ones (body lengths; relative error)."""
    if not rows:
        return ""
    out = [
        "**The learned reward's zones** (PS-AIRL, first seed; radius where its preference changes sign, "
        "body lengths, against the generating model's; relative error in brackets)",
        "",
        "| model | animals | frames | repulsion | attraction | alignment |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = []
        for k in ("repulsion", "attraction", "alignment"):
            c = r["radii"].get(k)
            if c is None:
                cells.append("(no such zone)")
            elif c["learned"] is None:
                cells.append(f"none found (true {c['true']:g})")
            else:
                cells.append(f"{c['learned']:.3g} (true {c['true']:g}; {c['relative_error']:.0%})")
        out.append(f"| {r['model']} | {r['animals']} | {r['frames']:,} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _pm(m, s) -> str:
    return "n/a" if m is None else f"{m:.3f}" + ("" if s is None else f" ± {s:.3f}")


def markdown(rows: list[dict]) -> str:
    """One table per model and group size: per recording length and method, the distance and the
    turning side at each horizon (accuracy, AUC), the majority side beside it."""
    out = []
    for key in sorted({(r["model"], r["animals"]) for r in rows}):
        part = [r for r in rows if (r["model"], r["animals"]) == key]
        hs = sorted({h for r in part for h in r["majority"]}, key=float)
        out += [
            f"**{key[0]} model, {key[1]} animals** (mean normalised distance: random = 1, lower is better; "
            "turning side: accuracy, AUC in brackets; mean ± std over seeds)",
            "",
            "| frames | method | distance | " + " | ".join(f"turning side {h} s" for h in hs) + " |",
            "|---" * (3 + len(hs)) + "|",
        ]
        for r in sorted(part, key=lambda r: (r["frames"], METHODS.index(r["method"]))):
            cells = []
            for h in hs:
                s = r["turning_side"].get(h)
                auc = "" if s is None or s["auc"] is None else f" ({s['auc']:.3f})"
                cells.append("n/a" if s is None else _pm(s["accuracy"], s["accuracy_std"]) + auc)
            out.append(
                f"| {r['frames']:,} | {LABELS[r['method']]} | {_pm(r['distance'], r['distance_std'])} | "
                + " | ".join(cells)
                + " |"
            )
            if r["method"] == "reference":  # the last row of a length: the majority side beside it
                maj = [r["majority"].get(h) for h in hs]
                out.append(
                    f"| {r['frames']:,} | majority side | | "
                    + " | ".join("n/a" if v is None else f"{v:.3f}" for v in maj)
                    + " |"
                )
        out.append("")
    return "\n".join(out)


def plot(rows: list[dict], path: str) -> None:
    """scaling.png: distance (top) and turning side at SIDE_HORIZON s (bottom) against frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({(r["model"], r["animals"]) for r in rows})
    fig, axes = plt.subplots(2, max(1, len(keys)), figsize=(4.2 * max(1, len(keys)), 7), squeeze=False)
    for j, key in enumerate(keys):
        part = [r for r in rows if (r["model"], r["animals"]) == key]
        for i, what in enumerate(("distance", "side")):
            ax = axes[i, j]
            for m in METHODS:
                pts = sorted((r["frames"], r) for r in part if r["method"] == m)
                if not pts:
                    continue
                x = [p[0] for p in pts]
                if what == "distance":
                    y = [p[1]["distance"] for p in pts]
                    e = [p[1]["distance_std"] or 0.0 for p in pts]
                else:
                    s = [p[1]["turning_side"].get(SIDE_HORIZON) or {} for p in pts]
                    y = [q.get("accuracy", np.nan) if q.get("accuracy") is not None else np.nan for q in s]
                    e = [q.get("accuracy_std") or 0.0 for q in s]
                ls = "--" if m in ("random", "reference") else "-"
                ax.errorbar(x, y, yerr=e, marker="o", ls=ls, capsize=3, label=LABELS[m])
            if what == "side":
                maj = sorted((r["frames"], r["majority"].get(SIDE_HORIZON)) for r in part if r["method"] == "random")
                if maj:
                    ax.plot([p[0] for p in maj], [p[1] for p in maj], color="0.5", ls=":", label="majority side")
            ax.set_xscale("log")
            ax.set_xlabel("recording length (frames)")
            ax.set_ylabel("mean normalised distance" if what == "distance" else f"turning side at {SIDE_HORIZON} s")
            ax.set_title(f"{key[0]} model, {key[1]} animals")
            if i == 0 and j == 0:
                ax.legend(fontsize=8)
            if what == "side" and j == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(out: str) -> list[dict]:
    from psairl_jax.io import atomic_write, write_json

    rows, zones = collect(out), collect_zones(out)
    write_json(os.path.join(out, "scaling.json"), {"rows": rows, "reward_zones": zones})
    atomic_write(os.path.join(out, "scaling.md"), markdown(rows) + "\n" + zones_markdown(zones))
    if rows:
        plot(rows, os.path.join(out, "scaling.png"))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="directory of the cells and the tables")
    ap.add_argument("--quick", action="store_true", help="tiny sizes and budgets (a check, not a result)")
    ap.add_argument("--report", action="store_true", help="only write the tables and the figure from finished cells")
    ap.add_argument("--models", default=None, help=f"comma-separated (default {FULL['models']})")
    ap.add_argument("--animals", default=None, help=f"comma-separated group sizes (default {FULL['animals']})")
    ap.add_argument("--frames", default=None, help=f"comma-separated recording lengths (default {FULL['frames']})")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--algos", default="ps-airl,bc", help="learners of the tracks job (Vicsek and random always run)")
    ap.add_argument("--missing", type=float, default=0.05, help="fraction of the detections knocked out")
    ap.add_argument("--progress", action="store_true", help="the tracks job's progress bars")
    args = ap.parse_args(argv)
    from psairl_jax.tracks.synthetic import MODELS

    grid = QUICK if args.quick else FULL
    models = [m for m in (args.models or grid["models"]).split(",") if m]
    if not models or any(m not in MODELS for m in models):
        print(f"error: --models must list some of {', '.join(MODELS)}, got {args.models!r}", file=sys.stderr)
        return 2
    if not 1 <= args.seeds <= 100 or not 0.0 <= args.missing < 1.0:
        print("error: need --seeds in 1..100 and --missing in [0, 1)", file=sys.stderr)
        return 2
    if not set(a for a in args.algos.split(",") if a) <= {"ps-airl", "bc"}:
        print(f"error: --algos must list some of ps-airl, bc, got {args.algos!r}", file=sys.stderr)
        return 2
    animals, frames = _ints(args.animals or grid["animals"]), _ints(args.frames or grid["frames"])
    for flag, v in (("--animals", animals), ("--frames", frames)):
        if v is None:
            print(f"error: {flag} must be a comma-separated list of positive integers", file=sys.stderr)
            return 2
    os.makedirs(args.out, exist_ok=True)
    if not args.report:
        for model in models:
            for n in animals:
                for fr in frames:
                    run_cell(args.out, model, n, fr, args)
    rows = report(args.out)
    print(f"[scaling] {len(rows)} rows in {os.path.join(args.out, 'scaling.json')}, scaling.md, scaling.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
