"""Seeded mutation-testing sample of the formula modules, under mutmut 3 (issue 25 item 8).

A tool, not part of the package: nothing in psairl_jax or tests imports it. Run it from the root of a
*clone* (mutmut copies the tree into mutants/ and runs every mutant there), in a venv with mutmut:

    git clone . /tmp/mut && cd /tmp/mut
    pip install -e '.[dev]' 'mutmut>=3.10,<4'
    nice -n 19 python tools/mutation_sample.py --list            # generate the mutants, print the sample
    nice -n 19 python tools/mutation_sample.py --run             # run it (one child), then write the report
    python tools/mutation_sample.py --report                     # rewrite the report from what has run

The sample has the composition of the 2026-12-15 measurement: every mutant of the loss and likelihood
formulas (WHOLE), and a fixed number drawn with a fixed seed from the other functions of each module
(SAMPLED). `--scale F` draws round(F * count) per stratum instead (the whole functions stay whole), for a
machine too busy to finish the full sample. The whole functions run first, as one mutmut batch, then one
batch per stratum; `--deadline HH:MM` (UTC) starts no batch after that time, and the report says which ran.

Each mutant's results are kept in mutants/mutation_sample_runs.json, in the order they ran: the report's
"before" is a mutant's first result and "after" its latest (a survivor re-run with `--run NAME...` once a
test has been written for it). Survivors judged equivalent are listed in EQUIVALENT with a one-line reason.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import re
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

SEED = 20261215
REPORT = Path("benchmarks/results/mutation_score.json")
RUNS = Path("mutants/mutation_sample_runs.json")

# Functions mutated whole, by module report key.
WHOLE = {
    "ppo.py": ["psairl_jax.ppo.x_gae", "psairl_jax.ppo.x_clipped_surrogate"],
    "airl.py": ["psairl_jax.airl.x_disc_logit", "psairl_jax.airl.x_airl_reward", "psairl_jax.airl.x_mixture_log_pi"],
    "networks.py": ["psairl_jax.networks.x_log_prob", "psairl_jax.networks.x_stored_action"],
}
# Strata drawn from: (module report key, function-name prefixes, or a module prefix ending in ".", count).
SAMPLED = [
    ("ppo.py", ["psairl_jax.ppo.x_ppo_loss"], 12),
    ("airl.py", ["psairl_jax.airl.x_disc_loss"], 12),
    (
        "networks.py",
        [
            "psairl_jax.networks.x_censored_log_prob",
            "psairl_jax.networks.x_action_log_prob",
            "psairl_jax.networks.x_entropy",
        ],
        24,
    ),
    ("envs/vicsek.py", ["psairl_jax.envs.vicsek."], 12),
    ("envs/rendezvous.py", ["psairl_jax.envs.rendezvous."], 12),
    ("envs/swarm.py", ["psairl_jax.envs.swarm."], 12),
    ("envs/base.py", ["psairl_jax.envs.base."], 12),
    ("envs/neighbours.py", ["psairl_jax.envs.neighbours.x_neighbour_features"], 12),
]

# Survivors judged equivalent (no test can tell them from the original), with the reason. Keyed by mutant name,
# which depends on the source text: re-judge after the formula modules change.
EQUIVALENT: dict[str, str] = {
    "psairl_jax.airl.x_mixture_log_pi__mutmut_2": "shape[+1] is shape[-1]: actions are [B, A], always 2-D",
    "psairl_jax.airl.x_mixture_log_pi__mutmut_22": "axis=+1 is axis=-1 on the 2-D actions [B, A]",
    "psairl_jax.airl.x_mixture_log_pi__mutmut_53": (
        "alpha >= 0 also takes the mixture at alpha = 0, where it is logaddexp(log_pi, -inf) = log_pi"
    ),
    "psairl_jax.networks.x_entropy__mutmut_12": "axis=+1 is axis=-1 on log_std [B, A], always 2-D",
    "psairl_jax.networks.x_censored_log_prob__mutmut_52": "axis=+1 is axis=-1 on per_dim [B, A], always 2-D",
    "psairl_jax.envs.vicsek.xǁVicsekǁdefault_params__mutmut_11": "radius=0.3 dropped: EnvParams' default is 0.3",
    "psairl_jax.envs.vicsek.xǁVicsekǁdefault_params__mutmut_15": "noise=0.3 dropped: EnvParams' default is 0.3",
    "psairl_jax.envs.rendezvous.xǁRendezvousǁexpert_action__mutmut_69": (
        "no lower clip at 0 of dist / (v_max dt): a distance is never negative"
    ),
    "psairl_jax.envs.base.xǁSwarmEnvǁobserve_with_overflow__mutmut_29": (
        "stack(axis=+1) is stack(axis=-1) of the 1-D own features [N]"
    ),
    "psairl_jax.envs.neighbours.x_neighbour_features__mutmut_42": (
        "the 1.0 -> 2.0 stand-in distance only avoids 0 / 0; where it is used the outer where gives 0"
    ),
    "psairl_jax.envs.neighbours.x_neighbour_features__mutmut_56": (
        "disp[..., 2] of disp [N, K, 2]: jnp clamps the static index to 1, so it is disp[..., 1]"
    ),
}

# Tests written to kill a survivor of this sample: mutant name -> test.
KILLED_BY_NEW_TEST: dict[str, str] = {
    "psairl_jax.ppo.x_ppo_loss__mutmut_68": (
        "tests/test_mutants_losses.py::test_a_value_that_fell_is_clipped_from_below_by_vf_clip"
    ),
    "psairl_jax.airl.x_mixture_log_pi__mutmut_34": (
        "tests/test_mutants_losses.py::test_the_mixture_density_keeps_the_dtype_of_log_pi"
    ),
    "psairl_jax.airl.x_mixture_log_pi__mutmut_36": (
        "tests/test_mutants_losses.py::test_the_mixture_density_keeps_the_dtype_of_log_pi"
    ),
    "psairl_jax.envs.swarm.x_integrate__mutmut_46": (
        "tests/test_mutants_envs.py::test_a_wall_stops_an_agent_at_every_sub_step_not_only_at_the_end"
    ),
}


def function_of(name: str) -> str:
    return name.rpartition("__mutmut_")[0]


def mutant_number(name: str) -> int:
    return int(name.rpartition("__mutmut_")[2])


def generate() -> dict[str, list[str]]:
    """Have mutmut write mutants/ (as `mutmut run` does first) and return every mutant's name, by source file."""
    import mutmut.__main__ as mm

    if Path(".git").is_file():
        sys.exit("this is a git worktree; run in a clone (git clone . /tmp/mut), since mutmut copies the tree")
    mm.set_mutant_under_test("mutant_generation")
    mm.config()
    os.makedirs(mm.get_mutants_dir(), exist_ok=True)
    mm.copy_src_dir()
    mm.copy_also_copy_files()
    mm.setup_source_paths()
    mm.store_lines_covered_by_tests()
    mm.create_mutants(1)
    names: dict[str, list[str]] = {}
    for meta in sorted(Path("mutants").rglob("*.py.meta")):
        keys = json.loads(meta.read_text())["exit_code_by_key"]
        names[str(meta.relative_to("mutants"))[: -len(".meta")]] = sorted(
            keys, key=lambda k: (function_of(k), mutant_number(k))
        )
    return names


def draw(all_names: list[str], scale: float, seed: int) -> list[tuple[str, str, list[str]]]:
    """The sample as batches (label, module key, names): the whole functions first, then each stratum."""
    batches = []
    whole = []
    for key, functions in WHOLE.items():
        for f in functions:
            found = [n for n in all_names if function_of(n) == f]
            if not found:
                sys.exit(f"no mutants of {f}: has the function been renamed?")
            whole += [(key, n) for n in found]
    batches.append(("whole functions", None, [n for _, n in whole]))
    rng = random.Random(seed)
    for key, prefixes, count in SAMPLED:
        pool = [
            n
            for n in all_names
            if any(function_of(n) == p or (p.endswith(".") and n.startswith(p)) for p in prefixes)
            and not any(function_of(n) in fs for fs in WHOLE.values())
        ]
        k = min(len(pool), max(1, round(count * scale)))
        batches.append((f"{k} of {len(pool)} drawn from {key}", key, sorted(rng.sample(pool, k), key=all_names.index)))
    return batches


def module_key(name: str) -> str:
    path = name.partition(".x")[0].removeprefix("psairl_jax.").replace(".", "/") + ".py"
    return path


def load_runs() -> dict:
    return json.loads(RUNS.read_text()) if RUNS.exists() else {"batches": [], "results": {}}


def current_status() -> dict[str, str]:
    from mutmut.stats import status_by_exit_code

    out = {}
    for meta in Path("mutants").rglob("*.py.meta"):
        for k, v in json.loads(meta.read_text())["exit_code_by_key"].items():
            out[k] = status_by_exit_code[v]
    return out


def run_batch(label: str, names: list[str], runs: dict) -> None:
    print(f"== {label}: {len(names)} mutants", flush=True)
    load_before = os.getloadavg()
    t0 = time.monotonic()
    started = datetime.now(UTC).isoformat(timespec="seconds")
    proc = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", "1", *names])
    wall = time.monotonic() - t0
    status = current_status()
    for n in names:
        runs["results"].setdefault(n, []).append({"status": status.get(n, "missing"), "at": started})
    runs["batches"].append(
        {
            "label": label,
            "mutants": len(names),
            "started": started,
            "wall_s": round(wall, 1),
            "s_per_mutant": round(wall / len(names), 1),
            "load_average_before": [round(x, 2) for x in load_before],
            "load_average_after": [round(x, 2) for x in os.getloadavg()],
            "mutmut_exit_code": proc.returncode,
        }
    )
    RUNS.write_text(json.dumps(runs, indent=1))
    print(f"== {label}: {wall:.0f} s, {wall / len(names):.1f} s per mutant", flush=True)


def diff_lines(name: str) -> list[str]:
    shown = subprocess.run([sys.executable, "-m", "mutmut", "show", name], capture_output=True, text=True).stdout
    return [
        re.sub(r"\s+", " ", line).strip()
        for line in shown.splitlines()
        if line[:1] in "+-" and not line.startswith(("+++", "---"))
    ]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def report(batches: list[tuple[str, str | None, list[str]]], runs: dict, scale: float, seed: int, total: int) -> dict:
    import mutmut

    res = runs["results"]
    ran = [n for _, _, names in batches for n in names if n in res]
    caught = {"killed", "timeout"}
    modules: dict[str, dict] = {}
    for _, _, names in batches:
        for n in names:
            if n not in res:
                continue
            m = modules.setdefault(module_key(n), {"scope": [], "functions": {}})
            f = function_of(n).rpartition(".")[2].removeprefix("x_").replace("ǁ", ".").strip(".")
            m["functions"][f] = m["functions"].get(f, 0) + 1
    for key, m in modules.items():
        names = [n for n in ran if module_key(n) == key]
        whole = {function_of(n) for n in names if any(function_of(n) in fs for fs in WHOLE.values())}
        scope = [f"all of {f.rpartition('.x_')[2]} ({m['functions'][f.rpartition('.x_')[2]]})" for f in sorted(whole)]
        drawn = [lbl for lbl, k, ns in batches if k == key and any(n in res for n in ns)]
        m["scope"] = ", ".join(scope + drawn)
        m["before"] = [sum(res[n][0]["status"] in caught for n in names), len(names)]
        m["after"] = [sum(res[n][-1]["status"] in caught for n in names), len(names)]
        statuses = [res[n][-1]["status"] for n in names]
        m["statuses_after"] = {s: statuses.count(s) for s in sorted(set(statuses))}
    survivors = []
    for n in ran:
        first, last = res[n][0]["status"], res[n][-1]["status"]
        if first in caught and last in caught:  # a timeout under load that survives a quiet re-run is listed
            continue
        entry = {"mutant": n, "diff": diff_lines(n), "first": first, "latest": last}
        if n in EQUIVALENT:
            entry["verdict"] = "equivalent: " + EQUIVALENT[n]
        elif n in KILLED_BY_NEW_TEST and last in caught:
            entry["verdict"] = "gap, now killed by " + KILLED_BY_NEW_TEST[n]
        else:
            entry["verdict"] = "not judged"
        survivors.append(entry)
    batch_log = runs["batches"]
    secs = [b["s_per_mutant"] for b in batch_log]
    loads = [x for b in batch_log for x in (b["load_average_before"][0], b["load_average_after"][0])]
    before = sum(m["before"][0] for m in modules.values())
    after = sum(m["after"][0] for m in modules.values())
    n_ran = len(ran)
    planned = sum(len(ns) for _, _, ns in batches)
    old = json.loads(REPORT.read_text()) if REPORT.exists() else {}
    return {
        "tool": f"mutmut {mutmut.__version__}, tools/mutation_sample.py",
        "date": datetime.now(UTC).date().isoformat(),
        "machine": (
            f"{os.cpu_count()} cores ({cpu_model()}), no GPU; nice -n 19, one child; "
            f"1-min load average {min(loads):.1f}-{max(loads):.1f} at batch starts and ends; "
            f"{min(secs):.1f}-{max(secs):.1f} s per mutant by batch (mutmut's clean-test and forced-fail runs included)"
            if batch_log
            else "nothing has run"
        ),
        "sample": (
            f"{n_ran} of {total} mutants (planned {planned}: seed {seed}, scale {scale}); whole functions as stated, "
            "the rest drawn per stratum"
        ),
        "score": {
            "before": [before, n_ran],
            "after": [after, n_ran],
            "after_percent": round(100 * after / max(n_ran, 1), 1),
        },
        "modules": modules,
        "survivors": survivors,
        "survivors_equivalent": sum(s["verdict"].startswith("equivalent") for s in survivors),
        "batches": batch_log,
        "hand_made_mutants": old.get("hand_made_mutants", {}),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--list", action="store_true", help="print the sample and exit")
    ap.add_argument("--run", nargs="*", metavar="NAME", help="run the sample (or only the named mutants), then report")
    ap.add_argument("--report", action="store_true", help="write the report from the results so far")
    ap.add_argument(
        "--scale", type=float, default=1.0, help="fraction of each drawn stratum (whole functions stay whole)"
    )
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--deadline", help="HH:MM UTC: start no batch after it")
    ap.add_argument("--out", type=Path, default=REPORT)
    args = ap.parse_args()

    by_file = generate()
    all_names = [n for names in by_file.values() for n in names]
    batches = draw(all_names, args.scale, args.seed)
    if args.list:
        for label, _, names in batches:
            print(f"# {label}: {len(names)}")
            print("\n".join(names))
        return
    runs = load_runs()
    if args.run is not None:
        if args.run:
            run_batch("re-run: " + " ".join(args.run), list(args.run), runs)
        else:
            deadline = None
            if args.deadline:
                hh, mm = map(int, args.deadline.split(":"))
                deadline = datetime.now(UTC).replace(hour=hh, minute=mm, second=0, microsecond=0)
            for label, _, names in batches:
                todo = [n for n in names if n not in runs["results"]]
                if not todo:
                    continue
                if deadline and datetime.now(UTC) >= deadline:
                    print(f"== past {args.deadline}: {label} not run", flush=True)
                    continue
                run_batch(label, todo, runs)
    out = report(batches, runs, args.scale, args.seed, len(all_names))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2, ensure_ascii=False) + "\n")
    print(
        f"{out['score']['after'][0]}/{out['score']['after'][1]} caught ({out['score']['after_percent']} %)",
        f"-> {args.out}",
    )


if __name__ == "__main__":
    main()
