"""The generated tables of the documentation (README.md, docs/*.md, benchmarks/README.md,
CONTRIBUTING.md), rendered from the committed result files (benchmarks/results/, experiments/results/).

    python tools/render_docs.py           # rewrite every table from the result files
    python tools/render_docs.py --check   # change nothing; exit 1 naming each table that differs (CI runs it)

Each table sits in its file between `<!-- report:NAME -->` and `<!-- /report:NAME -->`; TABLES (at the
end) maps NAME to its file, its result files and its render function (one per kind of table). Result
files are read as strict JSON. Each table's caption names its command, machine, date and files: from
the files where they record them (a `date` field is used where there is one), else from PINNED, tied
to a digest of the files' bytes, so a re-run file shows "not recorded" (and the script prints the
digest to pin) rather than the old run's date.

The few helpers it shares with the scripts that write the results (benchmarks/scaling.py,
benchmarks/thread_policy.py, experiments/tracks_tables.py, experiments/compare_paper.py,
experiments/screens/tracks_screen.py: none imports jax) are loaded from their files by `script`.
"""

from __future__ import annotations

import argparse
import difflib
import glob
import hashlib
import importlib.util
import json
import os
import re
import sys
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def script(path: str):
    """The module of ROOT/path, loaded from its file under its base name. Sibling modules it imports by
    name (scaling.py's `from bench_io import ...`) are found in its own folder, which is on sys.path only
    while it loads."""
    full = os.path.join(ROOT, path)
    name = os.path.splitext(os.path.basename(path))[0]
    if name in sys.modules and getattr(sys.modules[name], "__file__", None) == full:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, full)
    module = importlib.util.module_from_spec(spec)
    saved = list(sys.path)
    sys.path.insert(0, os.path.dirname(full))
    try:
        sys.modules[name] = module
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    finally:
        sys.path[:] = saved
    return module


scaling = script("benchmarks/scaling.py")  # its tables and targets
thread_policy = script("benchmarks/thread_policy.py")  # its table
tracks_tables = script("experiments/tracks_tables.py")  # the tracks tables
compare_paper = script("experiments/compare_paper.py")  # the paper's Tables I and II
tracks_screen = script("experiments/screens/tracks_screen.py")  # the tracks screen's table
tracks_scaling = script("experiments/tracks_scaling.py")  # the data-scaling tables

DEV = "the 2-core development machine (no GPU)"
SHARED = f"{DEV}, shared with other jobs (load average 4-9)"
PINNED = {  # table: (digest of its files, date, machine) for files that record neither: as the docs said
    "tracks": (
        "bc0b6ad7eeee",
        "2026-12-15 (fish8, fish15) and 2026-12-21 (fish100, school80)",
        f"{DEV}, each job beside other jobs: fish8 and fish15 under `nice -n 15` (load 6-10) on 2026-12-15; "
        "fish100 and school80 one after the other beside two to three paper-grid workers on 2026-12-21",
    ),
    "main_results": ("af461079cfe7", "2026-12-15", SHARED),
    "vicsek_seeds": ("094c5fd4fdce", "2026-12-15", SHARED),
    "vicsek_large_n": ("4a8d2904fc03", "2026-12-15", SHARED),
    "expert_seeds": ("de44556509ea", "2026-12-15", f"{DEV}, two runs at a time, one core each, beside other jobs"),
    "train_throughput": ("6bf5d4f742ce", "2026-12-22", f"{DEV} (AMD EPYC), nothing else running"),
    "scaling": ("9c2533038f17", "2026-12-22", f"{DEV} (AMD EPYC), nothing else running"),
    "table1": (
        "6f4da9fce08e",
        "2026-12-15 (M = 100) and 2026-12-21 (M = 50, 80, 150)",
        f"{DEV}, the batching engine's 2 workers; M = 100 with other jobs under `nice -n 15`; on 2026-12-21 "
        "N = 5, 15 and 20 alone, N = 10 beside a CI run",
    ),
    "table2": (
        "301f31165399",
        "2026-12-15 (N = 10, 15, 20) and 2026-12-21 (N = 5)",
        f"{DEV}, the batching engine's 2 workers; N = 10-20 on 2026-12-15 (diagnostic runs and a second grid "
        "shared the cores for most of it), N = 5 on 2026-12-21 beside a CI run and then the tracks jobs",
    ),
    "ablations": ("681ed48c4b32", "2026-12-15", DEV),
    "grid_runs": ("b505d200003d", "2026-12-15", f"{DEV}, one XLA thread, as the grid's workers run"),
    "policy_step_screen": ("541a450f7eb5", "2026-12-15", f"{DEV}, other jobs under `nice -n 15`"),
    "reward_recovery": (
        "0e0f57ec2ac0",
        "2026-12-15",
        f"{DEV}, the batching engine's 2 worker processes, other jobs under `nice -n 15` (438 s wall)",
    ),
    "tracks_screen": (
        "3b2345889eaa",
        "2026-12-15",
        f"{DEV}, load average 6-10 from other jobs, each screen under `nice -n 15` (wall times in the file)",
    ),
    "reward_transfer": ("b1d6864f8a1b", "2026-12-15", f"{DEV}, load average 6-12 from other jobs"),
    "tracks_reward_from": ("de3131e08ba4", "2026-12-22", DEV),
    "tracks_scaling": ("56a96870f21a", "2026-12-22", f"{DEV}, tests and other runs beside it at times"),
    "tracks_consistency": ("9f6660fc44b3", "2026-12-22", f"{DEV}, the scaling run beside it"),
    "reward_transfer_rendezvous": ("56286adad677", "2026-12-22", f"{DEV}, nothing else running but an 8 s test"),
}
RUN_DEFAULTS = {
    "agents": 10,
    "neighbours": 10,
    "demos": 100,
    "seed": 0,
    "algos": ["ps-airl", "bc"],
    "budget": None,
    "expert_budget": None,
    "demos_file": None,
    "eval_seeds": 5,
    "eval_episodes": 10,
}
TRACKS_DEFAULTS = {
    "fps": None,
    "subsample": 2,
    "max_gap": 5,
    "min_tracked": 0.8,
    "holdout": 0.3,
    "episode_steps": 40,
    "seeds": 3,
    "turn_horizon": 0.5,
}


# --- reading and formatting ------------------------------------------------------------------------------


def _refuse(token):
    raise ValueError(f"{token} is not JSON")


def load(path: str):
    """Strict JSON of ROOT/path; a .jsonl file gives the list of its lines."""
    with open(os.path.join(ROOT, path), encoding="utf-8") as f:
        text = f.read()
    if path.endswith(".jsonl"):
        return [json.loads(line, parse_constant=_refuse) for line in text.splitlines() if line.strip()]
    return json.loads(text, parse_constant=_refuse)


num = lambda x, digits=2: f"{x:.{digits}f}".replace("-", "−")  # a typographic minus
pm = lambda mean, std, digits=2: num(mean, digits) + ("" if std is None else f" ± {std:.{digits}f}")
kilo = lambda rate: f"{rate / 1e3:.1f} k"
met = lambda ok: "met" if ok else "missed"


def span(values, digits: int = 3) -> str:
    lo, hi = num(min(values), digits), num(max(values), digits)
    return lo if lo == hi else f"{lo}–{hi}"


def md_table(head: list, rows: list[list], align: str) -> str:
    """A markdown table; align: one letter per column, l (left) or r (right)."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])


def bench_machine(rec: dict) -> str:
    """The machine a benchmark record names (bench_io.run_info)."""
    out = f"{rec['machine']}, {rec['cpus']} CPUs, jax {rec['jax']}"
    return out + (f", load average {rec['load_average']:.1f}" if rec.get("load_average") is not None else "")


def run_command(job: dict, vary: dict) -> str:
    """The `psairl_jax.run` command of a results.json job config; vary: {key: placeholder}."""
    parts = ["python -m psairl_jax.run", f"--scenario {job['scenario']}"]
    for key, default in RUN_DEFAULTS.items():
        value = vary.get(key, job.get(key, default))
        if key in vary or value != default:
            parts.append(f"--{key.replace('_', '-')} {','.join(value) if isinstance(value, list) else value}")
    return " ".join(parts + (["--config C"] if job.get("airl_overrides") else []))


def one_command(runs: list, vary: dict) -> str:
    """The command shared by runs [(path, results.json)] that differ only in the `vary` keys."""
    commands = {run_command(r["config"]["job"], vary) for _, r in runs}
    if len(commands) != 1:
        raise ValueError(f"the runs of one table were made with different commands: {sorted(commands)}")
    return f"`{commands.pop()}`"


def seed_grid(values: dict, extra: dict | None = None) -> str:
    """{N: {seed: normalised}} as a table, one column per seed, the minimum, and `extra` {head: {N: cell}}."""
    seeds = sorted({s for row in values.values() for s in row})
    extra = extra or {}
    rows = [
        [n]
        + [f"{row[s]:.3f}" if s in row else "-" for s in seeds]
        + [f"**{min(row.values()):.3f}**"]
        + [col[n] for col in extra.values()]
        for n, row in sorted(values.items())
    ]
    return md_table(["N"] + [f"seed {s}" for s in seeds] + ["min", *extra], rows, "r" * (len(seeds) + 2 + len(extra)))


lowest = lambda values: min((x, n, s) for n, row in values.items() for s, x in row.items())  # (value, N, seed)


# --- tables of docs/ and benchmarks/README.md ------------------------------------------------------------


def tracks(docs: dict):
    """The tracks runs, as experiments/tracks_tables.py prints them, below the commands that made them."""
    runs = sorted(docs["runs"], key=lambda pr: ("trajectorytools" not in pr[1]["data"], pr[1]["agents"]))
    commands = []
    for path, r in runs:
        data = ("$D/" if "trajectorytools" in r["data"] else "") + os.path.basename(r["data"])
        opts, budget = r["config"]["tracks"], r["config"]["job"].get("budget")
        flags = "".join(f" --{k.replace('_', '-')} {opts[k]:g}" for k, d in TRACKS_DEFAULTS.items() if opts[k] != d)
        flags += f" --budget {budget}" if budget else ""
        out = os.path.basename(os.path.dirname(path))
        commands.append(f"python -m psairl_jax.run --scenario tracks --data {data}{flags} --out {out}")
    tables = [tracks_tables.table(os.path.join(ROOT, os.path.dirname(path))) for path, _ in runs]
    return "```bash\n" + "\n".join(commands) + "\n```\n\n" + "\n\n".join(tables), "the commands above", None


def sweep_speedup(docs: dict):
    rows, commands = [], []
    for _, r in docs["runs"]:
        q = r["quick"]
        defaults = {"agents": 10, "iterations": 2 if q else 4, "n_envs": 8, "n_steps": 100, "repeats": 1 if q else 2}
        flags = " --quick" * q + "".join(f" --{k.replace('_', '-')} {r[k]}" for k, d in defaults.items() if r[k] != d)
        commands.append(f"`python benchmarks/sweep_speedup.py{flags}`")
        rows.append(
            [
                f"{r['n_envs']} envs × {r['n_steps']} steps",
                r["configs"],
                f"{r['agent_steps_per_config']:,}",
                f"{r['workers']} {r['strategy']}",
                f"{r['batched_s']:.1f}",
                f"{r['sequential_s']:.1f}",
                f"**{r['speedup']:.2f}×**",
                f"**{r['speedup_with_compile']:.2f}×**",
                f"{r['max_score_difference']:.2f}",
                f"{r['vmapped_s']:.1f} ({r['vmapped_speedup']:.2f}×)",
                f"{r['vmapped_max_score_difference']:.2f}",
                f"{r['seed_std_of_scores']:.2f}",
            ]
        )
    head = [
        "batch per configuration",
        "configurations",
        "agent-steps each",
        "workers",
        "batched s",
        "one after another s",
        "speed-up",
        "with compile",
        "max score difference",
        "vmapped s (speed-up)",
        "vmapped score difference",
        "score std over seeds",
    ]
    r = docs["runs"][0][1]
    machine = f"{r['device']}, {r['cpu_count']} CPUs, jax {r['jax']}"
    if r.get("load_average") is not None:
        machine += f", load average {r['load_average']:.1f} at the end"
    return md_table(head, rows, "lrrlrrrrrrrr"), "; ".join(commands), machine


def main_results(docs: dict):
    out = []
    for key in ("rendezvous", "vicsek"):
        r = docs[key]
        t, job = r["timings_s"], r["config"]["job"]
        labels = {
            "expert": "Expert (PS-PPO, stochastic)" if key == "rendezvous" else "Expert (rule)",
            "ps_airl": "PS-AIRL",
            "bc": "Behavioural cloning",
            "random": "Random",
            "scripted": "Scripted centroid",
        }
        norm = {"expert": "1", "random": "0", "scripted": ""} | {
            a: "n/a" if x is None else f"{x:.3f}" for a, x in r["normalised"].items()
        }
        rows = [
            [labels[a], pm(r[a]["mean"], r[a]["std"]), f"**{norm[a]}**" if a == "ps_airl" else norm[a]]
            for a in labels
            if r.get(a) is not None
        ]
        stages = ([f"expert {t['expert']:.0f} s"] if t.get("expert", 0) >= 1 else []) + [
            f"PS-AIRL {t['ps_airl_train']:.0f} s of which {t['ps_airl_compile']:.0f} s compile",
            f"BC {t['bc']:.0f} s",
        ]
        metric = "episode return" if key == "rendezvous" else "episode order parameter"
        head = ["Algorithm", f"{metric} ({job['eval_seeds']} seeds × {job['eval_episodes']} episodes)", "normalised"]
        out.append(
            f"`{run_command(job, {})}` (N = {r['agents']}, {r['demos']} demonstrations, seed {r['seed']}): "
            f"**{t['total']:.0f} s wall** in all ({', '.join(stages)}; evaluations and demonstrations the "
            "rest).\n\n" + md_table(head, rows, "lll")
        )
        if r.get("scripted"):
            s, e, rnd = r["scripted"]["mean"], r["expert"]["mean"], r["random"]["mean"]
            out[-1] += (
                f"\n\nThe expert normalised between random (0) and the scripted controller (1): "
                f"{(e - rnd) / (s - rnd):.3f}."
            )
    return "\n\n".join(out), "as stated above each table", None


def seed_norms(runs: list) -> dict:
    """{N: {seed: PS-AIRL normalised}} of results.json files [(path, results)]."""
    out: dict = {}
    for _, r in runs:
        out.setdefault(r["agents"], {})[r["seed"]] = r["normalised"]["ps_airl"]
    return out


def vicsek_seeds(docs: dict):
    norms = seed_norms(docs["runs"])
    low = lowest(norms)[0]
    text = seed_grid(norms) + f"\n\nTarget (≥ 0.9 on every seed): {met(low >= 0.9)} (lowest {low:.3f})."
    over = {json.dumps(r["config"]["job"]["airl_overrides"], sort_keys=True) for _, r in docs["runs"]} - {"{}"}
    text += f' The file C: `{{"ps_airl": {over.pop()}}}`.' if len(over) == 1 else ""
    return text, one_command(docs["runs"], {"agents": "N", "seed": "S"}), None


def vicsek_large_n(docs: dict):
    norms, extra = seed_norms(docs["runs"]), {"world side W": {}, "expert (mean)": {}, "random (mean)": {}}
    for n in norms:
        runs = [r for _, r in docs["runs"] if r["agents"] == n]
        world = {dict(r["config"]["job"]["airl_overrides"]["env_overrides"])["world_size"] for r in runs}
        if len(world) != 1:
            raise ValueError(f"N = {n}: runs in different worlds {sorted(world)}")
        mean = [f"{sum(r[k]['mean'] for r in runs) / len(runs):.1f}" for k in ("expert", "random")]
        for head, cell in zip(extra, [f"{world.pop():.3f}", *mean], strict=True):
            extra[head][n] = cell
    text = seed_grid(norms, extra) + f"\n\nTarget (≥ 0.9 on every seed): {met(lowest(norms)[0] >= 0.9)}."
    text += ' The file C: `{"ps_airl": {"env_overrides": {"world_size": W}}}`.'
    return text, one_command(docs["runs"], {"agents": "N", "seed": "S"}), None


def expert_seeds(docs: dict):
    norms, walls = {}, {}
    for r in docs["rows"]:
        norms.setdefault(r["N"], {})[r["seed"]] = r["norm"]
        walls.setdefault(r["N"], []).append(r["wall"])
    low, n, s = lowest(norms)
    text = seed_grid(norms, {"wall s per seed": {k: span(v, 0) for k, v in walls.items()}})
    text += (
        f"\n\nTarget (≥ 0.9 of the scripted controller on every seed): {met(low >= 0.9)} (lowest {low:.3f}, "
        f"N = {n}, seed {s})."
    )
    return text, "`python -m psairl_jax.run --scenario rendezvous --algo expert --agents N --seed S --out DIR`", None


def train_throughput(docs: dict):
    recs = docs["records"]
    tr = [r for r in recs if r["benchmark"] == "train_throughput"]
    ms = lambda x: "–" if x is None else f"{1e3 * x:.0f}"
    rows = [
        [
            "PS-PPO" if r["algo"] == "ppo" else "PS-AIRL",
            r["n_agents"],
            f"{r['n_envs']} × {r['n_steps']}",
            kilo(r["agent_steps_per_s"]),
            f"{r['compile_s']:.1f}",
            f"{ms(r['iteration_s'])} ({ms(r['rollout_s'])} / {ms(r['disc_s'])} / {ms(r['ppo_update_s'])})",
            f"{100 * r['flops_fraction']:.0f} %",
            f"{r['peak_rss_mb']:.0f}",
        ]
        for r in tr
    ]
    head = [
        "algo",
        "N",
        "E × T",
        "agent-steps/s",
        "compile s",
        "iteration ms (rollout / disc / PPO)",
        "PPO update FLOP/s vs matmul",
        "peak RSS MB",
    ]
    at20 = {r["algo"]: r["agent_steps_per_s"] for r in tr if r["n_agents"] == 20}
    comp, frac = [r["compile_s"] for r in tr], [r["flops_fraction"] for r in tr]
    v = next(r for r in recs if r["benchmark"] == "vmap_seeds")
    targets = [
        [
            "≥ 100 k agent-steps/s at N = 20, PS-PPO and PS-AIRL (discriminator included)",
            f"{kilo(at20['ppo'])} and {kilo(at20['ps-airl'])}",
            met(min(at20.values()) >= 1e5),
        ],
        ["the whole training program compiles in ≤ 20 s", f"{span(comp, 1)} s", met(max(comp) <= 20)],
        [
            "PPO update ≥ 35 % of the dense-matmul rate",
            f"{100 * min(frac):.0f}–{100 * max(frac):.0f} %",
            met(min(frac) >= 0.35),
        ],
        [
            f"vmapping {v['seeds']} seeds costs ≤ 3 × the wall time of one seed",
            f"{v['ratio']:.2f} × (CPU time "
            f"{v['cpu_ratio']:.2f} ×); {kilo(v['agent_steps_per_s'])} agent-steps/s in all",
            met(v["ratio"] <= 3),
        ],
    ]
    m = next(r for r in recs if r["benchmark"] == "matmul_peak")
    text = (
        md_table(head, rows, "lrrrrrrr")
        + "\n\n"
        + md_table(["target", "measured", ""], targets, "lll")
        + f"\n\nDense float32 matmul reference ({m['size']}³, jitted, same process): {m['flop_per_s'] / 1e9:.0f}"
        f" GFLOP/s; {m['total_s']:.0f} s in all."
    )
    flags = " --quick" * m["quick"] + (f" --xla-flags={m['xla_flags']}" if m["xla_flags"] else "")
    return text, f"`python benchmarks/train_throughput.py{flags} --json PATH`", bench_machine(m)


def time_to_score(docs: dict):
    """One row per record (the shipped defaults first, then runs with --set overrides)."""
    head = ["settings", "reached", "agent-steps to the target", "wall s", "of which compile s", "lowest after", "final"]
    rows, curves, commands = [], [], []
    for r in docs["records"]:
        flags = "".join(
            f" --{k} {r[key]:g}"
            for k, key, d in (("agents", "n_agents", 10), ("demos", "demos", 100), ("target", "target", 0.9))
            if r[key] != d
        )
        sets = "".join(f" --set {k}={json.dumps(v)}" for k, v in r["overrides"].items())
        cache = r.get("compile_cache")
        flags += sets + " --quick" * r["quick"] + (" --compile-cache DIR" if cache else "")
        held = r.get("min_after_reached")
        rows.append(
            [
                (f"`{sets.strip()}`" if sets else "shipped defaults")
                + (f", {cache} compilation cache" if cache else ""),
                "yes" if r["reached"] else "no",
                f"**{r['agent_steps']:,}**" if r["reached"] else "—",
                f"{r['train_wall_s']:.0f}" if r["reached"] else "—",
                f"{r['compile_s']:.0f}",
                "—" if held is None else f"{held:.2f}",
                f"{r['final_normalised']:.2f}" if "final_normalised" in r else "—",
            ]
        )
        curves.append(", ".join(f"{c['normalised']:.2f}" for c in r["curve"]))
        commands.append(f"`python benchmarks/time_to_score.py{flags} --json PATH`")
    r0 = docs["records"][0]
    text = (
        md_table(head, rows, "llrrrrr") + f"\n\n{r0['scenario']}, N = {r0['n_agents']}, {r0['demos']} "
        f"demonstrations, target {r0['target']:g}; normalised score every {r0['curve'][0]['agent_steps'] / 1e3:g} k "
        "agent-steps:\n" + "\n".join(f"- {row[0]}: {c}." for row, c in zip(rows, curves, strict=True))
    )
    loads = [r["load_average"] for r in docs["records"] if r.get("load_average") is not None]
    machine = f"{DEV}, load average {span(loads, 1)}" if loads else None
    return text, "; ".join(commands), machine


def demos_disk(docs: dict):
    """Bytes on disk and load times of one default run's demonstrations, format version 2 against 3."""
    r = docs["record"]
    mb = lambda b: f"{b / 1e6:,.1f} MB"  # noqa: E731
    head = ["format", "stores", "bytes on disk", "load s (best of 3)", "first load s"]
    rows = [
        ["version 2", "`obs`, `next_obs` in full, uncompressed", mb(r["bytes_v2"]), f"{r['load_v2_s']:.2f}", "—"],
        [
            f"version 3 (`{r['layout']}`)",
            ", ".join(f"`{m}`" for m in r["members"] if m not in ("layout", "meta")),
            f"**{mb(r['bytes_v3'])}**",
            f"{r['load_s']:.2f}",
            f"{r['first_load_s']:.2f}",
        ],
    ]
    text = md_table(head, rows, "llrrr") + (
        f"\n\n{r['scenario']}, N = {r['n_agents']}, K = {r['n_neighbours']}, {r['episodes']} episodes of "
        f"{r['steps']} steps: version 3 is {r['ratio']:.0f}x smaller; its load rebuilds the observations in "
        f"{r['rebuild_s']:.2f} s (compiling that pass: {r['rebuild_compile_s']:.2f} s, in the first load), "
        f"bit-identical: {'yes' if r['bit_identical'] else 'no'}; saving took {r['save_s']:.1f} s."
    )
    machine = f"{DEV}, load average {r['load_average']:.1f}" if r.get("load_average") is not None else DEV
    return text, f"`{r['command']}`", machine


iteration_profile = script("benchmarks/iteration_profile.py")  # its phases and table

# why a phase of the iteration runs below 25 % of the dense-matmul rate (the roofline target)
PHASE_BOUNDS = {
    "env_step": "sequential scan: T = 100 dependent steps of a few elementwise ops on E × N rows (latency)",
    "observation": "neighbour search and features: gathers, sorts and elementwise work, no matmul (memory)",
    "policy_value": "sequential scan: T = 100 dependent passes of [E × N, D] rows, too few to fill a matmul",
    "rollout_other": "sequential scan bookkeeping (resets, keys, the carry): no arithmetic to speak of",
    "relabel": "one pass of g and h over the batch: elementwise-heavy (tanh), memory",
    "gae": "the backward recursion over T = 100 steps: sequential, a few FLOPs per step (latency)",
    "ppo": "[B / 4, 64] matmuls with tanh and Adam passes (memory)",
    "discriminator": "[2048, 64] matmuls with tanh and Adam passes (memory)",
    "host": "Python between chunks: fetching metrics, the divergence guard (no FLOPs)",
}


def profile_records(d: dict) -> dict:
    return {(r["scenario"], r["n_agents"], r["threads"]): r for r in d["records"] if not r.get("error")}


def iteration_profile_table(docs: dict):
    """The phases of one PS-AIRL iteration (benchmarks/iteration_profile.py), before and after the change."""
    after, before = docs["after"], docs["before"]
    a, b = profile_records(after), profile_records(before)
    ms = lambda x: f"{1e3 * x:.1f}"  # noqa: E731
    head = ["scenario", "N", "threads", "E × T", "iteration ms before → after", "discriminator ms before → after"]
    head += ["agent-steps/s after", "speed-up"]
    rows = []
    for key, r in a.items():
        old = b.get(key)
        rows.append(
            [
                *key[:3],
                f"{r['n_envs']} × {r['n_steps']}",
                f"{ms(old['iteration_s']) if old else '–'} → **{ms(r['iteration_s'])}**",
                f"{ms(old['phases']['discriminator']['s']) if old else '–'} → {ms(r['phases']['discriminator']['s'])}",
                kilo(r["agent_steps_per_s"]),
                f"{old['iteration_s'] / r['iteration_s']:.2f}×" if old else "–",
            ]
        )
    roof = []
    for key in sorted(k for k in a if k[1] == 20):
        r = a[key]
        for name in iteration_profile.PHASES:
            ph = r["phases"][name]
            frac = ph["matmul_fraction"]
            ok = frac is not None and frac >= 0.25
            fpb = ph.get("flops_per_byte")
            roof.append(
                [
                    f"{key[0]} {key[2]} thr",
                    name,
                    ms(ph["s"]),
                    f"{100 * ph['share']:.0f} %",
                    "–" if frac is None else f"{100 * frac:.0f} %",
                    "–" if fpb is None else f"{fpb:.1f}",
                    "≥ 25 %" if ok else PHASE_BOUNDS[name],
                ]
            )
    at = lambda s, n, t: a.get((s, n, t), {}).get("agent_steps_per_s")  # noqa: E731
    v10, v20 = at("vicsek", 10, 1), at("vicsek", 20, 2)
    targets = [
        ["one thread, Vicsek N = 10: ≥ 60 k agent-steps/s", "–" if v10 is None else kilo(v10), met((v10 or 0) >= 6e4)],
        ["two threads, Vicsek N = 20: ≥ 200 k", "–" if v20 is None else kilo(v20), met((v20 or 0) >= 2e5)],
    ]
    text = (
        md_table(head, rows, "lrrrrrrr")
        + "\n\nAfter, by phase (ms per iteration, its fraction of the dense-matmul rate measured in the same"
        + " process):\n\n"
        + iteration_profile.table(after["records"]).replace(" x ", " × ")
        + "\n\nThe roofline at N = 20 (after): each phase's FLOP rate against the dense-matmul rate, and what"
        + " bounds it where it is below 25 %:\n\n"
        + md_table(["configuration", "phase", "ms", "share", "vs matmul", "FLOPs / byte", "bound"], roof, "llrrrrl")
        + "\n\n"
        + md_table(["target", "measured", ""], targets, "lll")
    )
    m = after["meta"]
    return text, "`python benchmarks/iteration_profile.py --json PATH --plot PATH`", bench_machine(m)


def bc_budget_screen(docs: dict):
    """The job's BC under each screened budget (experiments/screens/bc_budget_screen.py), per seed."""
    d = docs["screen"]
    by: dict = {}
    for r in d["rows"]:
        by.setdefault(r["setting"], []).append(r)
    head = ["setting", "settings", "seeds", "wall s", "checks", "samples seen (M)", "normalised score"]
    rows = []
    for name, rs in by.items():
        sets = ", ".join(f"{k} {v:g}" for k, v in rs[0]["settings"].items())
        rows.append(
            [
                name,
                sets,
                ", ".join(str(r["seed"]) for r in rs),
                span([r["wall_s"] for r in rs], 1),
                span([r["epochs_run"] for r in rs], 0),
                span([r["samples_seen"] / 1e6 for r in rs], 1),
                span([r["normalised"] for r in rs], 3),
            ]
        )
    n = d["rows"][0]["agents"]
    text = md_table(head, rows, "llrrrrr") + f"\n\nVicsek N = {n}, {d['demos']} rule-expert demonstrations per seed."
    cmd = f"`python experiments/screens/bc_budget_screen.py --out FILE --agents {n} --seeds 0,1,2`"
    return text, cmd, DEV + ", nothing else running"


def tracks_reward_from(docs: dict):
    """PS-PPO on a fish recording's learned g at several group sizes (psairl_jax/tracks_reward_from.py), one row per
    run: the mean normalised distance to the held-out recording (at its own N), polarisation and milling, g's shift."""
    runs = sorted((r for _, r in docs["runs"]), key=lambda r: (r["agents"], r["seed"]))
    methods = ("ppo_on_learned_g", "ps_airl", "vicsek", "random")
    short = {"ppo_on_learned_g": "PS-PPO on g", "ps_airl": "PS-AIRL", "vicsek": "Vicsek", "random": "random"}
    body = []
    for r in runs:
        d, means, g = r["mean_normalised_distance"], r["statistics_means"], r["learned_reward"]
        dist = " / ".join(num(d[m], 2) for m in methods) if d else "no recording at this N"
        stat = lambda k, means=means: " / ".join(num(means[m][k], 2) for m in (*methods, "recording"))  # noqa: E731
        flag = {True: "**exploited**", False: "no", None: "n/a"}[r["exploited"]]
        body.append(
            [
                r["agents"],
                r["seed"],
                dist,
                stat("polarisation"),
                stat("milling"),
                " / ".join(num(g[m]["shift"], 2) for m in methods),
                flag,
            ]
        )
    head = [
        "N",
        "seed",
        "distance: " + " / ".join(short[m] for m in methods),
        "polarisation (… / recording)",
        "milling (… / recording)",
        "g shift (demo stds)",
        "g exploited",
    ]
    src = runs[0]["reward_from"]
    text = md_table(head, body, "rrlllll") + (
        f"\n\nThe reward of seed {src['source_seed']} of a tracks run on `{os.path.basename(src['data'])}` "
        f"({src['source_agents']} fish, `python -m psairl_jax.run --scenario tracks --data FILE --seeds 1`, shipped "
        "settings). Distance: mean normalised Wasserstein distance to the held-out recording (random = 1, lower is "
        "better), only at the recording's N. The statistics columns list the methods in the distance column's order, "
        "then the recording's (at its own N)."
    )
    agents = ",".join(str(a) for a in sorted({r["agents"] for r in runs}))
    cmd = f"`python -m psairl_jax.run --scenario tracks --reward-from RUN --agents N --seed S` for N in {agents}"
    return text, cmd, None


def penalty_skip(docs: dict):
    """The discriminator update with the penalty skipped and computed (benchmarks/penalty_skip.py)."""
    d = docs["report"]
    head = ["scenario", "N", "threads", "disc steps × batch", "penalty computed ms", "skipped ms", "saved"]
    rows = [
        [
            r["scenario"],
            r["n_agents"],
            r["threads"],
            f"{r['disc_steps']} × {r['disc_batch']} + {r['disc_batch']}",
            f"{1e3 * r['on_s']:.1f}",
            f"{1e3 * r['off_s']:.1f}",
            f"**{100 * r['saving']:.0f} %**",
        ]
        for r in d["records"]
    ]
    return md_table(head, rows, "lrrrrrr"), f"`{d['meta']['command']}`", bench_machine(d["meta"])


def first_run(docs: dict):
    """The main command's first run from a cold and a warm compilation cache (benchmarks/first_run.py)."""
    d = docs["report"]
    head = [
        "command",
        "cache",
        "wall s",
        "stages s",
        "of which PS-AIRL compile s",
        "written",
        "normalised PS-AIRL / BC",
    ]
    rows = []
    for r in d["records"]:
        t = r["timings_s"] or {}
        stages = ", ".join(
            f"{k.replace('_', ' ')} {v:.0f}" for k, v in t.items() if k != "total" and "compile" not in k
        )
        norm = r.get("normalised") or {}
        scores = " / ".join("–" if norm.get(k) is None else f"{norm[k]:.2f}" for k in ("ps_airl", "bc"))
        rows.append(
            [
                f"`{' '.join(r['args'])}`",
                r["cache"],
                f"**{r['wall_s']:.0f}**",
                stages,
                f"{t.get('ps_airl_compile', 0.0):.1f}",
                f"{r['written_bytes'] / 1e6:,.1f} MB",
                scores,
            ]
        )
    return md_table(head, rows, "llrlrrr"), f"`{d['meta']['command']}`", bench_machine(d["meta"])


def peer_throughput(docs: dict):
    """PS-AIRL's training agent-steps/s beside the imitation + SB3 peer's (benchmarks/peer_throughput.py)."""
    d = docs["report"]
    best, ratio = d["best_agent_steps_per_s"], d["ratio_to_peer"]
    label = {
        "peer_peer": "imitation 1.0.1 AIRL + SB3 PPO (PyTorch, 2 threads)",
        "ours_shipped": "psairl_jax PS-AIRL, the job's configuration",
        "ours_peer_shape": "psairl_jax PS-AIRL, the peer's iteration",
    }
    shape = {}
    for r in d["records"]:
        key = f"{r['side']}_{r['shape']}"
        disc = f"{r.get('disc_steps', '–')} × {r.get('disc_batch', '–')} + {r.get('disc_batch', '–')}"
        shape[key] = f"{r['n_envs']} × {r['n_steps']}, disc {disc}"
    rows = [
        [
            label[k],
            shape.get(k, "–"),
            "skipped" if best[k] is None else kilo(best[k]),
            "–" if k == "peer_peer" or ratio.get(k) is None else f"**{ratio[k]:.1f}×**",
        ]
        for k in ("peer_peer", "ours_shipped", "ours_peer_shape")
        if k in best
    ]
    head = ["trainer", "E × T, discriminator steps × batch", "agent-steps/s (best of rounds)", "vs the peer"]
    text = md_table(head, rows, "llrr") + (
        f"\n\nVicsek N = {d['meta']['n_agents']}, {d['meta']['rounds']} round(s), the three measured in turn."
    )
    return text, f"`{d['meta']['command']}`", bench_machine(d["meta"])


def mutation_score(docs: dict):
    """The seeded mutation sample (tools/mutation_sample.py): caught per module, first run and latest."""
    r = docs["report"]
    head = ["module", "mutated", "caught", "survivors"]
    rows = []
    for key, m in r["modules"].items():
        caught, n = m["after"]
        rows.append([f"`{key}`", m["scope"], f"{caught}/{n}", str(n - caught)])
    before, after = r["score"]["before"], r["score"]["after"]
    rows.append(
        [
            "**all**",
            r["sample"],
            f"**{after[0]}/{after[1]} ({r['score']['after_percent']:.1f} %)**",
            str(after[1] - after[0]),
        ]
    )
    verdicts = {}
    for s in r["survivors"]:
        kind = s["verdict"].split(":")[0] if s["verdict"].startswith("equivalent") else s["verdict"]
        kind = "gaps now killed by a new test" if kind.startswith("gap, now killed") else kind
        verdicts[kind] = verdicts.get(kind, 0) + 1
    text = md_table(head, rows, "lllr") + (
        f"\n\nCaught: killed or timed out (mutmut's counting). First run of each mutant: {before[0]}/{before[1]}; "
        "the survivors' verdicts: " + (", ".join(f"{n} {v}" for v, n in sorted(verdicts.items())) or "none") + "."
    )
    return text, f"`python tools/mutation_sample.py --run` ({r['tool']})", r["machine"]


def thread_policy_table(docs: dict):
    d = docs["thread_policy"]
    best = {(b["mode"], b["config"]): b["agent_steps_per_s"] for b in d["best"]}
    return thread_policy.table(best), f"`{d['meta']['command']}`", bench_machine(d["meta"])


def scaling_tables(docs: dict):
    d = docs["scaling"]
    return scaling.markdown(d["records"], d["meta"]).strip(), f"`{d['meta']['command']}`", bench_machine(d["meta"])


# --- the paper grid and the experiments (docs/results.md) ------------------------------------------------


cell_index = lambda cells: {(c["scenario"], c["agents"], c["demos"], c["algo"]): c for c in cells}


def seeds_normalised(cells: dict, n: int, m: int, scenario: str = "vicsek") -> list[float]:
    """PS-AIRL's seed means at (scenario, N, M), normalised by the cell's expert and random means."""
    e, r = cells[(scenario, n, None, "expert")]["mean"], cells[(scenario, n, None, "random")]["mean"]
    return [(x - r) / (e - r) for x in cells[(scenario, n, m, "ps-airl")]["seed_means"]]


def paper_ms(cells: dict, scenario: str = "vicsek") -> dict:
    """{M: [N]} of the scenario's PS-AIRL cells."""
    out: dict = {}
    for scen, n, m, algo in sorted(cells, key=lambda k: (k[2] or 0, k[1])):
        if scen == scenario and algo == "ps-airl":
            out.setdefault(m, []).append(n)
    return out


def processes(timings: dict) -> list[tuple[list[int], dict]]:
    """paper_tables.py's timings.json: ([N], {wall_s, cpu_s}) of each invocation: `<p>_this_invocation` with its
    `<p>_<scenario>_N<n>` groups where several processes ran side by side, else the one `this_invocation`."""
    procs = sorted(k[: -len("_this_invocation")] for k in timings if k.endswith("_this_invocation"))
    if not procs:
        return [(sorted(int(k.rsplit("N", 1)[1]) for k in timings if "_N" in k), timings["this_invocation"])]
    return [
        (
            sorted(int(k.rsplit("N", 1)[1]) for k in timings if k.startswith(p + "_") and "_N" in k),
            timings[p + "_this_invocation"],
        )
        for p in procs
    ]


def group_runs(timings: dict) -> list[tuple[int, float, list | None]]:
    """(N, wall s, the M it computed or None) of every recorded run of a (scenario, N) group of a
    one-process timings.json, the earlier runs whose cells still stand included; [] without them."""
    runs = [(int(k.rsplit("N", 1)[1]), g) for k, g in timings.items() if "_N" in k and "total" in g]
    runs += [(int(k.rsplit("N", 1)[1]), g) for k, gs in timings.get("earlier", {}).items() for g in gs]
    return sorted((n, g["total"]["wall_s"], g.get("demos_run")) for n, g in runs)


def wall_line(timings: dict) -> str:
    procs = processes(timings)
    runs = group_runs(timings) if len(procs) == 1 else []
    if runs:
        ms = lambda d: f" (M = {', '.join(map(str, d))})" if d else ""  # noqa: E731
        parts = [f"N = {n}{ms(d)} {w:,.0f} s" for n, w, d in runs]
        return (
            f"Wall time, one (scenario, N) group after another on the batching engine's worker processes: "
            f"{'; '.join(parts)}; {sum(w for _, w, _ in runs):,.0f} s in all."
        )
    if len(procs) == 1:
        ((ns, t),) = procs
        return (
            f"Wall time: {t['wall_s']:,.0f} s in one process (N = {', '.join(map(str, ns))}) on the batching "
            f"engine's worker processes; {t['cpu_s']:,.0f} CPU-s in the main process (the workers' not counted)."
        )
    parts = [f"{t['wall_s']:,.0f} s (N = {', '.join(map(str, ns))}; {t['cpu_s']:,.0f} s CPU)" for ns, t in procs]
    return (
        f"Wall time: the {len(procs)} processes took {' and '.join(parts)} side by side, "
        f"{sum(t['cpu_s'] for _, t in procs):,.0f} CPU-s in all."
    )


def paper_table(docs: dict, scenario: str):
    """Table I (rendezvous) or II (Vicsek): one table per M, the seeds normalised, and the command."""
    cells, out = cell_index(docs["cells"]), []
    c = lambda n, m, algo: cells[(scenario, n, m, algo)]
    ms = paper_ms(cells, scenario)
    for m, ns in ms.items():
        rows = [
            [
                n,
                pm(c(n, None, "expert")["mean"], c(n, None, "expert")["std"]),
                pm(c(n, None, "random")["mean"], c(n, None, "random")["std"]),
                pm(c(n, m, "ps-airl")["mean"], c(n, m, "ps-airl")["std"]),
                f"**{c(n, m, 'ps-airl')['normalised']:.3f}**",
                ", ".join(f"{x:.3f}" for x in seeds_normalised(cells, n, m, scenario)),
                pm(c(n, m, "bc")["mean"], c(n, m, "bc")["std"]),
                f"{c(n, m, 'bc')['normalised']:.3f}",
            ]
            for n in ns
        ]
        head = ["N", "expert", "random", f"PS-AIRL (M = {m})", "normalised", "seeds (normalised)", "BC", "normalised"]
        out.append(md_table(head, rows, "rlllllll"))
    out.append(wall_line(docs["timings"]))
    cell, join = docs["cells"][0], lambda xs: ",".join(str(x) for x in sorted(xs))
    command = (
        f"python experiments/paper_tables.py --scenarios {scenario} --profile "
        f"{cell['settings']['profile']} --demos {join(ms)} --seeds {cell['seeds']} --agents "
        f"{join({k[1] for k in cells if k[0] == scenario})}"
        + "".join(f" --set {k}={json.dumps(v)}" for k, v in cell["settings"].get("overrides", {}).items())
    )
    return (
        "\n\n".join(out),
        f"`{command}`" + (", in the processes above" if len(processes(docs["timings"])) > 1 else ""),
        None,
    )


table1 = lambda docs: paper_table(docs, "rendezvous")  # noqa: E731
table2 = lambda docs: paper_table(docs, "vicsek")  # noqa: E731


def reward_transfer(docs: dict):
    d = docs["transfer"]
    rows = sorted(d["rows"], key=lambda r: (r["density_factor"], r["agents"]))
    ref = lambda r, k: pm(r[k]["mean"], r[k]["std"])
    norm = lambda r, k: f"{r[k]['normalised']:.2f} ({ref(r, k)})"

    def seeds(r, k):  # each seed's mean, normalised by the row's expert and random means
        lo, hi = r["random"]["mean"], r["expert"]["mean"]
        return " / ".join(f"{(x - lo) / (hi - lo):.2f}" for x in r[k]["seed_means"])

    body = [
        [
            r["agents"],
            r["density_factor"],
            ref(r, "expert"),
            ref(r, "random"),
            norm(r, "ps_airl_transferred"),
            norm(r, "bc_transferred"),
            norm(r, "ppo_on_learned_g"),
            seeds(r, "ppo_on_learned_g"),
        ]
        for r in rows
    ]
    head = [
        "N",
        "density ×",
        "expert",
        "random",
        "PS-AIRL transferred",
        "BC transferred",
        "PS-PPO on the learned reward",
        "PS-PPO per seed",
    ]
    commands, sums = [], []
    for k in sorted({r["density_factor"] for r in rows}):
        at = [r for r in rows if r["density_factor"] == k]
        agents = ",".join(str(r["agents"]) for r in at)
        commands.append(f"`python experiments/reward_transfer.py --eval-agents {agents} --densities {k}`")
        wall, cpu = (sum(r["timings"][t] for r in at) for t in ("wall_s", "cpu_s"))
        sums.append(f"{wall:,.0f} s wall ({cpu:,.0f} s CPU) at density × {k}")
    s = d["settings"]
    text = md_table(head, body, "rrllllll") + (
        f"\n\nLearned at N = {s['train_agents']} from {s['demos']} demonstrations, {s['seeds']} seeds; re-training "
        f"budget {rows[0]['retrain_budget']:,} agent-steps. The rows' timings add up to {' and '.join(sums)}."
    )
    return text, "; ".join(commands), None


def reward_transfer_rendezvous(docs: dict):
    """The rendezvous transfer (experiments/reward_transfer.py --scenario rendezvous): every policy normalised by
    the scripted controller at N, and PS-PPO on the learned reward as a share of PS-PPO on the true one."""
    d = docs["transfer"]
    rows = sorted(d["rows"], key=lambda r: r["agents"])
    raw = lambda r, k: pm(r[k]["mean"], r[k]["std"])  # noqa: E731
    norm = lambda r, k: f"{r[k]['normalised']:.2f} ({raw(r, k)})"  # noqa: E731
    body = [
        [
            r["agents"],
            raw(r, "expert"),
            raw(r, "random"),
            norm(r, "ppo_on_true_reward"),
            norm(r, "ps_airl_transferred"),
            norm(r, "bc_transferred"),
            norm(r, "ppo_on_learned_g"),
            f"**{r['of_true_reward_expert']['mean']:.2f}**",
            " / ".join(f"{x:.2f}" for x in r["of_true_reward_expert"]["seeds"]),
        ]
        for r in rows
    ]
    head = [
        "N",
        "scripted",
        "random",
        "PS-PPO on the true reward",
        "PS-AIRL transferred",
        "BC transferred",
        "PS-PPO on the learned g",
        "learned g / true reward",
        "per seed",
    ]
    s = d["settings"]
    wall, cpu = (sum(r["timings"][t] for r in rows) for t in ("wall_s", "cpu_s"))
    text = md_table(head, body, "rllllllrl") + (
        f"\n\nLearned at N = {s['train_agents']} from {s['demos']} PS-PPO-expert demonstrations, seeds "
        f"{s['first_seed']}–{s['first_seed'] + s['seeds'] - 1}; re-training budget {rows[0]['retrain_budget']:,} "
        f"agent-steps, the same for PS-PPO on the true reward. The rows' timings add up to {wall:,.0f} s wall "
        f"({cpu:,.0f} s CPU)."
    )
    agents = ",".join(str(r["agents"]) for r in rows)
    cmd = f"`python experiments/reward_transfer.py --scenario rendezvous --eval-agents {agents} --densities 1`"
    return text, cmd, None


def transfer_headline(docs: dict):
    """README: PS-PPO trained at N on the reward learned at N = 10, both scenarios, at the training density."""

    def cells(rows, share):
        at = {r["agents"]: r for r in rows if r["density_factor"] == 1}
        return [share(at[n]) if n in at else "" for n in (10, 20, 50, 100)]

    def vicsek(r):
        lo, hi = r["random"]["mean"], r["expert"]["mean"]
        seeds = [(x - lo) / (hi - lo) for x in r["ppo_on_learned_g"]["seed_means"]]
        return f"{r['ppo_on_learned_g']['normalised']:.2f} (seeds {span(seeds, 2)})"

    def rendezvous(r):
        o = r["of_true_reward_expert"]
        return f"{o['mean']:.2f} (seeds {span(o['seeds'], 2)})"

    body = [
        ["Vicsek", "the rule expert", *cells(docs["vicsek"]["rows"], vicsek)],
        ["rendezvous", "PS-PPO on the true reward", *cells(docs["rendezvous"]["rows"], rendezvous)],
    ]
    text = md_table(["scenario", "reference (1)", "N = 10", "N = 20", "N = 50", "N = 100"], body, "llllll") + (
        "\n\nPS-PPO trained from scratch at N on the frozen reward g learned at N = 10 (training density, 5 seeds), "
        "normalised between random (0) and the expert at that N (1). At N = 100 PS-PPO on rendezvous's true reward "
        "itself fails at this budget, hence a share above 1 ([docs/results.md](docs/results.md))."
    )
    return text, None, None


def tracks_consistency(docs: dict):
    """Each recording stepped by the arena with its own actions (experiments/screens/tracks_consistency.py)."""
    rows = docs["report"]["rows"]
    body = [
        [
            r["data"],
            r["individuals"],
            f"{r['transitions']:,}",
            "body lengths" if r["units"] == "body_length" else "pixels",
            f"{r['position_error']['median']:.1e}",
            num(r["position_error"]["p99"], 3),
            f"{100 * r['position_error']['share_above_0.01']:.1f} %",
            f"{100 * r['action_box_clipped_share']:.1f} %",
            f"{r['next_observation']['own_speed_turn_p90_abs_difference']:.0e}",
            f"{r['next_observation']['neighbour_median_abs_difference']:.0e}",
        ]
        for r in rows
    ]
    head = [
        "recording",
        "N",
        "transitions",
        "units",
        "position error: median",
        "99th pct",
        "> 0.01",
        "actions clipped by the box",
        "next obs: own (90th pct)",
        "neighbours (median)",
    ]
    files = " ".join(f"--data {r['data']}" for r in rows)
    cmd = f"`python experiments/screens/tracks_consistency.py {files} --out FILE` (fish100: `@32`, its frame rate)"
    return md_table(head, body, "lrrlrrrrrr"), cmd, None


def tracks_scaling_table(docs: dict):
    """The synthetic schools' data-scaling cells (experiments/tracks_scaling.py), as its own scaling.md shows them."""
    d = docs["scaling"]
    rows = d["rows"]
    text = tracks_scaling.markdown(rows).rstrip()
    zones = tracks_scaling.zones_markdown(d.get("reward_zones", [])).rstrip()
    cells = sorted({(r["model"], r["animals"], r["frames"]) for r in rows})
    models = ",".join(dict.fromkeys(c[0] for c in cells))
    animals = ",".join(str(a) for a in sorted({c[1] for c in cells}))
    frames = ",".join(str(f) for f in sorted({c[2] for c in cells}))
    cmd = (
        f"`python experiments/tracks_scaling.py --out experiments/results/tracks/scaling --models {models} "
        f"--animals {animals} --frames {frames} --seeds 3`"
    )
    return text + ("\n\n" + zones if zones else ""), cmd, None


def retrain_screen(docs: dict):
    """PS-PPO re-trained from scratch on the learned Vicsek reward, one row per screened setting."""
    cell = lambda r, k: " / ".join(f"{v:.2f}" for v in r[k]) if k in r else "–"  # noqa: E731
    opts = lambda d: ", ".join(f"{k}={json.dumps(v)}" for k, v in d.items()) or "shipped"  # noqa: E731
    body = [
        [
            opts(r["airl_set"]),
            opts(r["retrain_set"]),
            f"{r['retrain_budget'] / 1e6:.1f} M",
            cell(r, "ps_airl"),
            cell(r, "true"),
            cell(r, "g"),
            cell(r, "f"),
        ]
        for r in docs["rows"]
    ]
    head = [
        "PS-AIRL options",
        "PS-PPO settings",
        "PS-PPO budget",
        "PS-AIRL policy",
        "PPO on the true reward",
        "PPO on learned g",
        "PPO on learned f",
    ]
    machines = sorted({r["machine"] for r in docs["rows"] if r.get("machine")})
    command = (
        "`python experiments/retrain_screen.py --out FILE --airl-set A --retrain-set R --retrain-budget B` "
        "(normalised per seed, seeds 0, 1, 2)"
    )
    return md_table(head, body, "lllllll"), command, "; ".join(machines) or None


def experiment_targets(docs: dict):
    """The experiments' targets, met or not, from the files of the tables that measure them."""
    cells, yes, rows = cell_index(docs["cells"]), lambda ok: "yes" if ok else "**no**", []
    ms = paper_ms(cells)
    for m, ns in ms.items():
        norm = [cells[("vicsek", n, m, "ps-airl")]["normalised"] for n in ns]
        seeds = [x for n in ns for x in seeds_normalised(cells, n, m)]
        diff = [p - cells[("vicsek", n, m, "bc")]["normalised"] for n, p in zip(ns, norm, strict=True)]
        rest = ", ".join(str(x) for x in (50, 80, 100, 150) if x not in ms)
        rows.append(
            [
                "Table II, shipped defaults: every cell ≥ 0.95, no seed < 0.85, ≤ 0.02 below BC",
                f"M = {m}, N = {ns[0]}–{ns[-1]}, {cells[('vicsek', ns[0], m, 'ps-airl')]['seeds']} seeds: "
                f"{span(norm, 2)}, lowest seed {min(seeds):.2f}, PS-AIRL − BC = "
                + " / ".join(num(x, 3) if x < 0 else f"+{x:.3f}" for x in diff),
                f"{yes(min(norm) >= 0.95 and min(seeds) >= 0.85 and min(diff) >= -0.02)} at M = {m}"
                + (f"; M = {rest} not re-measured" if rest else ""),
            ]
        )
    t1 = cell_index(docs["table1"])
    ms1 = paper_ms(t1, "rendezvous")
    rest = ", ".join(str(x) for x in (50, 80, 100, 150) if x not in ms1)
    for m, ns in ms1.items():
        norm = [t1[("rendezvous", n, m, "ps-airl")]["normalised"] for n in ns]
        seeds = [x for n in ns for x in seeds_normalised(t1, n, m, "rendezvous")]
        diff = [p - t1[("rendezvous", n, m, "bc")]["normalised"] for n, p in zip(ns, norm, strict=True)]
        gaps = " / ".join(num(x, 3) if x < 0 else f"+{x:.3f}" for x in diff)
        rows.append(
            [
                "Table I ≥ 0.95 in every cell",
                f"M = {m}, N = {ns[0]}–{ns[-1]}, "
                f"{t1[('rendezvous', ns[0], m, 'ps-airl')]['seeds']} seeds: {span(norm, 2)}, lowest seed "
                f"{min(seeds):.2f}, PS-AIRL − BC = {gaps}",
                f"{yes(min(norm) >= 0.95)} at M = {m}" + (f"; M = {rest} not re-measured" if rest else ""),
            ]
        )
    parts, total = [], 0.0
    for name, key, ms_of in (("Table II", "timings", ms), ("Table I", "timings1", ms1)):
        procs, runs = processes(docs[key]), group_runs(docs[key])
        if len(procs) == 1 and runs:  # the groups' runs that wrote the cells, one after another
            wall = sum(w for _, w, _ in runs)
            total += wall
            parts.append(f"{name} (M = {', '.join(map(str, ms_of))}) {wall:,.0f} s ({len(runs)} group runs)")
            continue
        total += max(t["wall_s"] for _, t in procs)  # processes side by side: the longest
        how = f"{len(procs)} processes side by side" if len(procs) > 1 else "one process"
        parts.append(
            f"{name} (M = {', '.join(map(str, ms_of))}) "
            + " and ".join(f"{t['wall_s']:,.0f} s" for _, t in procs)
            + f" ({how})"
        )
    rows.append(
        [
            "whole grid (both tables, 5 seeds) ≤ 30 min",
            "wall of the runs that wrote the cells: " + "; ".join(parts) + f"; {total:,.0f} s in all",
            yes(total <= 1800),
        ]
    )
    for what, key in (
        ("`run --scenario vicsek --agents N --seed S` ≥ 0.9 for every seed", "seeds"),
        ("Vicsek N = 50 and 100 at the training density ≥ 0.9", "large"),
    ):
        norms = seed_norms(docs[key])
        rows.append(
            [
                what,
                ", ".join(f"{span(v.values())} (N = {n})" for n, v in sorted(norms.items()))
                + f", seeds {min(min(v) for v in norms.values())}–{max(max(v) for v in norms.values())} "
                "(below)",
                yes(lowest(norms)[0] >= 0.9),
            ]
        )
    low = min(docs["experts"], key=lambda r: r["norm"])
    rows.append(
        [
            "rendezvous PS-PPO expert ≥ 0.9 of scripted on every seed, N = 5…20",
            f"lowest {low['norm']:.3f} (N = {low['N']}, seed {low['seed']}) (below)",
            yes(low["norm"] >= 0.9),
        ]
    )
    tr = {(r["agents"], r["density_factor"]): r for r in docs["transfer"]["rows"]}
    g = tr[(10, 1)]["ppo_on_learned_g"]["normalised"]
    rows.append(
        [
            "a policy re-trained on the learned Vicsek reward ≥ 0.9",
            f"{g:.2f} (g, N = 10, {docs['transfer']['settings']['seeds']} seeds; the transfer table below)",
            yes(g >= 0.9),
        ]
    )
    far = [tr[(n, 1)] for n in (50, 100)]
    at = lambda k: ", ".join(f"{r[k]['normalised']:.2f}" for r in far)

    def lowest_seed(r, k):  # the lowest seed mean, normalised by the row's expert and random means
        lo, hi = r["random"]["mean"], r["expert"]["mean"]
        return (min(r[k]["seed_means"]) - lo) / (hi - lo)

    low = ", ".join(f"{lowest_seed(r, 'ppo_on_learned_g'):.2f}" for r in far)
    mean_met = min(r["ppo_on_learned_g"]["normalised"] for r in far) >= 0.8
    every = min(lowest_seed(r, "ppo_on_learned_g") for r in far) >= 0.8
    rows.append(
        [
            "transfer via the learned reward ≥ 0.8 at N = 50, 100 (training density)",
            f"{at('ppo_on_learned_g')}, lowest seed {low} (transferred PS-AIRL policy: "
            f"{at('ps_airl_transferred')}; BC {at('bc_transferred')})",
            "yes" if every else ("on the mean, not on every seed" if mean_met else "**no**"),
        ]
    )
    return md_table(["target", "measured", "met?"], rows, "lll"), None, None


def paper_headline(docs: dict):
    """README's one table: PS-AIRL and BC against the paper's Tables I and II, as ranges over the grid's cells."""
    rows, grids = [], []
    for scenario, name, key in (
        ("rendezvous", "Table I (rendezvous)", "table1"),
        ("vicsek", "Table II (Vicsek)", "table2"),
    ):
        cells, paper, frac = cell_index(docs[key]), compare_paper.PAPER[scenario], compare_paper.expert_fraction
        grid = [(n, m) for m, ns in paper_ms(cells, scenario).items() for n in ns]
        expert = {n: cells[(scenario, n, None, "expert")]["mean"] for n, _ in grid}
        for algo, label in (("ps-airl", "PS-AIRL"), ("bc", "BC")):
            theirs = [
                frac(scenario, paper[n][algo][compare_paper.DEMOS.index(m)][0], paper[n]["expert"][0]) for n, m in grid
            ]
            ours = [frac(scenario, cells[(scenario, n, m, algo)]["mean"], expert[n]) for n, m in grid]
            norm = [cells[(scenario, n, m, algo)]["normalised"] for n, m in grid]
            rows.append([name, label, span(theirs, 2), f"**{span(ours, 2)}**", span(norm, 3)])
        ns, ms = (", ".join(str(x) for x in sorted({g[i] for g in grid})) for i in (0, 1))
        seeds = ", ".join(str(s) for s in sorted({c["seeds"] for c in docs[key] if c["algo"] == "ps-airl"}))
        grids.append((name.split(" (")[0], f"N = {ns} × M = {ms}, {seeds} seeds per cell"))
    head = [
        "",
        "learner",
        "paper: share of the expert's score",
        "ours: share of the expert's score",
        "ours: normalised",
    ]
    text = md_table(head, rows, "llrrr") + (
        "\n\nRanges over the cells of "
        + (
            f"each table ({grids[0][1]})"
            if len({g for _, g in grids}) == 1
            else "; ".join(f"{t} ({g})" for t, g in grids)
        )
        + ", with the shipped defaults. Share of the expert's "
        "score: score / expert for Vicsek, expert / score for rendezvous (returns are negative), as "
        "`experiments/compare_paper.py` computes it; the paper reports no random baseline, so only ours is also "
        "normalised (random 0, expert 1)."
    )
    return text, None, None


def policy_step_screen(docs: dict):
    """PS-AIRL's warm start, final score and post-freeze fall per (settings, N), one column per seed."""
    groups: dict = {}
    for r in docs["rows"]:
        groups.setdefault((json.dumps(r["overrides"], sort_keys=True), r["n"]), []).append(r)
    label = lambda o: ", ".join(f"`{k}={json.dumps(v)}`" for k, v in json.loads(o).items()) or "shipped defaults"
    seeds = sorted({r["seed"] for r in docs["rows"]})
    cols = lambda rs, k: " / ".join(f"{r[k]:.2f}" for r in sorted(rs, key=lambda r: r["seed"]))  # noqa: E731
    body = [
        [label(o), n, cols(rs, "warm"), cols(rs, "final"), cols(rs, "min_order_after_freeze")]
        for (o, n), rs in sorted(groups.items(), key=lambda kv: (kv[0][0] != "{}", kv[0]))
    ]
    seed_span = f"seeds {seeds[0]}–{seeds[-1]}"
    head = [
        "settings",
        "N",
        f"warm start ({seed_span})",
        f"final ({seed_span})",
        "lowest rollout order after the freeze",
    ]
    commands = []
    for o in dict.fromkeys(o for o, _ in sorted(groups, key=lambda k: (k[0] != "{}", k))):
        sets = "".join(f" --set {k}={json.dumps(v)}" for k, v in json.loads(o).items())
        commands.append(
            f"`python experiments/screens/policy_step_screen.py --agents N --seeds {','.join(map(str, seeds))}"
            f"{sets} --out FILE`"
        )
    return md_table(head, body, "lrlll"), "; ".join(commands), None


def reward_recovery(docs: dict):
    """PS-AIRL's policy and PS-PPO re-trained from scratch on the frozen learned g and f, normalised."""
    body = [
        [
            r["scenario"],
            r["agents"],
            r["demos"],
            r["seeds"],
            f"{r['ps_airl']['normalised']:.2f}",
            f"**{r['retrain']['g']['normalised']:.2f}**",
            f"**{r['retrain']['f']['normalised']:.2f}**",
            f"{r['retrain']['budget']:,}",
        ]
        for r in docs["rows"]
    ]
    head = [
        "scenario",
        "N",
        "M",
        "seeds",
        "PS-AIRL policy",
        "PPO on learned g",
        "PPO on learned f",
        "re-training agent-steps",
    ]
    command = "`python experiments/reward_recovery.py --out experiments/results/reward_recovery --profile pipeline`"
    return md_table(head, body, "lrrrrrrr"), command, None


def tracks_screen_table(docs: dict):
    """The tracks screen's rows, as `tracks_screen.py --summary` prints them."""
    text = tracks_screen.summary(os.path.join(ROOT, TRACKS_SCREEN))
    recs = sorted({r["recording"] for r in docs["rows"]})
    command = (
        f"`python experiments/screens/tracks_screen.py --recording {'|'.join(recs)} --seeds 2 --out {TRACKS_SCREEN} "
        "--setting NAME JSON`"
    )
    return text, command, None


def ablations(docs: dict):
    """The ablation runs of docs/method.md beside the shipped defaults' runs of the same N and seed."""
    runs = docs["runs"]
    pairs = {(r["agents"], r["seed"]) for _, r in runs}
    shipped = [(p, r) for p, r in docs["shipped"] if (r["agents"], r["seed"]) in pairs]
    body = []
    for path, r in sorted(runs + shipped, key=lambda pr: (pr[1]["agents"], pr[1]["seed"], pr[0] not in dict(shipped))):
        a = r["config"]["ps_airl"]
        body.append(
            [
                r["agents"],
                r["seed"],
                "shipped defaults" if (path, r) in shipped else f"`{os.path.basename(os.path.dirname(path))}/`",
                a["action_likelihood"],
                a["bc_warm_start"],
                a["policy_freeze"],
                f"`{json.dumps(r['config']['job']['airl_overrides'], sort_keys=True)}`",
                f"**{r['normalised']['ps_airl']:.3f}**",
            ]
        )
    head = ["N", "seed", "run", "likelihood", "BC warm start", "freeze", "the file C", "PS-AIRL normalised"]
    return md_table(head, body, "rrllrrll"), one_command(runs + shipped, {"agents": "N", "seed": "S"}), None


def grid_runs(docs: dict):
    """Runs of the paper grid re-trained alone (grid_run_metrics.py): the policy's largest step and the score."""
    body, commands = [], []
    for _, r in sorted(docs["runs"], key=lambda pr: (pr[1]["agents"], pr[1]["demos"], pr[1]["seed"], pr[0])):
        its = r["iterations"]
        top = max(its, key=lambda i: i["approx_kl"])
        first = next(i for i in its if i["iteration"] == r["policy_freeze"] + 1)
        sets = "".join(f" --set {k}={json.dumps(v)}" for k, v in r["overrides"].items())
        body.append(
            [
                r["agents"],
                r["demos"],
                r["seed"],
                ", ".join(f"`{k}={json.dumps(v)}`" for k, v in r["overrides"].items()) or "no `--set`",
                f"{first['approx_kl']:.2f}",
                f"{top['approx_kl']:.2f} (iteration {top['iteration']})",
                f"{r['score']:.2f}",
                f"**{num(r['normalised'], 3)}**",
            ]
        )
        commands.append(sets)
    head = ["N", "M", "seed", "settings", "KL, first unfrozen iteration", "largest KL", "score", "normalised"]
    command = (
        "`python experiments/screens/grid_run_metrics.py --agents N --demos M --seed S --out FILE` with "
        + ", ".join(dict.fromkeys(f"`{c.strip()}`" if c else "no `--set`" for c in commands))
    )
    return md_table(head, body, "rrrlrrrr"), command, None


def time_to_score_variants(docs: dict):
    """The time-to-score runs of other settings, one file each, as the main table renders them."""
    return time_to_score({"records": [rec for _, d in docs["runs"] for rec in d]})


# --- the tables, their files and the command line ------------------------------------------------------

R, RES, TR, SW, BR = "README.md", "docs/results.md", "docs/tracks.md", "docs/sweeps.md", "benchmarks/README.md"
B, E = "benchmarks/results/", "experiments/results/"
TRACKS_SCREEN = E + "tracks/screen.jsonl"
TABLES = {  # name: (the file it is in, {key: a file (its JSON) or a glob ([(path, JSON)])}, render function)
    "paper_headline": (
        R,
        {"table1": E + "paper_tables_rendezvous/cells.json", "table2": E + "paper_tables/cells.json"},
        paper_headline,
    ),
    "tracks": (TR, {"runs": E + "tracks/*/results.json"}, tracks),
    "tracks_screen": (TR, {"rows": TRACKS_SCREEN}, tracks_screen_table),
    "sweep_speedup": (SW, {"runs": B + "sweep_speedup*.json"}, sweep_speedup),
    "main_results": (
        RES,
        {"rendezvous": E + "main_rendezvous/results.json", "vicsek": E + "main_vicsek/results.json"},
        main_results,
    ),
    "vicsek_seeds": (RES, {"runs": E + "main_vicsek_seeds/*.json"}, vicsek_seeds),
    "ablations": (
        "docs/method.md",
        {"runs": E + "ablations/*/*.json", "shipped": E + "main_vicsek_seeds/*.json"},
        ablations,
    ),
    "vicsek_large_n": (RES, {"runs": E + "main_vicsek_large_n/*.json"}, vicsek_large_n),
    "expert_seeds": (RES, {"rows": E + "experts/expert_seeds.jsonl"}, expert_seeds),
    "train_throughput": (BR, {"records": B + "train_throughput.json"}, train_throughput),
    "time_to_score": (BR, {"records": B + "time_to_score.json"}, time_to_score),
    "time_to_score_variants": (BR, {"runs": B + "time_to_score_*.json"}, time_to_score_variants),
    "scaling": (BR, {"scaling": B + "scaling.json"}, scaling_tables),
    "thread_policy": (BR, {"thread_policy": B + "thread_policy.json"}, thread_policy_table),
    "demos_disk": (BR, {"record": B + "demos_disk.json"}, demos_disk),
    "iteration_profile": (
        BR,
        {"after": B + "iteration_profile.json", "before": B + "iteration_profile_before.json"},
        iteration_profile_table,
    ),
    "first_run": (BR, {"report": B + "first_run.json"}, first_run),
    "penalty_skip": (BR, {"report": B + "penalty_skip.json"}, penalty_skip),
    "bc_budget_screen": ("docs/method.md", {"screen": E + "bc_budget_screen/screen.json"}, bc_budget_screen),
    "peer_throughput": (BR, {"report": B + "peer_throughput.json"}, peer_throughput),
    "mutation_score": ("CONTRIBUTING.md", {"report": B + "mutation_score.json"}, mutation_score),
    "targets": (
        RES,
        {
            "cells": E + "paper_tables/cells.json",
            "timings": E + "paper_tables/timings.json",
            "rendezvous": E + "main_rendezvous/results.json",
            "seeds": E + "main_vicsek_seeds/*.json",
            "experts": E + "experts/expert_seeds.jsonl",
            "large": E + "main_vicsek_large_n/*.json",
            "transfer": E + "reward_transfer/reward_transfer.json",
            "table1": E + "paper_tables_rendezvous/cells.json",
            "timings1": E + "paper_tables_rendezvous/timings.json",
        },
        experiment_targets,
    ),
    "table1": (
        RES,
        {"cells": E + "paper_tables_rendezvous/cells.json", "timings": E + "paper_tables_rendezvous/timings.json"},
        table1,
    ),
    "table2": (RES, {"cells": E + "paper_tables/cells.json", "timings": E + "paper_tables/timings.json"}, table2),
    "grid_runs": (RES, {"runs": E + "grid_runs/*.json"}, grid_runs),
    "retrain_screen": (RES, {"rows": E + "retrain_screen/retrain_screen.jsonl"}, retrain_screen),
    "policy_step_screen": (RES, {"rows": E + "policy_step_screen/screen.jsonl"}, policy_step_screen),
    "reward_recovery": (RES, {"rows": E + "reward_recovery/reward_recovery.json"}, reward_recovery),
    "reward_transfer": (RES, {"transfer": E + "reward_transfer/reward_transfer.json"}, reward_transfer),
    "reward_transfer_rendezvous": (
        RES,
        {"transfer": E + "reward_transfer_rendezvous/reward_transfer.json"},
        reward_transfer_rendezvous,
    ),
    "tracks_scaling": ("docs/tracks.md", {"scaling": E + "tracks/scaling/scaling.json"}, tracks_scaling_table),
    "tracks_consistency": ("docs/tracks.md", {"report": E + "tracks/consistency.json"}, tracks_consistency),
    "transfer_headline": (
        "README.md",
        {
            "vicsek": E + "reward_transfer/reward_transfer.json",
            "rendezvous": E + "reward_transfer_rendezvous/reward_transfer.json",
        },
        transfer_headline,
    ),
    "tracks_reward_from": (
        "docs/reward.md",
        {"runs": E + "tracks_reward_from/fish8_N*/results.json"},
        tracks_reward_from,
    ),
}
DOCS = list(dict.fromkeys(t[0] for t in TABLES.values()))  # every file with a table, in TABLES' order
MARKER = re.compile(r"<!-- report:([\w-]+) -->\n(.*?)<!-- /report:\1 -->", re.S)


def digest(paths) -> str:
    """12 hex digits of the sha256 of the files' names and bytes."""
    data = b"".join(p.encode() + b"\0" + Path(ROOT, p).read_bytes() for p in sorted(set(paths)))
    return hashlib.sha256(data).hexdigest()[:12]


def render(name: str, warn=lambda msg: print(msg, file=sys.stderr)) -> str:
    """The markdown between the markers of table `name`: the table(s), then a caption naming the command, the
    machine, the date and the files."""
    _, sources, fn = TABLES[name]
    docs, paths, dicts = {}, [], []
    for key, pattern in sources.items():
        found = sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, pattern)))
        if not found:
            raise FileNotFoundError(f"tools/render_docs.py: no result file {pattern}")
        loaded = [(p, load(p)) for p in found]
        docs[key] = loaded if glob.has_magic(pattern) else loaded[0][1]
        paths += found
        dicts += [
            x for _, d in loaded for x in (d if isinstance(d, list) else [d, d.get("meta")]) if isinstance(x, dict)
        ]
    text, command, machine = fn(docs)
    where = "Files: " + ", ".join(f"`{p}`" for p in sources.values()) + "."
    if command is None:
        return f"{text}\n\n{where} Commands, machines and dates: those of the tables the figures come from.\n"
    sha, (pin_sha, pin_date, pin_machine) = digest(paths), PINNED.get(name, (None, None, None))
    if pin_sha not in (None, sha):
        warn(
            f"report: {name}: the result files changed since their date and machine were pinned; when known, set "
            f'PINNED["{name}"] = ("{sha}", "YYYY-MM-DD", "machine") in tools/render_docs.py'
        )
    dates = sorted({str(d["date"]) for d in dicts if d.get("date")})
    date = (
        " to ".join(dict.fromkeys([dates[0], dates[-1]]))
        if dates
        else (
            f"{pin_date} (not recorded in the files: the day they were committed)" if sha == pin_sha else "not recorded"
        )
    )
    machine = "; ".join(m for m in (machine and f"{machine} (recorded)", sha == pin_sha and pin_machine) if m)
    return f"{text}\n\nCommand: {command}. Machine: {machine or 'not recorded'}. Date: {date}. {where}\n"


def update(text: str, readme: str, warn) -> tuple[str, list[str], list[str]]:
    """(text with its tables rendered, the names of those that changed, problems with the markers)."""
    changed, problems, seen = [], [], set()

    def sub(m):
        name = m.group(1)
        seen.add(name)
        if TABLES.get(name, (None,))[0] != readme:
            problems.append(f"{readme}: no table {name!r} belongs here (TABLES in tools/render_docs.py)")
            return m.group(0)
        new = render(name, warn)
        if new != m.group(2):
            changed.append(name)
        return f"<!-- report:{name} -->\n{new}<!-- /report:{name} -->"

    out = MARKER.sub(sub, text)
    problems += [
        f"{readme}: the markers of table {n!r} are missing"
        for n, t in TABLES.items()
        if t[0] == readme and n not in seen
    ]
    return out, changed, problems


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if a rendered table is stale")
    args = p.parse_args(argv)
    say, bad = lambda msg: print(msg, file=sys.stderr), False
    for readme in DOCS:
        path = os.path.join(ROOT, readme)
        with open(path, encoding="utf-8") as f:
            old = f.read()
        new, changed, problems = update(old, readme, say)
        if args.check:
            problems += [
                f"{readme}: table {n!r} differs from what its result files give (python tools/render_docs.py "
                "rewrites it):"
                for n in changed
            ]
            problems += list(difflib.unified_diff(old.splitlines(), new.splitlines(), n=0, lineterm=""))[2:40]
        if problems:
            say("\n".join(problems))
        bad |= bool(problems)
        if changed and not args.check:
            with open(path, "w", encoding="utf-8") as f:
                f.write(new)
            print(f"{readme}: rewrote {', '.join(changed)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
