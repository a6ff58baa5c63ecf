"""PS-AIRL's training agent-steps/s against the imitation + Stable-Baselines3 AIRL peer, side by side.

The peer is `imitation_airl.py` of `../shared/tools/peers/` (imitation 1.0.1 AIRL on SB3 PPO,
PyTorch, parameter sharing through a VecEnv whose sub-environments are the agents of E Vicsek swarms,
64 x 64 networks, 4 PPO epochs, 100 rule-expert demonstrations; its own venv, never a dependency of
this project). It prints its training agent-steps/s, which this script reads.

Ours is `train_throughput.py`'s measurement (compile apart, steady state, best of a few calls) of
PS-AIRL on Vicsek at the same N, in two shapes:
- ``shipped``: the job's own configuration (`default_airl_config`: E = `envs_for(N)` x T = 100,
  8 discriminator steps of 2048 + 2048 samples);
- ``peer_shape``: the peer's iteration (E = 32 swarms x T = 128 steps, 4 discriminator steps of
  1024 + 1024 samples), the same work per agent-step as the peer does.

Both sides use the two cores (the peer sets torch to 2 threads; XLA uses its default pool), one
process at a time, in alternation over `--rounds` rounds, so that each ratio compares
measurements taken under the same machine load; the best of the rounds is kept for each side.

    python benchmarks/peer_throughput.py [--quick] [--json PATH] [--agents 20] [--rounds 2]
                                         [--peer-python PATH] [--peer-script PATH]

The peer's interpreter defaults to $PSAIRL_PEER_PYTHON, else ~/.cache/peer-venv/bin/python; its
script to $PSAIRL_PEER_SCRIPT, else ../shared/tools/peers/imitation_airl.py beside the repository.
Where either is missing the peer's records say "skipped" and why (ours are still measured).

--quick: a smoke run that writes the same records (not a measurement): N = 6, ours at 1 env x 8
steps with a 20-step BC warm start, one round, the peer skipped unless it is installed.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time

from bench_io import run_info, write_json
from train_throughput import fmt_rate, run_child

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PEER_ENVS, PEER_STEPS, PEER_DISC_STEPS, PEER_DISC_BATCH = 32, 128, 4, 1024
QUICK_SHAPE = (1, 8)
PEER_TIMEOUT = 1200
PEER_LINE = re.compile(r"imitation AIRL ([\d,]+) agent-steps/s over (\d+) steps \(([\d.]+)s\)")


def default_peer_python() -> str:
    return os.environ.get("PSAIRL_PEER_PYTHON") or os.path.expanduser("~/.cache/peer-venv/bin/python")


def default_peer_script() -> str:
    return os.environ.get("PSAIRL_PEER_SCRIPT") or os.path.join(
        os.path.dirname(REPO), "shared", "tools", "peers", "imitation_airl.py"
    )


def peer_record(python: str, script: str, n: int, envs: int) -> dict:
    """The peer's training agent-steps/s at N agents and `envs` swarms, or a skipped record saying why."""
    rec = dict(side="peer", shape="peer", n_agents=n, n_envs=envs, n_steps=PEER_STEPS)
    missing = [p for p in (python, script) if not os.path.isfile(p)]
    if missing:
        return dict(rec, skipped=f"not installed: {missing[0]}", agent_steps_per_s=None)
    t0 = time.perf_counter()
    out = subprocess.run([python, script, str(n), str(envs)], capture_output=True, text=True, timeout=PEER_TIMEOUT)
    wall = time.perf_counter() - t0
    found = PEER_LINE.search(out.stdout)
    if out.returncode != 0 or not found:
        tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
        return dict(rec, skipped=f"the peer failed (exit {out.returncode}): {tail}", agent_steps_per_s=None)
    return dict(
        rec,
        skipped=None,
        agent_steps_per_s=float(found.group(1).replace(",", "")),
        agent_steps=int(found.group(2)),
        train_s=float(found.group(3)),
        process_s=wall,
        disc_steps=PEER_DISC_STEPS,
        disc_batch=PEER_DISC_BATCH,
    )


def ours_record(shape: str, n: int, quick: bool) -> dict:
    """train_throughput's PS-AIRL measurement at N in the `shipped` or the `peer_shape` configuration."""
    from psairl_jax.defaults import default_airl_config

    reps, chunk = ("1", "1") if quick else ("3", "2")
    if shape == "shipped":
        cfg = default_airl_config("vicsek", n)
        e, t, steps, batch = cfg.n_envs, cfg.n_steps, cfg.airl.disc_steps, cfg.airl.disc_batch
    else:
        e, t, steps, batch = PEER_ENVS, PEER_STEPS, PEER_DISC_STEPS, PEER_DISC_BATCH
    if quick:
        e, t = QUICK_SHAPE
    args = ["airl", "ps-airl", str(n), str(e), str(t), reps, chunk, str(steps), str(batch), str(int(quick))]
    rec = run_child(args, None, 1800)
    return dict(rec, side="ours", shape=shape, skipped=None)


def summarise(records: list[dict]) -> dict:
    """The best agent-steps/s of each (side, shape) over the rounds, and ours over the peer's."""
    best: dict[str, float | None] = {}
    for r in records:
        key = f"{r['side']}_{r['shape']}"
        rate = r.get("agent_steps_per_s")
        if rate is not None:
            best[key] = max(best.get(key) or 0.0, rate)
        else:
            best.setdefault(key, None)
    peer = best.get("peer_peer")
    ratios = {k: (v / peer if (v is not None and peer) else None) for k, v in best.items() if k.startswith("ours_")}
    return {"best_agent_steps_per_s": best, "ratio_to_peer": ratios}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a smoke run in seconds, same records (not a measurement)")
    p.add_argument("--json", metavar="PATH", help="write the records and the summary to PATH")
    p.add_argument("--agents", type=int, default=None, help="N (default 20; --quick 6)")
    p.add_argument("--rounds", type=int, default=None, help="alternating rounds (default 2; --quick 1)")
    p.add_argument("--peer-python", default=None, help="the peer venv's interpreter (see the module docstring)")
    p.add_argument("--peer-script", default=None, help="the peer's imitation_airl.py (see the module docstring)")
    args = p.parse_args(argv)
    n = args.agents if args.agents is not None else (6 if args.quick else 20)
    rounds = args.rounds if args.rounds is not None else (1 if args.quick else 2)
    if n < 2 or rounds < 1:
        print(f"error: --agents must be >= 2 and --rounds >= 1, got {n} and {rounds}", file=sys.stderr)
        return 2
    python, script = args.peer_python or default_peer_python(), args.peer_script or default_peer_script()
    started = time.perf_counter()
    records = []
    for k in range(rounds):
        for side, shape in (("peer", "peer"), ("ours", "shipped"), ("ours", "peer_shape")):
            if side == "peer":
                rec = peer_record(python, script, n, PEER_ENVS)
            else:
                rec = ours_record(shape, n, args.quick)
            rec["round"] = k
            records.append(rec)
            rate = rec.get("agent_steps_per_s")
            what = rec["skipped"] or f"{fmt_rate(rate)} agent-steps/s"
            print(f"  round {k} {side:4s} {shape:10s} N={n}: {what}  (t = {time.perf_counter() - started:.0f} s)")
    summary = summarise(records)
    command = "python benchmarks/peer_throughput.py" + " --quick" * args.quick
    command += "".join(f" --{k} {v}" for k, v in (("agents", args.agents), ("rounds", args.rounds)) if v is not None)
    meta = run_info(
        args.quick, started, command=command, n_agents=n, rounds=rounds, peer_python=python, peer_script=script
    )
    print({k: (None if v is None else round(v, 2)) for k, v in summary["ratio_to_peer"].items()})
    if args.json:
        write_json(args.json, {"records": records, **summary, "meta": meta})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
