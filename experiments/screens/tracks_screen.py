"""Short screens of PS-AIRL settings for the tracks job (issue 13): each setting is run through
run_tracks (plots off) on a shipped recording with a few seeds, and one JSON line per (setting,
recording) is appended to the output file: every seed's mean normalised distance and turning-side
accuracy per method, and PS-AIRL's last-iteration discriminator accuracies and policy entropy.

    python experiments/screens/tracks_screen.py --recording fish8 --seeds 2 \
        --out experiments/results/tracks/screen.jsonl --setting base '{}' --setting gp10 '{"grad_penalty": 10}'
    python experiments/screens/tracks_screen.py --summary experiments/results/tracks/screen.jsonl   # the table

Settings are PS-AIRL overrides (TrainConfig / HParams fields) applied on top of the tracks job's
own defaults (tracks_pipeline.TRACKS_AIRL_DEFAULTS); a setting may reset one of them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

RECORDINGS = {"fish8": ("test_trajectories_idtrackerai.npy", None), "fish15": ("trajectories_with_points.npy", None)}


def data_path(name: str) -> str:
    import trajectorytools

    return os.path.join(os.path.dirname(trajectorytools.__file__), "data", RECORDINGS[name][0])


def last_metrics(path: str) -> dict:
    with open(path, encoding="utf-8") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    last = rows[-1]
    return {k: last[k] for k in ("disc_expert_accuracy", "disc_policy_accuracy", "entropy", "iteration")}


def summary(path: str) -> str:
    """A markdown table of a screen file: per (recording, setting), each method's mean normalised
    distance and turning-side accuracy averaged over the seeds, and the seeds."""
    with open(path, encoding="utf-8") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    out = [
        "| recording | setting | seeds | PS-AIRL distance (per seed) | BC | Vicsek | PS-AIRL turning side | BC |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ps = [e["mean_normalised_distance"]["ps_airl"] for e in r["per_seed"]]
        get = lambda m, k="mean_normalised_distance", r=r: sum(e[k][m] for e in r["per_seed"]) / len(r["per_seed"])  # noqa: E731
        out.append(
            f"| {r['recording']} | {r['setting']} `{json.dumps(r['overrides'])}` | {len(ps)} | "
            f"{sum(ps) / len(ps):.3f} ({', '.join(f'{x:.3f}' for x in ps)}) | {get('bc'):.3f} | "
            f"{get('vicsek'):.3f} | {get('ps_airl', 'turning_side_accuracy'):.3f} | "
            f"{get('bc', 'turning_side_accuracy'):.3f} |"
        )
    return "\n".join(out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    if argv is None and len(sys.argv) == 3 and sys.argv[1] == "--summary":
        print(summary(sys.argv[2]))
        return
    ap.add_argument("--recording", choices=sorted(RECORDINGS), required=True)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--out", required=True)
    ap.add_argument("--algos", default="ps-airl,bc")
    ap.add_argument("--setting", nargs=2, action="append", metavar=("NAME", "JSON"), required=True)
    args = ap.parse_args(argv)

    from psairl_jax import tracks_pipeline
    from psairl_jax.config import JobConfig
    from psairl_jax.tracks.options import TracksOptions

    tracks_pipeline._plots = lambda *a, **k: None  # screens score, they do not plot
    for name, text in args.setting:
        overrides = json.loads(text)
        job = JobConfig(
            scenario="tracks", algos=tuple(args.algos.split(",")), airl_overrides=tuple(sorted(overrides.items()))
        )
        tmp = tempfile.mkdtemp(prefix="tracks_screen_")
        t = time.perf_counter()
        res = tracks_pipeline.run_tracks(
            data_path(args.recording),
            tmp,
            job,
            progress=False,
            log=lambda *_: None,
            options=TracksOptions(seeds=args.seeds),
        )
        row = {
            "setting": name,
            "overrides": overrides,
            "recording": args.recording,
            "seeds": res["seeds"],
            "wall_s": round(time.perf_counter() - t, 1),
            "load_avg_1min": os.getloadavg()[0],
            "ps_airl_config": res["config"]["ps_airl"] if "config" in res else None,
            "per_seed": [],
        }
        for r in res["per_seed"]:
            entry = {
                "seed": r["seed"],
                "mean_normalised_distance": r["mean_normalised_distance"],
                "turning_side_accuracy": r["turning_side_accuracy"],
            }
            mpath = os.path.join(tmp, "ps_airl", f"seed{r['seed']}", "metrics.jsonl")
            if os.path.exists(mpath):
                entry["ps_airl_last"] = last_metrics(mpath)
            row["per_seed"].append(entry)
        shutil.rmtree(tmp, ignore_errors=True)
        with open(args.out, "a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")
        ps = [e["mean_normalised_distance"].get("ps_airl") for e in row["per_seed"]]
        bc = [e["mean_normalised_distance"].get("bc") for e in row["per_seed"]]
        print(f"{args.recording} {name}: ps_airl {ps} bc {bc} ({row['wall_s']} s)", flush=True)


if __name__ == "__main__":
    main()
