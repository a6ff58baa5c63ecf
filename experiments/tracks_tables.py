"""README tables of the tracks job, regenerated from its results.json files (mean ± std over seeds).

    python experiments/tracks_tables.py experiments/results/tracks/fish8 experiments/results/tracks/fish15 ...

Prints, per run directory, one markdown table (normalised Wasserstein-1 per statistic, their mean and
the turning-side accuracy; methods ordered by the mean) and the verdict lines of its summary.md.
"""

from __future__ import annotations

import json
import os
import sys

from psairl_jax.tracks.report import METHOD_LABELS

SHORT = {
    "speed": "speed",
    "turning_rate": "turning",
    "nn_distance": "NN dist",
    "polarisation": "polar.",
    "milling": "milling",
}
NAMES = {"ps_airl": "PS-AIRL", "bc": "BC", "vicsek": "Vicsek (fitted)", "random": "Random"}


def _pm(m, s) -> str:
    return "n/a" if m is None else f"{m:.3f}" + ("" if s is None else f" ± {s:.3f}")


def _compact(v: dict, what: str, best: str, worse: str, better: str) -> str:
    """One line: the best method, then PS-AIRL against each other one (difference, spread, seeds won)."""
    if v.get("closest") is None:
        return f"- {what}: no method could be scored."
    parts = []
    for m, c in v.get("ps_airl_against", {}).items():
        if c["difference"] is None:
            continue
        beyond = "n/a" if c["exceeds_spread"] is None else ("beyond" if c["exceeds_spread"] else "within")
        spread = "no spread" if c["spread"] is None else f"spread {c['spread']:.3f}, {beyond} it"
        word = better if c["difference"] > 0 else worse
        parts.append(
            f"vs {NAMES[m]} {abs(c['difference']):.3f} {word} ({spread}; {better} in "
            f"{c['seeds_won']} of {c['seeds']} seeds)"
        )
    tail = "; PS-AIRL " + ", ".join(parts) if parts else ""
    head = NAMES[v["closest"]]
    c = v.get("against_runner_up")
    if c and c["difference"] is not None and c["spread"] is not None and "ps_airl" not in (c["better"], c["than"]):
        side = "beyond" if c["exceeds_spread"] else "within"
        head += f" (ahead of {NAMES[c['than']]} by {c['difference']:.3f}, {side} the spread {c['spread']:.3f})"
    return f"- {what}: {best} {head}{tail}."


def field_lines(by_horizon: dict) -> list[str]:
    """One line per horizon of the turning side as the field scores it (results.json turning_side.by_horizon,
    written since issue 24): each method's accuracy, its gain over the majority side, and its AUC."""
    out = []
    for h, row in by_horizon.items():
        parts = [
            f"{NAMES.get(m, m)} {_pm(acc, row['accuracy_std'].get(m))} (gain {row['gain'][m]:+.3f}, AUC "
            + ("n/a" if row["auc"].get(m) is None else f"{row['auc'][m]:.3f}")
            + ")"
            for m, acc in row["accuracy"].items()
            if acc is not None
        ]
        out.append(f"- turning side at {h} s: majority side {row['majority']:.3f}; " + ", ".join(parts) + ".")
    return out


def table(run_dir: str) -> str:
    with open(os.path.join(run_dir, "results.json"), encoding="utf-8") as f:
        r = json.load(f)
    info, turn = r["data_info"], r["turning_side"]
    norm, norm_sd = r["normalised_distances"], r["normalised_distances_std"]
    mean, mean_sd = r["mean_normalised_distance"], r["mean_normalised_distance_std"]
    stats = list(next(iter(norm.values())))
    k = len(r["seeds"])
    title = (
        f"{r['agents']} animals ({os.path.basename(r['data'])}), {info['fps']:g} fps, {k} seeds, "
        f"{info['missing']['raw']:.{1 if info['missing']['raw'] >= 0.01 else 2}%} missing"
    )
    lines = [
        f"| {title} | " + " | ".join(SHORT.get(s, s) for s in stats) + " | **mean** | turning side |",
        "|---" * (len(stats) + 3) + "|",
    ]
    for m in sorted(norm, key=lambda m: mean[m]):
        if m == "random":
            cells, total, side = ["1"] * len(stats), "1", f"0.5 (chance; majority side {turn['majority']:.3f})"
        else:
            cells = [_pm(norm[m][s], norm_sd[m][s]) for s in stats]
            total, side = _pm(mean[m], mean_sd[m]), _pm(turn["accuracy"].get(m), turn["accuracy_std"].get(m))
        lines.append(f"| {NAMES.get(m, METHOD_LABELS.get(m, m))} | " + " | ".join(cells) + f" | **{total}** | {side} |")
    lines += [
        "",
        _compact(r["verdict"]["distance"], "distance", "closest", "worse", "better"),
        _compact(r["verdict"]["turning_side"], "turning side", "best", "lower", "higher"),
    ]
    lines += field_lines(turn.get("by_horizon") or {})
    wall = r["timings_s"]["total"]
    lines += [
        "",
        f"{r['demos']} demonstration episodes of {info['episode_steps']} steps, "
        f"{info['masked_fraction']:.1%} of their transitions masked; turning side over "
        f"{turn['horizon_s']:.3g} s on {turn['pairs']} pairs; job time {wall / 60:.1f} min.",
    ]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    print("\n\n".join(table(d) for d in argv))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
