"""Training throughput: agent-steps per second of PS-PPO and PS-AIRL (rollout + update), steady state.

For each algorithm (``ppo``: PS-PPO on rendezvous with its true reward; ``ps-airl``: PS-AIRL on
Vicsek with rule-expert demonstrations) and each swarm size N, one subprocess builds the
pipeline's configuration (4 PPO epochs x 4 minibatches, 64 x 64 networks; PS-AIRL: g and h 64 x 64,
16 discriminator steps of 2048 + 2048 samples), compiles the training program exactly as
`loop.fit` does (`jit(Trainer.run)` of a chunk of iterations: compile time reported apart), runs it
once to warm up and then times it (best of a few calls). It also times the three parts of an
iteration on their own (rollout, discriminator update, PPO update), counts the FLOPs of the PPO
update from XLA's `cost_analysis()` of one minibatch step (times epochs x minibatches: XLA counts a
loop body once), and reports the update's achieved FLOP/s as a fraction of this machine's dense
float32 matmul rate (a jitted 2048 x 2048 matmul, best of several, timed in the same subprocess in
alternation with the update, so that both see the same load on a shared machine), and
the subprocess's peak resident memory (`resource.getrusage`).

E (envs) and T (steps per rollout) are chosen per N so that a batch holds about 40-64 k
agent-steps; they are reported with every record. Vicsek keeps the density of its N = 20 default
(20 agents per unit area: world side sqrt(N / 20), never below 1); rendezvous uses its own world.

A second measurement (PS-PPO, not in --quick) trains 8 seeds in one `jit(vmap(iteration))`
against 1 seed at N = 20 and reports the wall-time ratio, and the ratio of process CPU times (on a
shared machine a long call is preempted more often than a short one, which inflates the wall
ratio). One iteration per call: on XLA:CPU a vmapped scan over iterations was seen to wedge the
thread pool (see psairl_jax/sweep.py).

--quick: a smoke run that writes the same records in seconds, not a measurement: N = 20 only with
E x T = 1 x 16, one timed call, a 20-step BC warm start and about 2,000 demonstration rows, only the
PPO update timed apart (for the FLOP fraction), a 512^3 matmul reference, and the vmap measurement
with 2 seeds.

    python benchmarks/train_throughput.py [--quick] [--json PATH] [--xla-flags FLAGS]

`--xla-flags` is passed to every subprocess as XLA_FLAGS (to compare XLA:CPU options).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import time

from bench_io import run_info, write_json

ALGOS = ("ppo", "ps-airl")
SIZES = (5, 20, 100, 1000)
QUICK_SIZES = (20,)
# (E, T) per N: about 40-64 k agent-steps per iteration
SHAPES = {5: (64, 128), 20: (16, 128), 100: (4, 128), 1000: (1, 64)}
QUICK_SHAPES = {20: (1, 16)}
VMAP_SEEDS = 8
QUICK_VMAP_SEEDS = 2
QUICK_BC_STEPS = 20  # --quick: BC warm-start steps (the shipped 2,000 take seconds of their own)
QUICK_DEMO_ROWS = 2_000
MATMUL_SIZE, QUICK_MATMUL_SIZE = 2048, 512
VICSEK_DENSITY = 20.0  # agents per unit area of PS-AIRL's Vicsek world here (its N = 20 default)


# --------------------------------------------------------------------------- helpers


def best_time(fn, reps: int) -> float:
    """Best wall time of `reps` calls of fn() (each blocked until ready) after one warm-up call."""
    return best_times(fn, reps)[0]


def best_times(fn, reps: int) -> tuple[float, float]:
    """(best wall time, process CPU time of that call) of `reps` calls of fn() after a warm-up.

    On a shared machine the CPU time shows how much of the wall time this process really ran.
    """
    import jax

    jax.block_until_ready(fn())
    best, best_cpu = math.inf, math.inf
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if wall < best:
            best, best_cpu = wall, cpu
    return best, best_cpu


def matmul_flops_per_s(n: int = 2048, reps: int = 10) -> float:
    """Dense float32 matmul FLOP/s of this machine: jitted n x n @ n x n, best of `reps`."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    f = jax.jit(jnp.matmul)
    return 2.0 * n**3 / best_time(lambda: f(a, b), reps)


def flops_of(compiled) -> float:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return float(cost.get("flops", float("nan")))


def split(batch: int, rows: int) -> int:
    """The number of minibatches (at least 4, dividing `batch`) whose size is nearest `rows`."""
    ways = [m for m in range(4, max(4, batch // max(1, rows // 2)) + 1) if batch % m == 0] or [4]
    return min(ways, key=lambda m: (abs(batch / m - rows), m))


def make_config(
    algo: str,
    n: int,
    e: int,
    t: int,
    density: float = VICSEK_DENSITY,
    minibatch_rows: int | None = None,
    bc_steps: int | None = None,
    disc: tuple[int, int] | None = None,
):
    """The pipeline's configuration with E envs of T steps; Vicsek's world side sqrt(N / density),
    never below 1 (its default); 4 PPO minibatches, or with `minibatch_rows` the number (`split`)
    that gives minibatches nearest that many rows; `bc_steps` replaces PS-AIRL's BC warm start;
    `disc` = (steps, batch) replaces its discriminator's steps per iteration and batch."""
    from psairl_jax.pipeline import default_airl_config, default_expert_config

    if algo == "ppo":
        cfg = default_expert_config(n)
    else:
        cfg = default_airl_config("vicsek", n)
        if n > density:
            cfg = dataclasses.replace(cfg, env_overrides=(("world_size", math.sqrt(n / density)),))
    if bc_steps is not None and algo != "ppo":
        cfg = cfg.with_fields(bc_warm_start=bc_steps)
    if disc is not None and algo != "ppo":
        cfg = cfg.with_fields(disc_steps=disc[0], disc_batch=disc[1])
    minibatches = 4 if minibatch_rows is None else split(n * e * t, minibatch_rows)
    return cfg.with_fields(n_envs=e, n_steps=t, n_epochs=4, n_minibatches=minibatches, hidden=(64, 64))


def demo_shape(n: int, max_steps: int, rows: int | None = None) -> tuple[int, int]:
    """(episodes, steps per episode) of the rule expert's demonstrations for N agents: 2 to 10
    episodes of about 20,000 agent-steps' worth (the pipeline's usual sets), full length; with `rows`,
    episodes cut short so that the set holds at most about `rows` transitions (bounded memory:
    each transition is 2 observations)."""
    episodes = max(2, min(10, 20_000 // n))
    steps = max_steps if rows is None else max(1, min(max_steps, rows // (episodes * n)))
    return episodes, steps


def make_expert(trainer, n_episodes: int, steps: int | None = None):
    """Rule-expert demonstrations of `n_episodes` episodes of `steps` steps (default: the
    environment's full episode), folded into the discriminator's expert sampler."""
    import jax

    from psairl_jax.evaluate import expert_act
    from psairl_jax.pipeline import collect_demos
    from psairl_jax.train import expert_from_demos

    env, params = trainer.env, trainer.env_params
    if steps is not None and steps != env.max_steps:  # same dynamics and observation, shorter episodes
        env = dataclasses.replace(env, max_steps=steps)
    demos = collect_demos(
        env, params, expert_act(env, params), jax.random.key(1), n_episodes, seed=0, score=None, source="rule"
    )
    return expert_from_demos(demos, params)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kilobytes on Linux


# --------------------------------------------------------------------------- subprocess bodies


def bench_config(
    algo: str,
    n: int,
    e: int,
    t: int,
    reps: int,
    chunk: int,
    parts: bool,
    density: float = VICSEK_DENSITY,
    demo_rows: int | None = None,
    minibatch_rows: int | None = None,
    quick: bool = False,
    disc: tuple[int, int] | None = None,
) -> dict:
    """One configuration: compile, steady-state throughput, parts, FLOPs, peak memory.

    PS-AIRL's Vicsek world has `density` agents per unit area; its demonstrations (`demo_shape`)
    are bounded to about `demo_rows` transitions when given; `minibatch_rows`: see `make_config`.
    quick: QUICK_BC_STEPS of BC, at most QUICK_DEMO_ROWS demonstrations, a QUICK_MATMUL_SIZE matmul.
    disc: (steps, batch) of the discriminator in place of the shipped ones (`make_config`).
    """
    import jax
    import jax.numpy as jnp
    import optax

    from psairl_jax import ppo
    from psairl_jax.train import Trainer

    cfg = make_config(algo, n, e, t, density, minibatch_rows, QUICK_BC_STEPS if quick else None, disc)
    trainer = Trainer(cfg)
    hp = cfg.hparams
    episodes, steps = demo_shape(n, trainer.env.max_steps, QUICK_DEMO_ROWS if quick else demo_rows)
    expert = make_expert(trainer, episodes, steps) if trainer.airl else None
    runner = jax.jit(trainer.init)(jax.random.key(0), hp, expert)

    t0 = time.perf_counter()
    run = jax.jit(trainer.run, static_argnums=3).lower(runner, hp, expert, chunk).compile()
    compile_s = time.perf_counter() - t0
    state = {"r": runner}

    def one_chunk():
        state["r"], metrics = run(state["r"], hp, expert)
        return state["r"], metrics

    run_s, cpu_s = best_times(one_chunk, reps)
    rec = dict(
        benchmark="train_throughput",
        algo=algo,
        scenario=cfg.scenario,
        n_agents=n,
        n_envs=e,
        n_steps=t,
        batch=cfg.batch_size,
        n_epochs=cfg.ppo.n_epochs,
        n_minibatches=cfg.ppo.n_minibatches,
        hidden=list(cfg.ppo.hidden),
        disc_steps=cfg.airl.disc_steps if trainer.airl else None,
        disc_batch=cfg.airl.disc_batch if trainer.airl else None,
        neighbour_method=trainer.env.neighbour_method,
        iterations_per_call=chunk,
        world_size=float(trainer.env_params.world_size),
        demo_episodes=episodes if trainer.airl else None,
        demo_steps=steps if trainer.airl else None,
        demo_rows=int(expert.rows()) if trainer.airl else None,
        agent_steps_per_s=chunk * cfg.batch_size / run_s,
        iteration_s=run_s / chunk,
        compile_s=compile_s,
        iteration_cpu_s=cpu_s / chunk,
        agent_steps_per_cpu_s=chunk * cfg.batch_size / cpu_s,
    )

    # FLOPs of one PPO minibatch step (XLA's count), times epochs x minibatches
    mb, d = cfg.batch_size // cfg.ppo.n_minibatches, trainer.env.obs_size
    opt = trainer.optimizer(hp)
    r = state["r"]

    def minibatch_step(params, opt_state, data):
        g = jax.grad(
            lambda p: ppo.ppo_loss(
                p, trainer.policy_apply, trainer.value_apply, data, hp.clip_eps, hp.vf_coef, hp.ent_coef, hp.vf_clip
            )[0]
        )(params)
        upd, opt_state = opt.update(g, opt_state, params)
        return optax.apply_updates(params, upd), opt_state

    z = jnp.zeros
    mb_data = ppo.PPOBatch(z((mb, d)), z((mb, 2)), z((mb,)), z((mb,)), z((mb,)), z((mb,)))
    step_flops = flops_of(jax.jit(minibatch_step).lower(r.params, r.opt_state, mb_data).compile())
    rec["update_flops"] = step_flops * cfg.ppo.n_epochs * cfg.ppo.n_minibatches

    k = jax.random.key(3)
    collect = jax.jit(trainer._collect)
    _, traj, _ = collect(r, k)
    b = cfg.batch_size
    batch = ppo.PPOBatch(
        trainer.normalize(r.norm, traj.obs).reshape(b, d),
        traj.u.reshape(b, 2),
        traj.log_prob.reshape(b),
        jax.random.normal(k, (b,)),
        traj.value.reshape(b),
        traj.value.reshape(b),
    )
    update = jax.jit(trainer._ppo_update)
    # the update and the matmul reference are timed in alternation, so both see the same machine load
    rec["ppo_update_s"], rec["matmul_flop_per_s"] = math.inf, 0.0
    for _ in range(reps + 2):
        rec["ppo_update_s"] = min(rec["ppo_update_s"], best_time(lambda: update(r, hp, batch, k), 1))
        size = QUICK_MATMUL_SIZE if quick else MATMUL_SIZE
        rec["matmul_flop_per_s"] = max(rec["matmul_flop_per_s"], matmul_flops_per_s(size, reps=3))
    rec["update_flop_per_s"] = rec["update_flops"] / rec["ppo_update_s"]
    rec["flops_fraction"] = rec["update_flop_per_s"] / rec["matmul_flop_per_s"]
    rec["rollout_s"] = rec["disc_s"] = rec["other_s"] = None
    if parts:
        rec["rollout_s"] = best_time(lambda: collect(r, k), reps + 2)
        if trainer.airl:
            flat = (
                traj.obs.reshape(b, d),
                jnp.clip(traj.u, -1, 1).reshape(b, 2),
                traj.next_obs.reshape(b, d),
                traj.log_prob.reshape(b),
            )
            disc = jax.jit(trainer._disc_update)
            rec["disc_s"] = best_time(lambda: disc(r, hp, expert, flat, k), reps + 2)
        rec["other_s"] = rec["iteration_s"] - rec["rollout_s"] - rec["ppo_update_s"] - (rec["disc_s"] or 0.0)
    rec["peak_rss_mb"] = peak_rss_mb()
    return rec


def bench_vmap(algo: str, n: int, e: int, t: int, seeds: int, reps: int) -> dict:
    """Wall time of one iteration for 1 seed and for `seeds` seeds in one jit(vmap(iteration))."""
    import jax

    from psairl_jax.train import Trainer

    cfg = make_config(algo, n, e, t)
    trainer = Trainer(cfg)
    hp = cfg.hparams
    expert = make_expert(trainer, 10) if trainer.airl else None
    one = jax.jit(trainer.iteration)
    r1 = jax.jit(trainer.init)(jax.random.key(0), hp, expert)
    many = jax.jit(jax.vmap(trainer.iteration, in_axes=(0, None, None)))
    rb = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))(
        jax.random.split(jax.random.key(0), seeds), hp, expert
    )
    s1, c1 = best_times(lambda: one(r1, hp, expert), reps + 2)
    sb, cb = best_times(lambda: many(rb, hp, expert), reps)
    return dict(
        benchmark="vmap_seeds",
        algo=algo,
        scenario=cfg.scenario,
        n_agents=n,
        n_envs=e,
        n_steps=t,
        batch=cfg.batch_size,
        seeds=seeds,
        one_seed_s=s1,
        many_seeds_s=sb,
        ratio=sb / s1,
        cpu_ratio=cb / c1,
        agent_steps_per_s=seeds * cfg.batch_size / sb,
        one_seed_agent_steps_per_s=cfg.batch_size / s1,
        compile_s=None,
        flops_fraction=None,
        peak_rss_mb=peak_rss_mb(),
    )


def run_child(args: list[str], xla_flags: str | None, timeout: float) -> dict:
    env = dict(os.environ)
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    out = subprocess.run(
        [sys.executable, os.path.abspath(__file__), "--child", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )
    if out.returncode != 0:
        raise RuntimeError(f"child {args} failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- report


def fmt_rate(r) -> str:
    if r is None:
        return "-"
    return f"{r / 1e6:.2f} M" if r >= 1e6 else f"{r / 1e3:.1f} k"


def fmt_ms(s) -> str:
    return "-" if s is None else f"{s * 1e3:.0f}"


def table(records: list[dict]) -> str:
    lines = [
        "| algo | N | E x T | agent-steps/s | compile s | iteration ms | rollout / disc / PPO update ms | "
        "update GFLOP | update FLOP/s vs matmul | peak RSS MB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in records:
        if r["benchmark"] != "train_throughput":
            continue
        parts = f"{fmt_ms(r.get('rollout_s'))} / {fmt_ms(r.get('disc_s'))} / {fmt_ms(r.get('ppo_update_s'))}"
        frac = "-" if r.get("flops_fraction") is None else f"{100 * r['flops_fraction']:.0f} %"
        lines.append(
            f"| {r['algo']} | {r['n_agents']} | {r['n_envs']} x {r['n_steps']} | {fmt_rate(r['agent_steps_per_s'])} | "
            f"{r['compile_s']:.1f} | {fmt_ms(r['iteration_s'])} | {parts} | {r['update_flops'] / 1e9:.1f} | {frac} | "
            f"{r['peak_rss_mb']:.0f} |"
        )
    vm = [r for r in records if r["benchmark"] == "vmap_seeds"]
    if vm:
        lines += [
            "",
            "| algo | N | E x T | seeds | 1 seed ms | vmapped ms | wall ratio | CPU-time ratio | "
            "agent-steps/s (all seeds) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in vm:
            lines.append(
                f"| {r['algo']} | {r['n_agents']} | {r['n_envs']} x {r['n_steps']} | {r['seeds']} | "
                f"{fmt_ms(r['one_seed_s'])} | {fmt_ms(r['many_seeds_s'])} | {r['ratio']:.2f} x | "
                f"{r['cpu_ratio']:.2f} x | {fmt_rate(r['agent_steps_per_s'])} |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run in seconds, same records: N = 20 only, 1 x 16 steps, 2 vmapped seeds (not a measurement)",
    )
    p.add_argument("--json", metavar="PATH", help="also write the records to PATH as a JSON list")
    p.add_argument("--xla-flags", default=None, help="XLA_FLAGS for the measuring subprocesses")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        kind, algo, *nums = args.child
        if kind == "config":
            n, e, t, reps, chunk, parts, quick = map(int, nums)
            print(json.dumps(bench_config(algo, n, e, t, reps, chunk, bool(parts), quick=bool(quick))))
        elif kind == "airl":  # benchmarks/peer_throughput.py: PS-AIRL with given discriminator steps and batch
            n, e, t, reps, chunk, disc_steps, disc_batch, quick = map(int, nums)
            rec = bench_config(algo, n, e, t, reps, chunk, False, quick=bool(quick), disc=(disc_steps, disc_batch))
            print(json.dumps(rec))
        elif kind == "vmap":
            n, e, t, seeds, reps = map(int, nums)
            print(json.dumps(bench_vmap(algo, n, e, t, seeds, reps)))
        return 0

    import jax

    started = time.perf_counter()
    size = QUICK_MATMUL_SIZE if args.quick else MATMUL_SIZE
    peak = matmul_flops_per_s(size)
    flags = args.xla_flags if args.xla_flags is not None else os.environ.get("XLA_FLAGS", "")
    print(
        f"jax {jax.__version__}, {os.cpu_count()} CPUs, XLA_FLAGS={flags!r}; "
        f"dense float32 matmul ({size}^3): {peak / 1e9:.1f} GFLOP/s",
        flush=True,
    )
    records: list[dict] = [
        dict(
            benchmark="matmul_peak",
            algo=None,
            n_agents=None,
            agent_steps_per_s=None,
            compile_s=None,
            flops_fraction=1.0,
            peak_rss_mb=peak_rss_mb(),
            flop_per_s=peak,
            size=size,
        )
    ]
    shapes = QUICK_SHAPES if args.quick else SHAPES
    reps = 1 if args.quick else 3
    chunk, parts, quick = ("1", "0", "1") if args.quick else ("2", "1", "0")
    for algo in ALGOS:
        for n in QUICK_SIZES if args.quick else SIZES:
            e, t = shapes[n]
            rec = run_child(
                ["config", algo, str(n), str(e), str(t), str(reps), chunk, parts, quick], args.xla_flags, 900
            )
            records.append(rec)
            print(
                f"  {algo:8s} N={n:<5d} E={e:<3d} T={t:<4d} {fmt_rate(rec['agent_steps_per_s']):>9s} agent-steps/s  "
                f"compile {rec['compile_s']:.1f} s  update {100 * (rec['flops_fraction'] or 0):.0f} % of matmul  "
                f"(t = {time.perf_counter() - started:.0f} s)",
                flush=True,
            )
    seeds = QUICK_VMAP_SEEDS if args.quick else VMAP_SEEDS
    for algo in ("ppo",):
        e, t = shapes[20]
        rec = run_child(["vmap", algo, "20", str(e), str(t), str(seeds), str(reps)], args.xla_flags, 900)
        records.append(rec)
        print(
            f"  vmap {algo:8s} {seeds} seeds / 1 seed: {rec['ratio']:.2f} x wall, {rec['cpu_ratio']:.2f} x CPU  "
            f"(t = {time.perf_counter() - started:.0f} s)",
            flush=True,
        )

    meta = run_info(args.quick, started, xla_flags=flags, parent_matmul_flop_per_s=peak)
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
