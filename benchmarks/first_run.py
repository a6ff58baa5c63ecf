"""The main command's first run, from a cold and from a warm XLA compilation cache (issue 26 item 3).

For each case (`--scenario vicsek --agents 20` and `--scenario rendezvous`, the README's quick
start, by default), `python -m psairl_jax.run` runs twice in fresh processes into fresh output
directories, with $PSAIRL_XLA_CACHE set to a new, empty directory: the first run compiles every
program (cold), the second reads them back (warm). Each record has the command's wall time (process
start to exit, imports included), the stage timings of its results.json (`timings_s`), the bytes it
wrote (its output directory and the rendezvous expert's cache beside it: each run trains its own
expert, so that warm and cold differ by the compilation cache alone), the size of the
compilation cache after it, and the normalised scores.

    python benchmarks/first_run.py [--quick] [--json PATH] [--cases vicsek20,rendezvous]

--quick: a smoke run that writes the same records (not a measurement): Vicsek N = 4, 2
demonstrations, 1,600 agent-steps of PS-AIRL, 1 x 2 evaluation episodes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from bench_io import run_info, write_json

CASES = {
    "vicsek20": ["--scenario", "vicsek", "--agents", "20"],
    "rendezvous": ["--scenario", "rendezvous"],
}
QUICK_CASES = {
    "vicsek4": [
        "--scenario",
        "vicsek",
        "--agents",
        "4",
        "--demos",
        "2",
        "--budget",
        "1600",
        "--eval-seeds",
        "1",
        "--eval-episodes",
        "2",
        "--neighbours",
        "3",
    ],
}
TIMEOUT = 1800


def dir_bytes(path: str) -> int:
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            try:
                total += os.path.getsize(os.path.join(root, f))
            except OSError:
                pass
    return total


def one_run(args: list[str], home: str, cache: str) -> dict:
    """One `python -m psairl_jax.run` into `home`/run (its expert cache beside it, in `home`/experts,
    so that each run trains its own expert), compiling through `cache`; wall time and its record."""
    out = os.path.join(home, "run")
    env = dict(os.environ, PSAIRL_XLA_CACHE=cache)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "psairl_jax.run", *args, "--out", out, "--no-progress"],
        capture_output=True,
        text=True,
        env=env,
        timeout=TIMEOUT,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"run {args} exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    with open(os.path.join(out, "results.json")) as f:
        res = json.load(f)
    return dict(
        wall_s=wall,
        timings_s=res.get("timings_s"),
        written_bytes=dir_bytes(home),
        cache_bytes=dir_bytes(cache),
        cache_entries=len(os.listdir(cache)) if os.path.isdir(cache) else 0,
        normalised=res.get("normalised"),
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a smoke run in seconds, same records (not a measurement)")
    p.add_argument("--json", metavar="PATH", help="write the records to PATH")
    p.add_argument("--cases", default=None, help=f"comma-separated, of {', '.join(CASES)} (default all)")
    args = p.parse_args(argv)
    table = QUICK_CASES if args.quick else CASES
    names = list(table) if args.cases is None else args.cases.split(",")
    unknown = [c for c in names if c not in table]
    if unknown:
        print(f"error: unknown case {unknown[0]!r}; choose from {', '.join(table)}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    records = []
    for name in names:
        work = tempfile.mkdtemp(prefix=f"first_run_{name}_")
        cache = os.path.join(work, "xla")
        try:
            for state in ("cold", "warm"):
                rec = dict(case=name, args=table[name], cache=state)
                rec.update(one_run(table[name], os.path.join(work, state), cache))
                records.append(rec)
                t = rec["timings_s"] or {}
                stages = ", ".join(f"{k} {v:.1f}" for k, v in t.items())
                print(
                    f"  {name:10s} {state}: {rec['wall_s']:6.1f} s wall ({stages}); wrote "
                    f"{rec['written_bytes'] / 1e6:.1f} MB  (t = {time.perf_counter() - started:.0f} s)",
                    flush=True,
                )
        finally:
            shutil.rmtree(work, ignore_errors=True)
    command = (
        "python benchmarks/first_run.py" + " --quick" * args.quick + (f" --cases {args.cases}" if args.cases else "")
    )
    meta = run_info(args.quick, started, command=command)
    if args.json:
        write_json(args.json, {"records": records, "meta": meta})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
