"""Environment throughput and scaling: agent-steps per second of the swarm environments.

Three measurements, printed as a markdown table and optionally saved as JSON records:

1. ``step_obs``: `env.step_env` (kinematics + eq. 14 observation + reward) under `jit(vmap)` inside
   a `lax.scan` over steps, random actions, for both scenarios at several N and batch sizes E.
   The scan carries the observation, as a rollout does, so it is really computed and stored.
2. ``vicsek_dynamics``: the Vicsek model alone (rule expert + kinematics: `env.expert_action` +
   `env.dynamics`, no observation) against the `pyvicsek` package (PyPI, import name `vicsek`,
   its C++ kernel forced to one thread) at the same N, density (10 agents per unit area,
   world_size = sqrt(N / 10)), radius 0.3, speed 0.03 and noise 0.3, from a random start for the
   same number of steps. (pyvicsek's noise 0.3 is vectorial, ours an angle uniform in
   [-0.15, 0.15]; both are "noise 0.3" in their own model.) psairl_jax is measured with XLA's
   default threads and, in a subprocess, with one thread (impl ``psairl_jax_1thread``).
3. ``memory``: N = 10,000 in one environment: the compiled step's memory (arguments + outputs +
   temporaries, from `memory_analysis()`) and the peak resident memory of a subprocess that
   builds and runs it (`resource.getrusage`).

Timings: compile time (lower + compile) is reported apart from run time; the run time is the
best of a few repetitions of the compiled scan after one warm-up call (wall clock,
block_until_ready). Usage::

    python benchmarks/env_scaling.py [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time

from bench_io import run_info, write_json

SIZES = (5, 10, 20, 100, 1000, 10000)
QUICK_SIZES = (10,)  # --quick: a smoke run in seconds that writes the same records (not a measurement)
QUICK_DYNAMICS = ((10, 8), (100, 1))
QUICK_MEMORY_N = 1000
ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def batch_sizes(n: int, quick: bool) -> tuple[int, ...]:
    if quick:
        return (8,) if n <= 20 else (1,)
    if n <= 20:
        return (1, 64, 256)
    if n <= 100:
        return (1, 64)
    return (1,)


def n_steps(scenario: str, n: int, e: int, quick: bool) -> int:
    """Steps per timed call: about 2 M agent-steps, at least 2, at most 200.

    --quick: 10 steps. Rendezvous above 1,000 agents: 2 steps (its world is one cell of radius R = 70, so every
    step is O(N^2): all pairs for eq. 11 and the K nearest among all agents).
    """
    if scenario == "rendezvous" and n > 1000:
        return 2
    if quick:
        return 10
    target = 2e6
    return int(min(200, max(2, target // (n * e))))


def make_env(scenario: str, n: int):
    from psairl_jax.envs import make

    if scenario == "vicsek":
        return make("vicsek", n_agents=n, world_size=math.sqrt(n / 10))
    return make("rendezvous", n_agents=n)  # the scenario's own world (100 x 100, R = 70)


def timed(fn, args, reps: int):
    """(compile_s, best run_s, its cpu_s, compiled) of jit(fn)(*args).

    Lower + compile is timed apart; then one warm-up call and `reps` timed calls (wall clock,
    block_until_ready). cpu_s is the process CPU time of the fastest call (all threads): on a
    shared machine it shows how much of the wall time was spent waiting for a core.
    """
    import jax

    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(*args))  # warm-up
    best, best_cpu = math.inf, math.inf
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if wall < best:
            best, best_cpu = wall, cpu
    return compile_s, best, best_cpu, compiled


def bench_step_obs(scenario: str, n: int, e: int, quick: bool) -> dict:
    """step_env + observation, jit(vmap) over E envs in a lax.scan over steps.

    The random actions (env.random_action) are drawn before the timed scan and fed to it as xs,
    so the timing is the environment's own (a policy, not a random generator, acts in training).
    """
    import jax
    import jax.numpy as jnp

    env, params = make_env(scenario, n)
    steps = n_steps(scenario, n, e, quick)
    keys = jax.random.split(jax.random.key(0), e)
    obs, state = jax.vmap(env.reset, (0, None))(keys, params)
    draw = jax.jit(jax.vmap(jax.vmap(env.random_action, (0, None)), (0, None)))
    actions = draw(jax.random.split(jax.random.key(1), (steps, e)), params)  # [T, E, N, 2]
    step = jax.vmap(env.step_env, (0, 0, 0, None))

    def run(obs, state, actions):
        def body(carry, action):
            obs, state, total = carry
            obs, state, reward, _ = step(keys, state, action, params)
            return (obs, state, total + jnp.sum(reward)), None

        return jax.lax.scan(body, (obs, state, jnp.zeros(())), actions)[0]

    reps = 2 if n * e * steps > 5e6 or n >= 10000 else 3
    compile_s, run_s, cpu_s, _ = timed(run, (obs, state, actions), 1 if n >= 10000 else reps)
    return dict(
        benchmark="step_obs",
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
        world_size=float(params.world_size),
        actions="random",
        obs_size=env.obs_size,
    )


def vicsek_steps(n: int, quick: bool) -> int:
    if quick:
        return 10
    return 200 if n <= 1000 else 100


def bench_vicsek_jax(n: int, e: int, quick: bool, steps: int | None = None) -> dict:
    import jax

    from psairl_jax.envs import order_parameter

    env, params = make_env("vicsek", n)
    if steps is None:
        steps = vicsek_steps(n, quick) if e == 1 else n_steps("vicsek", n, e, quick)
    _, state = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.key(0), e), params)
    expert = jax.vmap(env.expert_action, (0, 0, None))
    dynamics = jax.vmap(env.dynamics, (0, 0, None))

    def run(state, key):
        def body(state, k):
            return dynamics(state, expert(jax.random.split(k, e), state, params), params), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    compile_s, run_s, cpu_s, compiled = timed(run, (state, jax.random.key(1)), 3)
    final = compiled(state, jax.random.key(1))
    order = float(jax.vmap(order_parameter)(final.heading).mean())
    return dict(
        benchmark="vicsek_dynamics",
        scenario="vicsek",
        impl="psairl_jax",
        n_agents=n,
        n_envs=e,
        steps=steps,
        agent_steps_per_s=n * e * steps / run_s,
        compile_s=compile_s,
        run_s=run_s,
        cpu_s=cpu_s,
        neighbour_method=env.neighbour_method,
        world_size=float(params.world_size),
        final_order=order,
    )


def bench_pyvicsek(n: int, quick: bool, steps: int | None = None, threads: int = 1) -> dict:
    import numpy as np
    import vicsek

    vicsek.use_kernel(vicsek.kernel_available(), threads=threads)  # the C++ kernel (default: one thread)
    steps = vicsek_steps(n, quick) if steps is None else steps
    length = math.sqrt(n / 10)
    best, best_cpu, model = math.inf, math.inf, None
    for rep in range(3):
        particles = vicsek.initialize_random_particles(n, length, 0.03, 2, seed=rep)
        model = vicsek.Vicsek(
            length, particles, interaction_range=0.3, speed=0.03, noise_factor=0.3, timestep=1, use_pbc=True, seed=rep
        )
        t, c = time.perf_counter(), time.process_time()
        for _ in range(steps):
            model.step()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if wall < best:
            best, best_cpu = wall, cpu
    return dict(
        benchmark="vicsek_dynamics",
        scenario="vicsek",
        impl="pyvicsek",
        n_agents=n,
        n_envs=1,
        steps=steps,
        agent_steps_per_s=n * steps / best,
        compile_s=0.0,
        run_s=best,
        cpu_s=best_cpu,
        world_size=length,
        final_order=float(model.order_parameter()),
        kernel=bool(vicsek.kernel_enabled()),
        threads=int(vicsek.kernel_threads()),
        version=getattr(vicsek, "__version__", "0.3"),
        noise_model="vectorial",
        mean_speed_check=float(np.linalg.norm(model.velocities, axis=1).mean()),
    )


def memory_record(scenario: str, n: int) -> dict:
    """Compiled memory of one jitted step_env (arguments, outputs, temporaries) at N agents, E = 1."""
    import jax

    env, params = make_env(scenario, n)
    obs, state = env.reset(jax.random.key(0), params)
    action = env.random_action(jax.random.key(1), params)
    step = jax.jit(lambda k, s, a: env.step_env(k, s, a, params))
    mem = step.lower(jax.random.key(2), state, action).compile().memory_analysis()
    total = mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
    return dict(
        benchmark="memory",
        scenario=scenario,
        impl="psairl_jax",
        n_agents=n,
        n_envs=1,
        agent_steps_per_s=None,
        compile_s=None,
        neighbour_method=env.neighbour_method,
        compiled_bytes=int(total),
        temp_bytes=int(mem.temp_size_in_bytes),
        argument_bytes=int(mem.argument_size_in_bytes),
        output_bytes=int(mem.output_size_in_bytes),
    )


def peak_rss_child(scenario: str, n: int) -> None:
    """Subprocess body: build, compile and run a few steps at N agents; print the peak RSS in bytes."""
    import jax

    env, params = make_env(scenario, n)
    obs, state = env.reset(jax.random.key(0), params)
    step = jax.jit(lambda k, s, a: env.step_env(k, s, a, params))
    for t in range(3):
        action = env.random_action(jax.random.key(t), params)
        obs, state, reward, info = step(jax.random.key(t), state, action)
    jax.block_until_ready(obs)
    print(peak_rss_bytes())


def peak_rss_bytes() -> int:
    """This process's peak resident memory: VmHWM from /proc (Linux), else getrusage.

    (On Linux ru_maxrss survives fork + exec, so a child spawned by a big parent would report the
    parent's peak; VmHWM belongs to the child's own address space.)
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # kilobytes on Linux


def run_child(args: list[str], env_extra: dict | None = None, timeout: float = 600) -> str:
    env = dict(os.environ, **(env_extra or {}))
    out = subprocess.run(
        [sys.executable, __file__, *args], capture_output=True, text=True, env=env, timeout=timeout, check=True
    )
    return out.stdout.strip().splitlines()[-1]


def fmt_rate(r):
    if r is None:
        return "-"
    return f"{r / 1e6:.2f} M" if r >= 1e5 else f"{r / 1e3:.1f} k"


def table(records: list[dict]) -> str:
    lines = [
        "| benchmark | scenario | impl | N | E | steps | agent-steps/s | per CPU-s | compile s | method | notes |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in records:
        if r.get("skipped"):
            lines.append(
                f"| {r['benchmark']} | {r['scenario']} | {r['impl']} | | | | | | | | skipped: {r['skipped']} |"
            )
            continue
        if r["benchmark"] == "memory":
            note = f"compiled {r['compiled_bytes'] / 2**20:.0f} MiB"
            if r.get("peak_rss_bytes"):
                note += f", peak RSS {r['peak_rss_bytes'] / 2**20:.0f} MiB"
            note += " (fits 2 GiB)" if r.get("fits_2gib") else " (over 2 GiB)"
        else:
            note = f"order {r['final_order']:.2f}" if "final_order" in r else ""
        comp = "-" if r.get("compile_s") is None else f"{r['compile_s']:.1f}"
        per_cpu = r["agent_steps_per_s"] * r["run_s"] / r["cpu_s"] if r.get("cpu_s") else None
        lines.append(
            f"| {r['benchmark']} | {r['scenario']} | {r['impl']} | {r['n_agents']} | {r['n_envs']} | "
            f"{r.get('steps', '-')} | {fmt_rate(r.get('agent_steps_per_s'))} | {fmt_rate(per_cpu)} | {comp} | "
            f"{r.get('neighbour_method', '-')} | {note} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run in seconds: N = 10 and 100, 10 steps (same records, not a measurement)",
    )
    p.add_argument("--json", metavar="PATH", help="also write the records to PATH as a JSON list")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:  # internal: subprocess measurements
        kind, *rest = args.child
        if kind == "rss":
            peak_rss_child(rest[0], int(rest[1]))
        elif kind == "vicsek":
            print(json.dumps(bench_vicsek_jax(int(rest[0]), 1, rest[1] == "quick")))
        return 0

    import jax

    records: list[dict] = []
    started = time.perf_counter()

    def add(rec):
        records.append(rec)
        rate = rec.get("agent_steps_per_s")
        print(
            f"  {rec['benchmark']:15s} {rec['scenario']:10s} {rec['impl']:18s} N={rec['n_agents']:<6d} "
            f"E={rec['n_envs']:<4d} {fmt_rate(rate):>9s} agent-steps/s  "
            f"(t = {time.perf_counter() - started:.0f} s)",
            flush=True,
        )

    sizes = QUICK_SIZES if args.quick else SIZES
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs", flush=True)
    for scenario in ("vicsek", "rendezvous"):
        for n in sizes:
            for e in batch_sizes(n, args.quick):
                add(bench_step_obs(scenario, n, e, args.quick))

    dyn_sizes = QUICK_DYNAMICS if args.quick else ((20, 64), (20, 256), (1000, 1), (10000, 1))
    for n, e in dyn_sizes:
        add(bench_vicsek_jax(n, e, args.quick))
    for n, e in dyn_sizes if not args.quick else ():
        if e == 1:
            rec = json.loads(run_child(["--child", "vicsek", str(n), "full"], {"XLA_FLAGS": ONE_THREAD}))
            rec["impl"] = "psairl_jax_1thread"
            add(rec)
    try:
        for n, e in dyn_sizes:
            if e == 1:
                add(bench_pyvicsek(n, args.quick))
    except ImportError:
        print("  pyvicsek is not installed: skipping the comparison", flush=True)
        records.append(
            dict(benchmark="vicsek_dynamics", scenario="vicsek", impl="pyvicsek", skipped="pyvicsek is not installed")
        )

    for scenario in ("vicsek",) if args.quick else ("vicsek", "rendezvous"):
        rec = memory_record(scenario, QUICK_MEMORY_N if args.quick else 10000)
        if not args.quick:
            rec["peak_rss_bytes"] = int(run_child(["--child", "rss", scenario, "10000"]))
        worst = max(rec["compiled_bytes"], rec.get("peak_rss_bytes", 0))
        rec["fits_2gib"] = worst <= 2 * 2**30
        add(rec)

    meta = run_info(args.quick, started)
    for r in records:
        r.update(meta)
    print()
    print(table(records))
    if args.json:
        write_json(args.json, records)
        print(f"\nwrote {len(records)} records to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
