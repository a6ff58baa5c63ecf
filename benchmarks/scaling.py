"""Scaling with agent count: agent-steps/s and peak memory from N = 10 to 100,000, beside the peers.

Measurements (each in a child process whose threads are set by `xla_threads.use_threads` before jax
is imported; ``threads`` = 1: one XLA thread, the process pinned to one core; 2: XLA's default pool
on both cores):

- ``step_obs``: one environment step and its eq. 14 observation (`env.dynamics` + `env.observe`,
  random actions drawn beforehand) under `jit(vmap)` in a `lax.scan`, both scenarios, E = 1 at every
  N plus batches of environments at small N. The rendezvous reward (eq. 11, a mean over all pairs,
  O(N^2) by definition) is timed apart as ``step_env`` (`env.step_env`: step, observation, reward)
  up to N = 10,000.
- ``vicsek_dynamics``: the Vicsek model alone (rule + kinematics, no observation): psairl_jax,
  pyvicsek (C++ kernel, `threads` kernel threads) and esquilax (`transforms.spatial` spatial
  hashing, JAX) at the same N, density 10, R = 0.3, speed 0.03, noise 0.3, at equal threads.
- ``train``: PS-PPO (rendezvous, true reward) and PS-AIRL (Vicsek, rule-expert demonstrations)
  rollout + update, steady state, through `train_throughput.bench_config` (which also gives the PPO
  update's FLOP rate against this machine's dense matmul, measured in alternation). PS-AIRL's
  Vicsek world has the training density (10 agents per unit area, side sqrt(N / 10)) and its
  demonstrations are bounded to about DEMO_ROWS transitions (episodes cut short at large N: 2 of
  10 steps at N = 10,000), which keeps the training process's memory bounded; the discriminator
  samples its expert batches from them as from full episodes.
The step_obs and dynamics measurements run at 1 and at 2 threads (``--threads``): the comparison
behind the threading policy of xla_threads.py.

Peak memory: each record carries the child's peak resident memory (VmHWM) after its measurement
(sizes run in ascending order in one child, so it is the peak of the largest N so far) and, for
psairl_jax programs, XLA's compiled footprint (arguments + outputs + temporaries).
The JSON records the load average at start and end: on a shared machine rates are lower bounds.

    python benchmarks/scaling.py [--quick] [--json PATH] [--plot PATH]
    python benchmarks/scaling.py --markdown PATH.json [--all] [--plot PATH]   # tables / figure of a saved run
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

from bench_io import run_info, write_json
from env_scaling import fmt_rate, make_env, peak_rss_bytes, timed
from xla_threads import allowed_cores, use_threads

SIZES = (10, 100, 1000, 10_000, 100_000)
QUICK_SIZES = (10,)  # --quick: a smoke run in seconds that writes the same records (not a measurement)
BATCHED = ((10, 64), (20, 64), (100, 64))  # (N, E): batches of small swarms, as training runs them
QUICK_BATCHED = ((20, 4),)
REWARD_MAX = 10_000  # rendezvous step_env (all-pairs reward) up to this N
TRAIN = {10: (32, 128), 100: (4, 128), 1000: (1, 64), 10_000: (1, 8)}  # N: (E, T)
QUICK_TRAIN = {10: (1, 16)}
TRAIN_MAX = {"ppo": 10_000, "ps-airl": 10_000}
TRAIN_DENSITY = 10.0  # PS-AIRL's Vicsek world: the training density, side sqrt(N / 10) (experiments/large_swarm.py)
MINIBATCH_ROWS = 10_240  # PPO minibatches of about this many rows (at least 4 per epoch)
DEMO_ROWS = 200_000  # PS-AIRL's demonstrations: at most about this many transitions (bounded memory)
THREADS = (1, 2)
CHILD_TIMEOUT = 600


PEERS = {"pyvicsek": "vicsek", "esquilax": "esquilax"}  # optional implementations: their import names


def n_steps(n: int, e: int, quick: bool) -> int:
    """Steps per timed call: about 1 M agent-steps (0.2 M quick), between 3 and 200."""
    return int(min(200, max(3, (2e5 if quick else 1e6) // (n * e))))


def compiled_bytes(compiled) -> int | None:
    try:
        m = compiled.memory_analysis()
        return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)
    except Exception:  # not every backend reports it
        return None


# --------------------------------------------------------------------------- child bodies


def bench_step(scenario: str, n: int, e: int, quick: bool, reward: bool) -> dict:
    """dynamics + observe (reward=False) or step_env (True), jit(vmap) over E envs in a scan."""
    import jax
    import jax.numpy as jnp

    env, params = make_env(scenario, n)
    steps = 2 if reward and n >= 10_000 else n_steps(n, e, quick)
    keys = jax.random.split(jax.random.key(0), e)
    obs, state = jax.vmap(env.reset, (0, None))(keys, params)
    draw = jax.jit(jax.vmap(jax.vmap(env.random_action, (0, None)), (0, None)))
    actions = draw(jax.random.split(jax.random.key(1), (steps, e)), params)  # [T, E, N, 2]

    def one(state, action):
        if reward:
            obs, state, r, _ = env.step_env(keys[0], state, action, params)
            return obs, state, jnp.sum(r)
        state = env.dynamics(state, action, params)
        return env.observe(state, params), state, jnp.zeros(())

    step = jax.vmap(one)

    def run(obs, state, actions):
        def body(carry, action):
            _, state, total = carry
            obs, state, r = step(state, action)
            return (obs, state, total + jnp.sum(r)), None  # the scan carries obs: it is computed

        return jax.lax.scan(body, (obs, state, jnp.zeros(())), actions)[0]

    compile_s, run_s, cpu_s, compiled = timed(run, (obs, state, actions), 1 if n * e * steps > 2e6 else 3)
    return dict(
        benchmark="step_env" if reward else "step_obs",
        scenario=scenario,
        impl="psairl_jax",
        n_agents=n,
        n_envs=e,
        steps=steps,
        agent_steps_per_s=n * e * steps / run_s,
        compile_s=compile_s,
        run_s=run_s,
        cpu_s=cpu_s,
        neighbour_method=env.neighbour_method,
        compiled_bytes=compiled_bytes(compiled),
    )


def bench_dynamics(impl: str, n: int, quick: bool, threads: int) -> dict:
    from env_scaling import bench_pyvicsek, bench_vicsek_jax

    steps = n_steps(n, 1, quick) // (4 if impl == "esquilax" else 1) or 3
    if impl == "psairl_jax":
        return bench_vicsek_jax(n, 1, quick, steps=steps)
    if impl == "pyvicsek":
        return bench_pyvicsek(n, quick, steps=steps, threads=threads)
    return bench_esquilax(n, max(3, steps))


def bench_esquilax(n: int, steps: int) -> dict:
    """The same Vicsek model written with esquilax's spatial-hashing transform (torus, cells of side >= R)."""
    import esquilax
    import jax
    import jax.numpy as jnp
    from esquilax.reductions import Reduction

    length, radius, speed, noise = math.sqrt(n / 10), 0.3, 0.03, 0.3
    bins = max(1, int(length // radius))
    heading_sums = esquilax.transforms.spatial(
        lambda _p, _a, theta_b: (jnp.cos(theta_b), jnp.sin(theta_b)),
        reduction=Reduction(fn=(jnp.add, jnp.add), id=(0.0, 0.0)),
        include_self=True,
        i_range=radius,
        dims=length,
        n_bins=bins,
    )

    def run(pos, theta, key):
        def body(carry, k):
            pos, theta = carry
            sx, sy = heading_sums(None, None, theta, pos=pos)
            theta = jnp.arctan2(sy, sx) + noise * (jax.random.uniform(k, (n,)) - 0.5)
            pos = jnp.mod(pos + speed * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1), length)
            return (pos, theta), None

        return jax.lax.scan(body, (pos, theta), jax.random.split(key, steps))[0]

    k1, k2 = jax.random.split(jax.random.key(0))
    pos = jax.random.uniform(k1, (n, 2), maxval=length)
    theta = jax.random.uniform(k2, (n,), minval=-jnp.pi, maxval=jnp.pi)
    compile_s, run_s, cpu_s, compiled = timed(run, (pos, theta, jax.random.key(1)), 3)
    final = compiled(pos, theta, jax.random.key(1))[1]
    order = float(jnp.linalg.norm(jnp.mean(jnp.stack([jnp.cos(final), jnp.sin(final)], -1), 0)))
    return dict(
        benchmark="vicsek_dynamics",
        scenario="vicsek",
        impl="esquilax",
        n_agents=n,
        n_envs=1,
        steps=steps,
        agent_steps_per_s=n * steps / run_s,
        compile_s=compile_s,
        run_s=run_s,
        cpu_s=cpu_s,
        world_size=length,
        final_order=order,
        version=getattr(esquilax, "__version__", "2.1.0"),
        n_bins=bins,
        compiled_bytes=compiled_bytes(compiled),
    )


def bench_train(algo: str, n: int, e: int, t: int, quick: bool) -> dict:
    from train_throughput import bench_config

    rec = bench_config(
        algo,
        n,
        e,
        t,
        reps=2,
        chunk=1 if n >= 10_000 else 2,
        parts=False,
        density=TRAIN_DENSITY,
        demo_rows=DEMO_ROWS,
        minibatch_rows=MINIBATCH_ROWS,
        quick=quick,
    )
    rec["benchmark"] = "train"
    rec["impl"] = "psairl_jax"
    return rec


def child(kind: str, threads: int, spec: list[str], quick: bool) -> list[dict]:
    """Run one child's measurements (ascending N), each record with this process's peak memory so far."""
    flags = use_threads(threads)
    import jax

    out = []
    for item in spec:
        fields = item.split(":")
        if kind in ("step_obs", "step_env"):
            scenario, n, e = fields[0], int(fields[1]), int(fields[2])
            rec = bench_step(scenario, n, e, quick, reward=kind == "step_env")
        elif kind == "dynamics":
            rec = bench_dynamics(fields[0], int(fields[1]), quick, threads)
        else:
            algo, n, e, t = fields[0], *map(int, fields[1:])
            rec = bench_train(algo, n, e, t, quick)
        rec.update(
            threads=threads,
            xla_flags=flags,
            cores=allowed_cores(),
            peak_rss_bytes=peak_rss_bytes(),
            jax_devices=str(jax.devices()[0].platform),
        )
        out.append(rec)
        print(json.dumps(rec), flush=True)
    return out


# --------------------------------------------------------------------------- parent


def run_child(kind: str, threads: int, spec: list[str], quick: bool, log) -> list[dict]:
    """Records of one child; a child that fails or times out keeps what it printed and adds a failure record."""
    cmd = [sys.executable, os.path.abspath(__file__), "--child", kind, str(threads), *spec]
    if quick:
        cmd.append("--quick")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=CHILD_TIMEOUT)
        stdout, err = proc.stdout, (proc.stderr.strip().splitlines() or [""])[-1] if proc.returncode else None
    except subprocess.TimeoutExpired as exc:
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        err = f"timed out after {CHILD_TIMEOUT} s"
    recs = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    for r in recs:
        log(r)
    if err:
        done = len(recs)
        recs.append(
            dict(
                benchmark=kind,
                impl=spec[done].split(":")[0] if done < len(spec) else None,
                threads=threads,
                failed=spec[done:],
                error=err,
                agent_steps_per_s=None,
            )
        )
        print(f"  {kind} {spec[done:]} at {threads} thread(s) failed: {err}", flush=True)
    print(f"  ({kind} x{len(spec)} at {threads} thread(s): {time.perf_counter() - t0:.0f} s)", flush=True)
    return recs


def plan(
    quick: bool, threads: tuple[int, ...] | None = None, impls: tuple[str, ...] = ("psairl_jax", *PEERS)
) -> list[tuple[str, int, list[str]]]:
    """(kind, threads, specs) of every child, in run order; `impls`: the Vicsek implementations to time.
    --quick puts each kind's specs in one child (fewer processes to start and compile in)."""
    sizes = QUICK_SIZES if quick else SIZES
    batched = QUICK_BATCHED if quick else BATCHED
    threads = threads or ((1,) if quick else THREADS)
    jobs = []
    for th in threads:
        for scenario in ("vicsek", "rendezvous"):
            specs = [f"{scenario}:{n}:1" for n in sizes] + [f"{scenario}:{n}:{e}" for n, e in batched]
            jobs.append(("step_obs", th, specs))
        for impl in impls:
            jobs.append(("dynamics", th, [f"{impl}:{n}" for n in sizes]))
    jobs.append(("step_env", 1, [f"rendezvous:{n}:1" for n in sizes if n <= REWARD_MAX]))
    for algo in ("ppo", "ps-airl"):
        for n, (e, t) in (QUICK_TRAIN if quick else TRAIN).items():
            if n <= TRAIN_MAX[algo]:
                jobs.append(("train", 1, [f"{algo}:{n}:{e}:{t}"]))
    if quick:  # one child per (kind, threads), its specs in run order
        merged: dict = {}
        for kind, th, specs in jobs:
            merged.setdefault((kind, th), []).extend(specs)
        jobs = [(kind, th, specs) for (kind, th), specs in merged.items()]
    return jobs


def missing_peers() -> list[str]:
    """The optional implementations (PEERS) that are not installed here."""
    import importlib.util

    return [impl for impl, module in PEERS.items() if importlib.util.find_spec(module) is None]


def cpu_rate(r: dict) -> float | None:
    """Agent-steps per second of the process's CPU time, for one-thread records: what a core of its
    own would give (on a shared machine the wall-clock rate is lower by the time spent waiting)."""
    if r.get("threads") != 1:
        return None
    if r.get("agent_steps_per_cpu_s"):
        return r["agent_steps_per_cpu_s"]
    if r.get("cpu_s") and r.get("steps"):
        return r["n_agents"] * r.get("n_envs", 1) * r["steps"] / r["cpu_s"]
    return None


def with_cpu_rate(text: str, r: dict) -> str:
    c = cpu_rate(r)
    return text if c is None else f"{text} ({fmt_rate(c)} per CPU-second)"


def cost_us(r: dict) -> float | None:
    rate = r.get("agent_steps_per_s")
    return None if not rate else 1e6 / rate


def series(records: list[dict]):
    """{label: [(N, us per agent-step)]} for the plot, one line per implementation and thread count:
    environments at E = 1, training at its own E x T per N."""
    lines: dict[str, list] = {}
    for r in records:
        if not r.get("agent_steps_per_s") or (r["benchmark"] != "train" and r.get("n_envs", 1) != 1):
            continue
        what = r["benchmark"] if r["benchmark"] != "train" else f"train {r['algo']}"
        scen = f" {r['scenario']}" if r["benchmark"] in ("step_obs", "step_env") else ""
        label = f"{what}{scen}: {r['impl']}, {r['threads']} thread{'s' if r['threads'] > 1 else ''}"
        lines.setdefault(label, []).append((r["n_agents"], cost_us(r)))
    return {k: sorted(v) for k, v in lines.items()}


def plot(records: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(14, 6))
    colours: dict[str, str] = {}  # one colour per implementation of a benchmark; dashed: 2 threads
    for label, pts in series(records).items():
        ax = axes[1] if label.startswith("train") else axes[0]
        base = label.rsplit(",", 1)[0]
        colour = colours.setdefault(base, f"C{len(colours) % 10}")
        style = "--" if ", 2 threads" in label else "-"
        marker = {"psairl_jax": "o", "pyvicsek": "s", "esquilax": "^"}.get(label.split(": ")[1].split(",")[0], "o")
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], style, color=colour, marker=marker, label=label)
    titles = ("Environment (one env): step + observation, Vicsek dynamics", "Training: rollout + update")
    for ax, title in zip(axes, titles, strict=True):
        ax.set_xlabel("agents N")
        ax.set_ylabel("cost per agent-step (µs, wall clock)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120)


def find(records, **kw):
    return [r for r in records if all(r.get(k) == v for k, v in kw.items()) and r.get("agent_steps_per_s")]


def targets(records: list[dict], threads: int = 1) -> list[tuple[str, str, str]]:
    """(target, measured, met / missed) for the issue's targets, from the records at `threads`."""
    out = []
    for scen in ("vicsek", "rendezvous"):
        base = find(records, benchmark="step_obs", scenario=scen, n_agents=100, n_envs=1, threads=threads)
        rows = [
            r
            for r in find(records, benchmark="step_obs", scenario=scen, n_envs=1, threads=threads)
            if r["n_agents"] >= 100
        ]
        if base and rows:
            ratio = max(cost_us(r) for r in rows) / cost_us(base[0])
            worst, top = max(rows, key=cost_us), max(r["n_agents"] for r in rows)
            out.append(
                (
                    f"{scen} step + observation: cost per agent-step within 2x of N = 100, to N = 100,000",
                    f"worst {ratio:.2f}x (N = {worst['n_agents']:,}); largest N = {top:,}",
                    "met" if ratio <= 2 and top >= 100_000 else "missed",
                )
            )
    for n in (1000, 10_000, 100_000):
        ours = find(records, benchmark="vicsek_dynamics", impl="psairl_jax", n_agents=n, threads=threads)
        pv = find(records, benchmark="vicsek_dynamics", impl="pyvicsek", n_agents=n, threads=threads)
        eq = find(records, benchmark="vicsek_dynamics", impl="esquilax", n_agents=n, threads=threads)
        if ours and pv and eq:
            a, b, c = (x[0]["agent_steps_per_s"] for x in (ours, pv, eq))
            at = f"{threads} thread{'s' if threads > 1 else ''}"
            out.append(
                (
                    f"Vicsek dynamics N = {n:,}: >= 1.0x pyvicsek and >= 3x esquilax ({at})",
                    f"{fmt_rate(a)} vs {fmt_rate(b)} ({a / b:.2f}x) and {fmt_rate(c)} ({a / c:.1f}x)",
                    "met" if a >= b and a >= 3 * c else "missed",
                )
            )
    for scen in ("vicsek", "rendezvous"):
        rows = find(records, benchmark="step_obs", scenario=scen, n_agents=20, threads=threads)
        rows = [r for r in rows if r["n_envs"] >= 64]
        if rows:
            top = max(rows, key=lambda r: r["agent_steps_per_s"])
            best = top["agent_steps_per_s"]
            out.append(
                (
                    f"{scen} step + observation, N = 20, 64+ environments: >= 3 M agent-steps/s",
                    with_cpu_rate(fmt_rate(best), top),
                    "met" if best >= 3e6 else "missed",
                )
            )
    if threads != 1:  # training is measured at one thread only
        return out
    airl = find(records, benchmark="train", algo="ps-airl", n_agents=10_000)
    if airl:
        a = airl[0]
        ok = a["agent_steps_per_s"] >= 5e4 and a["peak_rss_bytes"] <= 4 * 2**30
        got = f"{with_cpu_rate(fmt_rate(a['agent_steps_per_s']), a)}, {a['peak_rss_bytes'] / 2**30:.1f} GiB"
    else:
        ok, got = False, "not measured"
    out.append(("PS-AIRL training at N = 10,000: >= 50 k agent-steps/s, <= 4 GiB", got, "met" if ok else "missed"))
    upd = sorted(
        (r for r in find(records, benchmark="train") if r.get("flops_fraction")), key=lambda r: r["flops_fraction"]
    )
    if upd:
        lo, hi = upd[0], upd[-1]
        good = sum(r["flops_fraction"] >= 0.35 for r in upd)
        out.append(
            (
                "PPO update >= 35 % of the dense-matmul rate (same run, same threads)",
                f"{100 * lo['flops_fraction']:.0f} % ({lo['algo']}, N = {lo['n_agents']:,}) to "
                f"{100 * hi['flops_fraction']:.0f} % ({hi['algo']}, N = {hi['n_agents']:,}); "
                f"{good} of {len(upd)} configurations reach 35 %",
                "met" if good == len(upd) else "missed",
            )
        )
    return out


def pivot(records: list[dict], threads: int) -> str:
    """One row per measurement, implementation (and batch of environments), one column per N:
    agent-steps/s (the child's peak resident MiB)."""
    rows: dict[str, dict] = {}
    for r in records:
        if not r.get("agent_steps_per_s") or r["threads"] != threads:
            continue
        if r["benchmark"] == "train":
            what = f"train {r['algo']} ({r['scenario']}, E x T per N)"
        else:
            what = f"{r['benchmark']} {r['scenario']}: {r['impl']}"
            what += f", {r['n_envs']} envs" if r.get("n_envs", 1) != 1 else ""
        rows.setdefault(what, {})[r["n_agents"]] = r
    sizes = sorted({n for row in rows.values() for n in row})
    head = [f"{threads} thread{'s' if threads > 1 else ''}: agent-steps/s (peak MiB)"] + [f"N = {n:,}" for n in sizes]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * len(sizes)]
    for what, row in rows.items():
        cells = [
            f"{fmt_rate(row[n]['agent_steps_per_s'])} ({row[n]['peak_rss_bytes'] / 2**20:,.0f})" if n in row else "-"
            for n in sizes
        ]
        lines.append(f"| {what} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(records: list[dict], meta: dict | None = None, full: bool = False) -> str:
    """README tables: agent-steps/s (peak MiB) against N per thread count, the issue's targets, and with
    `full` every record."""
    out = []
    for th in sorted({r["threads"] for r in records if r.get("agent_steps_per_s")}):
        out += [pivot(records, th), ""]
    text = "\n".join(out) + "\n" + targets_markdown(records, meta)
    return text + ("\n\n" + records_markdown(records) if full else "")


def records_markdown(records: list[dict]) -> str:
    """Every record: rates and memory."""
    lines = [
        "| benchmark | scenario | impl | threads | N | E | agent-steps/s | µs / agent-step | method | "
        "peak RSS MiB | compiled MiB |",
        "|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    key = lambda r: (
        r["benchmark"],
        r.get("scenario") or "",
        r.get("algo") or "",
        r["impl"] or "",
        r["threads"],
        r.get("n_envs", 1) if r["benchmark"] != "train" else 0,
        r.get("n_agents") or 0,
    )
    for r in sorted((r for r in records if r.get("agent_steps_per_s")), key=key):
        what = r["benchmark"] + (f" {r['algo']}" if r.get("algo") else "")
        mib = lambda b: "-" if not b else f"{b / 2**20:,.1f}"
        lines.append(
            f"| {what} | {r.get('scenario', '-')} | {r['impl']} | {r['threads']} | {r['n_agents']:,} | "
            f"{r.get('n_envs', 1)} | {fmt_rate(r['agent_steps_per_s'])} | {cost_us(r):.3g} | "
            f"{r.get('neighbour_method') or '-'} | {mib(r.get('peak_rss_bytes'))} | {mib(r.get('compiled_bytes'))} |"
        )
    failed = [r for r in records if r.get("failed")]
    for r in failed:
        lines.append(f"\nNot measured: {r['benchmark']} {r['failed']} at {r['threads']} thread(s): {r['error']}")
    return "\n".join(lines)


def targets_markdown(records: list[dict], meta: dict | None = None) -> str:
    """The issue's targets, met or missed, per thread count; the load average of the run."""
    lines = []
    for th in sorted({r["threads"] for r in records if r.get("agent_steps_per_s")}):
        lines += ["", f"| target (issue 16) | measured ({th} thread{'s' if th > 1 else ''}) | |", "|---|---|---|"]
        lines += [f"| {t} | {m} | {ok} |" for t, m, ok in targets(records, th)]
    if meta:
        la = meta.get("load_average_start"), meta.get("load_average_end")
        lines += [
            "",
            f"Load average (1 min) at start / end: {la[0]:.1f} / {la[1]:.1f} on {meta.get('cpus')} CPUs; "
            f"total {meta.get('total_s', 0) / 60:.0f} min.",
        ]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run in seconds, same records: N = 10, one thread, tiny training (not a measurement)",
    )
    p.add_argument("--json", metavar="PATH", help="write {meta, records} to PATH")
    p.add_argument("--plot", metavar="PATH", help="log-log plot of cost per agent-step against N")
    p.add_argument("--markdown", metavar="JSON", help="print the README tables of a saved run (and --plot it)")
    p.add_argument("--all", action="store_true", help="with --markdown: also a table of every record")
    p.add_argument("--only", help="comma-separated kinds to run (step_obs, step_env, dynamics, train)")
    p.add_argument("--threads", help="comma-separated thread counts for step_obs and dynamics (default: 1,2; quick: 1)")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        kind, threads, *spec = args.child
        child(kind, int(threads), spec, args.quick)
        return 0
    if args.markdown:
        with open(args.markdown) as fh:
            saved = json.load(fh)
        print(markdown(saved["records"], saved.get("meta"), full=args.all))
        if args.plot:  # redraw the figure of the saved run
            plot(saved["records"], args.plot)
        return 0

    started, load_start = time.perf_counter(), os.getloadavg()[0]
    print(f"{os.cpu_count()} CPUs, load average {load_start:.1f}", flush=True)
    records: list[dict] = []

    def log(r):
        print(
            f"  {r['benchmark']:15s} {r.get('scenario', r.get('algo', '')):10s} {r['impl']:10s} "
            f"{r['threads']} thr N={r['n_agents']:<6d} E={r.get('n_envs', 1):<3d} "
            f"{fmt_rate(r['agent_steps_per_s']):>9s} agent-steps/s  peak {r['peak_rss_bytes'] / 2**20:,.0f} MiB  "
            f"(t = {time.perf_counter() - started:.0f} s)",
            flush=True,
        )

    only = set(args.only.split(",")) if args.only else None
    counts = tuple(int(t) for t in args.threads.split(",")) if args.threads else None
    missing = missing_peers() if only is None or "dynamics" in only else []
    for impl in missing:
        print(f"  {impl} is not installed: skipping it", flush=True)
        records.append(dict(benchmark="vicsek_dynamics", impl=impl, skipped="not installed", agent_steps_per_s=None))
    impls = tuple(i for i in ("psairl_jax", *PEERS) if i not in missing)
    for kind, threads, spec in plan(args.quick, counts, impls):
        if only is None or kind in only:
            records += run_child(kind, threads, spec, args.quick, log)
    meta = run_info(
        args.quick,
        started,
        load_average_start=load_start,
        load_average_end=os.getloadavg()[0],
        command=" ".join(["python", "benchmarks/scaling.py", *(argv or sys.argv[1:])]),
    )
    print()
    print(markdown(records, meta, full=True))
    if args.json:
        write_json(args.json, {"meta": meta, "records": records})
        print(f"\nwrote {len(records)} records to {args.json}")
    if args.plot:
        plot(records, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
