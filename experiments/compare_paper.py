"""Side by side: the paper's Tables I and II against our cells.json (written by paper_tables.py).

    python experiments/compare_paper.py --cells DIR/cells.json [--out DIR/comparison.md]

The paper reports no random baseline, so its numbers cannot be normalised as ours are; the
comparison gives both raw values and, for each learner, the fraction of the expert's score it
reaches (score / expert for Vicsek, where scores are positive; expert / score for rendezvous,
where returns are negative, so that 1 means expert-level in both).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from psairl_jax.io import atomic_write

DEMOS = (50, 80, 100, 150)
# (mean, std) transcribed from the paper; rows: N -> algo -> list over DEMOS (expert: one value)
PAPER = {
    "rendezvous": {
        5: {
            "expert": (-38.86, 1.85),
            "ps-airl": [(-56.78, 4.48), (-53.86, 3.56), (-52.34, 3.34), (-52.28, 2.88)],
            "bc": [(-78.83, 16.67), (-75.76, 15.67), (-68.68, 17.86), (-67.86, 14.56)],
        },
        10: {
            "expert": (-39.74, 2.36),
            "ps-airl": [(-67.86, 6.84), (-58.78, 5.83), (-53.95, 4.78), (-52.35, 4.68)],
            "bc": [(-79.56, 23.56), (-78.57, 32.58), (-77.07, 28.73), (-76.08, 27.65)],
        },
        15: {
            "expert": (-45.86, 2.64),
            "ps-airl": [(-68.24, 8.58), (-59.34, 6.57), (-57.43, 5.87), (-56.38, 4.65)],
            "bc": [(-70.34, 24.67), (-77.57, 28.78), (-76.87, 24.58), (-85.78, 23.57)],
        },
        20: {
            "expert": (-52.76, 2.56),
            "ps-airl": [(-69.32, 9.64), (-65.48, 8.58), (-63.24, 7.69), (-62.76, 5.78)],
            "bc": [(-92.65, 18.78), (-89.75, 16.69), (-90.56, 15.78), (-88.65, 13.87)],
        },
    },
    "vicsek": {
        5: {
            "expert": (295.32, 1.85),
            "ps-airl": [(259.06, 5.61), (263.25, 5.31), (266.29, 2.46), (267.30, 2.47)],
            "bc": [(164.11, 31.23), (201.70, 21.72), (204.51, 16.37), (206.51, 13.37)],
        },
        10: {
            "expert": (293.53, 2.39),
            "ps-airl": [(249.96, 5.59), (256.07, 5.58), (263.01, 2.67), (264.03, 2.59)],
            "bc": [(125.37, 10.14), (207.81, 17.72), (236.59, 11.94), (237.31, 10.85)],
        },
        15: {
            "expert": (292.41, 2.73),
            "ps-airl": [(253.46, 7.21), (253.03, 4.59), (257.12, 6.20), (258.13, 6.15)],
            "bc": [(173.60, 10.42), (233.68, 7.62), (244.55, 5.98), (245.63, 5.96)],
        },
        20: {
            "expert": (288.42, 2.85),
            "ps-airl": [(249.54, 2.49), (254.19, 5.72), (260.22, 3.87), (262.77, 5.54)],
            "bc": [(180.53, 15.53), (235.63, 12.62), (220.55, 12.58), (243.62, 13.62)],
        },
    },
}
TITLES = {"rendezvous": "Table I (rendezvous, episode return)", "vicsek": "Table II (Vicsek, episode order parameter)"}
LABELS = {"ps-airl": "PS-AIRL", "bc": "BC"}


def expert_fraction(scenario: str, score: float, expert: float) -> float:
    return expert / score if scenario == "rendezvous" else score / expert


def markdown(cells: list[dict]) -> str:
    find = {(c["scenario"], c["agents"], c["demos"], c["algo"]): c for c in cells}
    lines = [
        "# Paper vs ours",
        "",
        "Each cell: paper / ours (mean ± std), then in brackets the fraction of the expert's score "
        "reached, paper / ours (1 = expert level). Ours: mean ± std over seed means; "
        "our normalised score (random 0, expert 1) is in tables.md.",
        "",
    ]
    for scenario, table in PAPER.items():
        if not any(k[0] == scenario for k in find):
            continue
        lines += [
            f"## {TITLES[scenario]}",
            "",
            "| N | algorithm | " + " | ".join(f"M = {m}" for m in DEMOS) + " |",
            "|---|---|" + "---|" * len(DEMOS),
        ]
        for n, rows in table.items():
            ours_e = find.get((scenario, n, None, "expert"))
            pe = rows["expert"]
            oe = f"{ours_e['mean']:.2f} ± {ours_e['std']:.2f}" if ours_e else "-"
            lines.append(f"| {n} | Expert | {pe[0]:.2f} ± {pe[1]:.2f} / {oe} |" + " |" * (len(DEMOS) - 1))
            for algo in ("ps-airl", "bc"):
                cells_out = []
                for (pm, ps), m in zip(rows[algo], DEMOS, strict=True):
                    o = find.get((scenario, n, m, algo))
                    pf = expert_fraction(scenario, pm, pe[0])
                    if o and ours_e:
                        of = expert_fraction(scenario, o["mean"], ours_e["mean"])
                        ours = f"{o['mean']:.2f} ± {o['std']:.2f}"
                        cells_out.append(f"{pm:.2f} ± {ps:.2f} / {ours} [{pf:.2f} / {of:.2f}]")
                    else:
                        cells_out.append(f"{pm:.2f} ± {ps:.2f} / - [{pf:.2f} / -]")
                lines.append(f"| {n} | {LABELS[algo]} | " + " | ".join(cells_out) + " |")
            rnd = find.get((scenario, n, None, "random"))
            if rnd:
                lines.append(f"| {n} | Random | - / {rnd['mean']:.2f} ± {rnd['std']:.2f} |" + " |" * (len(DEMOS) - 1))
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python experiments/compare_paper.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--cells", required=True)
    p.add_argument("--out", default=None, help="default: comparison.md beside cells.json")
    a = p.parse_args(argv)
    try:
        with open(a.cells) as f:
            cells = json.load(f)
    except (OSError, ValueError) as e:
        print(f"compare_paper: cannot read {a.cells}: {e}", file=sys.stderr)
        return 2
    out = a.out or os.path.join(os.path.dirname(os.path.abspath(a.cells)), "comparison.md")
    text = markdown(cells)
    atomic_write(out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
