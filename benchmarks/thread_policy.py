"""Which XLA threading for small programs on a shared 2-core CPU: one thread pinned to a core, one
thread left to the scheduler, or XLA's default pool on both cores, measured side by side.

Each (mode, round) is a child process that sets its threads before jax is imported and times
`scaling.bench_step` (step + eq. 14 observation, `jit(vmap)` in a `lax.scan`) on each configuration;
the modes run in alternation, `--rounds` times, so that all of them see the same machine load, and
the best rate of each (mode, configuration) is kept. Modes:
- ``1-pinned``: one XLA thread, the process pinned to the first allowed core (`xla_threads.use_threads(1)`,
  what benchmarks/scaling.py's 1-thread measurements do);
- ``1-free``: one XLA thread, any allowed core (the scheduler moves it to a free one);
- ``2``: XLA's default pool on both cores.

    python benchmarks/thread_policy.py [--rounds 2] [--json PATH]
    python benchmarks/thread_policy.py --quick --json PATH   # a smoke run in seconds: 1 round, 1 small config
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from bench_io import run_info, write_json

MODES = ("1-pinned", "1-free", "2")
CONFIGS = ("vicsek:10:1", "vicsek:20:64", "rendezvous:20:64", "vicsek:100:1", "vicsek:1000:1")
QUICK_CONFIGS = ("vicsek:10:1",)  # --quick: same records, not a measurement


def child(mode: str, configs: list[str]) -> None:
    from xla_threads import ONE_THREAD, allowed_cores, use_threads

    if mode == "1-free":
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {ONE_THREAD}".strip()
    else:
        use_threads(1 if mode == "1-pinned" else 2)
    from scaling import bench_step

    for c in configs:
        scenario, n, e = c.split(":")
        rec = bench_step(scenario, int(n), int(e), quick=True, reward=False)
        rec.update(mode=mode, cores=allowed_cores(), xla_flags=os.environ.get("XLA_FLAGS", ""))
        print(json.dumps(rec), flush=True)


HEADS = {"1-pinned": "1 thread, pinned", "1-free": "1 thread, unpinned", "2": "2 threads"}


def table(best: dict) -> str:
    """Markdown: one row per configuration (single swarms first), agent-steps/s per mode, the best in bold.
    best: {(mode, "scenario:N:E"): agent-steps/s}."""
    configs = sorted(
        {c for _, c in best}, key=lambda c: (c.split(":")[2] != "1", c.split(":")[0] != "vicsek", int(c.split(":")[1]))
    )
    lines = ["| step + observation | " + " | ".join(HEADS[m] for m in MODES) + " |", "|---|" + "---:|" * len(MODES)]
    for c in configs:
        rates = {m: best.get((m, c)) for m in MODES}
        top = max((m for m in MODES if rates[m]), key=lambda m: rates[m], default=None)
        cells = [
            "-" if not rates[m] else f"**{rates[m] / 1e6:.2f} M**" if m == top else f"{rates[m] / 1e6:.2f} M"
            for m in MODES
        ]
        scenario, n, e = c.split(":")
        env = "1 env" if e == "1" else f"{e} envs"
        name = "Vicsek" if scenario == "vicsek" else scenario
        lines.append(
            f"| {name} N = {int(n):,}{', ' if e == '1' else ' × '}{env if e == '1' else env} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=2, help="alternations of the three modes (default 2)")
    p.add_argument("--json", metavar="PATH", help="write {meta, records, best} to PATH")
    p.add_argument("--quick", action="store_true", help="one round of one small configuration (a smoke run)")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args.child[0], args.child[1:])
        return 0
    if args.rounds < 1:
        print("--rounds must be at least 1", file=sys.stderr)
        return 2
    started, load_start = time.perf_counter(), os.getloadavg()[0]
    records = []
    configs = QUICK_CONFIGS if args.quick else CONFIGS
    for rnd in range(1 if args.quick else args.rounds):
        for mode in MODES:
            out = subprocess.run(
                [sys.executable, os.path.abspath(__file__), "--child", mode, *configs],
                capture_output=True,
                text=True,
                timeout=900,
            )
            if out.returncode:
                print(f"{mode} round {rnd} failed: {out.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
                continue
            for line in out.stdout.splitlines():
                if line.startswith("{"):
                    rec = dict(json.loads(line), round=rnd)
                    records.append(rec)
                    print(
                        f"  round {rnd} {mode:8s} {rec['scenario']:10s} N={rec['n_agents']:<5d} "
                        f"E={rec['n_envs']:<3d} {rec['agent_steps_per_s'] / 1e6:.2f} M agent-steps/s",
                        flush=True,
                    )
    best: dict = {}
    for r in records:
        key = (r["mode"], f"{r['scenario']}:{r['n_agents']}:{r['n_envs']}")
        best[key] = max(best.get(key, 0.0), r["agent_steps_per_s"])
    print(table(best))
    meta = run_info(
        args.quick,
        started,
        load_average_start=load_start,
        load_average_end=os.getloadavg()[0],
        command=" ".join(["python", "benchmarks/thread_policy.py", *(argv or sys.argv[1:])]),
    )
    if args.json:
        write_json(
            args.json,
            {
                "meta": meta,
                "records": records,
                "best": [dict(mode=m, config=c, agent_steps_per_s=v) for (m, c), v in best.items()],
            },
        )
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
