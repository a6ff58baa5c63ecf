"""Where one PS-AIRL iteration spends its time, and how far each phase is from the dense-matmul rate.

For each scenario (Vicsek, rendezvous), N (5, 10, 20, 100) and XLA thread count (1: one thread
pinned to a core; 2: XLA's default pool on both cores; `xla_threads.use_threads`, in a child process
per thread count and scenario, before jax is imported), the shipped PS-AIRL configuration
(`config.default_airl_config`: E = `envs_for(N)` envs x T = 100 steps, 4 PPO epochs x 4 minibatches,
the discriminator's steps and batch) is taken apart into the phases of `Trainer.iteration`, each a
program of its own, built from the library's functions and jitted, compiled (compile time recorded
apart) and timed (best of a few calls after a warm-up) on the inputs a real iteration gives it:

- ``env_step``: the kinematics and the reward (`env.dynamics`, `env.reward`) of the T steps, vmapped
  over E, in a scan over the rollout's actions;
- ``observation``: the eq. 14 observation of each of those states (`env.observe`: neighbour search
  and features), in a scan over T;
- ``policy_value``: the rollout's network passes (normalise, `policy_apply`, `value_apply`, the
  sampled action and its log-likelihood, as `Trainer._collect`'s body does them) over [E*N, D], T times;
- ``rollout_other``: the rest of the rollout (`Trainer._collect` whole, less the three phases above:
  resets at the time limit, the final observations' values, the scan's bookkeeping);
- ``discriminator``: `Trainer._disc_update` (its `disc_steps` Adam steps);
- ``relabel``: r = f(o, a, o') - log pi(a|o) on the whole batch (`disc_apply`, `airl.airl_reward`,
  the reward's normalisation);
- ``gae``: `Trainer._next_values` and `Trainer._advantages`;
- ``ppo``: `Trainer._ppo_update` (epochs x minibatches);
- ``host``: the host loop's work between chunks (`loop.train_run`: fetching the metrics, the
  divergence check, the history), per iteration: a chunk's wall time in `train_run` less the same
  compiled chunk program timed alone (both the best of the chunks; 0 when the difference is noise).

The iteration itself is the compiled chunk program `train_run` runs (`Trainer.run` over the shipped
chunk length, `loop.chunk_length`), per iteration; ``unaccounted_s`` is what it takes beyond the
device phases' sum (negative where a phase compiled alone is slower than inside the whole program).

FLOPs and bytes are XLA's own count (`compiled.cost_analysis()`). XLA counts a loop's body once, so
each phase with a loop is counted on the same function at one trip (T = 1, one discriminator step,
one epoch of one minibatch of the same size), times its trips. Each phase's FLOP/s is given as a
fraction of the dense float32 matmul rate (`train_throughput.matmul_flops_per_s`) measured in the
same process, with the same threads, after each phase (the highest kept: on a shared machine a
reference measured once can catch a bad moment and put a phase above 100 %). FLOPs
over bytes accessed says whether a phase could reach that rate at all (a low ratio: memory bound).

BC is left out (`bc_warm_start` = 0: it runs once, in `init`), and the discriminator's expert rows
are the scenario's scripted or rule expert over at most DEMO_ROWS transitions (whole episodes).

    python benchmarks/iteration_profile.py [--quick] [--json PATH] [--plot PATH] [--threads 1,2]
                                           [--scenarios vicsek,rendezvous] [--sizes 5,10,20,100]

--quick: a smoke run in seconds that writes the same records (not a measurement): Vicsek N = 5, one
thread, 1 env x 8 steps, a 256-sample discriminator batch, one timed call per phase.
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
from xla_threads import allowed_cores, use_threads

SCENARIOS = ("vicsek", "rendezvous")
SIZES = (5, 10, 20, 100)
THREADS = (1, 2)
QUICK_SCENARIOS, QUICK_SIZES, QUICK_THREADS = ("vicsek",), (5,), (1,)
DEVICE_PHASES = ("env_step", "observation", "policy_value", "rollout_other", "discriminator", "relabel", "gae", "ppo")
PHASES = (*DEVICE_PHASES, "host")
DEMO_ROWS, QUICK_DEMO_ROWS = 200_000, 2_000  # expert transitions at most (whole episodes): bounded memory
DEMO_EPISODES = 100  # the job's default --demos
REPS, QUICK_REPS = 5, 1
MATMUL_SIZE, QUICK_MATMUL_SIZE = 2048, 256
CHILD_TIMEOUT = 1800


# --------------------------------------------------------------------------- configuration


def profile_config(scenario: str, n: int, quick: bool):
    """The shipped PS-AIRL config at N without its BC warm start; --quick: 1 env x 8 steps, a
    256-sample discriminator batch."""
    from psairl_jax.config import default_airl_config

    cfg = default_airl_config(scenario, n).with_fields(bc_warm_start=0)
    if quick:
        cfg = cfg.with_fields(n_envs=1, n_steps=8, disc_batch=256)
    return cfg


def cost(compiled) -> tuple[float | None, float | None]:
    """(FLOPs, bytes accessed) of a compiled program, XLA's count (a loop's body once)."""
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, list | tuple) else c
    flops, nbytes = c.get("flops"), c.get("bytes accessed")
    return (None if flops is None else float(flops)), (None if nbytes is None else float(nbytes))


def timed(fn, args: tuple, reps: int) -> tuple[float, float, object]:
    """(compile s, best run s of `reps` calls after a warm-up, output) of jax.jit(fn)(*args)."""
    import jax

    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t
    out = jax.block_until_ready(compiled(*args))
    best = math.inf
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    return compile_s, best, out


def counted(fn, args: tuple, trips: int) -> tuple[float | None, float | None]:
    """(FLOPs, bytes) of `trips` runs of jax.jit(fn)(*args): one trip counted by XLA, times trips."""
    import jax

    flops, nbytes = cost(jax.jit(fn).lower(*args).compile())
    return (None if flops is None else flops * trips), (None if nbytes is None else nbytes * trips)


def make_expert(trainer, rows: int):
    """The scenario's scripted / rule expert over whole episodes, at most DEMO_EPISODES and at most
    `rows` transitions (at least one episode), folded by `expert_from_demos`."""
    from types import SimpleNamespace

    import jax

    from psairl_jax.evaluate import expert_act
    from psairl_jax.rollout import run_episodes
    from psairl_jax.train import expert_from_demos

    env, ep = trainer.env, trainer.env_params
    episodes = max(1, min(DEMO_EPISODES, rows // (env.max_steps * env.n_agents)))
    eps = jax.jit(lambda k: run_episodes(env, ep, expert_act(env, ep), k, episodes))(jax.random.key(11))
    d = env.obs_size
    flat = lambda x, w: x.reshape(-1, w)  # noqa: E731  [episodes, T, N, w] -> [rows, w]
    demos = SimpleNamespace(flat=lambda: (flat(eps.obs, d), flat(eps.actions, 2), flat(eps.next_obs, d)))
    return expert_from_demos(demos, ep)


# --------------------------------------------------------------------------- one configuration


def profile(scenario: str, n: int, threads: int, quick: bool) -> dict:
    """Every phase of one iteration of the shipped config at N (see the module docstring)."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from train_throughput import matmul_flops_per_s

    from psairl_jax import airl, networks, ppo
    from psairl_jax.loop import chunk_length, train_run
    from psairl_jax.rollout import to_env_action
    from psairl_jax.train import Trainer

    reps = QUICK_REPS if quick else REPS
    mm = lambda: matmul_flops_per_s(QUICK_MATMUL_SIZE if quick else MATMUL_SIZE, reps=3)  # noqa: E731
    peak = [mm()]  # the best matmul rate seen: measured again after every phase (same load as the phase)
    cfg = profile_config(scenario, n, quick)
    trainer = Trainer(cfg)
    env, ep, hp = trainer.env, trainer.env_params, cfg.hparams
    t, e, d = cfg.n_steps, cfg.n_envs, env.obs_size
    b = cfg.batch_size
    expert = make_expert(trainer, QUICK_DEMO_ROWS if quick else DEMO_ROWS)
    keys = jax.random.split(jax.random.key(1), 6)
    r0 = jax.jit(trainer.init)(keys[0], hp, expert)
    # a trainer at one trip of a loop (one minibatch: its batch may not split into the shipped four)
    one_step = lambda c: Trainer(cfg.with_fields(**{"n_minibatches": 1, **c}))  # noqa: E731
    phases: dict[str, dict] = {}

    def add(name, compile_s, run_s, flops, nbytes):
        phases[name] = dict(s=run_s, compile_s=compile_s, flops=flops, bytes_accessed=nbytes)
        peak[0] = max(peak[0], mm())

    # the rollout whole, then its pieces on its own actions, states and observations
    c_s, run_s, (r1, traj, final_values) = timed(trainer._collect, (r0, keys[1]), reps)
    add("rollout", c_s, run_s, *counted(one_step({"n_steps": 1})._collect, (r0, keys[1]), t))
    actions = to_env_action(traj.u, ep)  # [T, E, N, 2]
    dyn = jax.vmap(env.dynamics, (0, 0, None))
    rew = jax.vmap(env.reward, (0, 0, None))

    def env_one(state, action):  # state leaves [E, ...], action [E, N, 2]
        new = dyn(state, action, ep)
        return new, (new, rew(new, jnp.stack([new.speed, new.omega], -1), ep))

    env_steps = lambda state, acts: jax.lax.scan(env_one, state, acts)  # noqa: E731
    c_s, run_s, (_, (states, _)) = timed(env_steps, (r0.env_state, actions), reps)
    add("env_step", c_s, run_s, *counted(env_one, (r0.env_state, actions[0]), t))

    obs_one = lambda c, s: (c, jax.vmap(env.observe, (0, None))(s, ep))  # noqa: E731
    observe = lambda st: jax.lax.scan(obs_one, jnp.zeros(()), st)[1]  # noqa: E731  [T, E, N, D]
    c_s, run_s, _ = timed(observe, (states,), reps)
    state0 = jax.tree.map(lambda x: x[0], states)
    add("observation", c_s, run_s, *counted(lambda s: obs_one(0.0, s)[1], (state0,), t))

    def nets_one(params, norm, obs, key):  # obs [E, N, D]: what _collect's body runs on the networks
        flat = trainer.normalize(norm, obs).reshape(-1, d)
        mean, log_std = trainer.policy_apply(params["policy"], flat)
        value = trainer.value_apply(params["value"], flat)
        u = networks.stored_action(mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape), cfg.action_likelihood)
        return u, trainer.log_prob(mean, log_std, u), value

    step_keys = jax.random.split(keys[2], t)
    nets = lambda p, nm, obs, ks: jax.lax.scan(lambda c, x: (c, nets_one(p, nm, *x)), 0.0, (obs, ks))[1]  # noqa: E731
    c_s, run_s, _ = timed(nets, (r0.params, r0.norm, traj.obs, step_keys), reps)
    add("policy_value", c_s, run_s, *counted(nets_one, (r0.params, r0.norm, traj.obs[0], step_keys[0]), t))

    # the discriminator on the rollout as `iteration` hands it over (censored: the rollout's log pi)
    u_c = jnp.clip(traj.u, -1.0, 1.0).reshape(-1, 2)
    policy_flat = (traj.obs.reshape(-1, d), u_c, traj.next_obs.reshape(-1, d), traj.log_prob.reshape(-1))
    disc_args = (r1, hp, expert, policy_flat, keys[3])
    c_s, run_s, (dp, _, _) = timed(trainer._disc_update, disc_args, reps)
    # counted with the penalty's coefficient known when tracing: XLA's cost analysis would count both
    # branches of the cond the training program runs on a traced one (it executes only one)
    one_disc, gp = one_step({"disc_steps": 1}), float(hp.grad_penalty)
    static = lambda r, e, pf, k: one_disc._disc_update(r, hp.replace(grad_penalty=gp), e, pf, k)  # noqa: E731
    add("discriminator", c_s, run_s, *counted(static, (r1, expert, policy_flat, keys[3]), cfg.airl.disc_steps))

    def relabel(dp, obs, u, next_obs, logp):
        reward = airl.airl_reward(trainer.disc_apply(dp, obs, u, next_obs, hp.gamma), logp)
        if cfg.airl.normalize_reward:
            reward = reward / (jnp.std(reward) + 1e-8)
        return reward.reshape(t, -1) * hp.reward_scale

    c_s, run_s, reward = timed(relabel, (dp, *policy_flat), reps)
    add("relabel", c_s, run_s, *counted(relabel, (dp, *policy_flat), 1))

    def gae(r, traj, final_values, reward):
        return trainer._advantages(reward, traj, trainer._next_values(r, traj, final_values), hp)

    c_s, run_s, (adv, ret) = timed(gae, (r1, traj, final_values, reward), reps)
    first = lambda x: x[:1]  # noqa: E731
    gae_one = lambda tr, nv, rw: one_step({"n_steps": 1})._advantages(rw, tr, nv, hp)  # noqa: E731
    nv_flops, nv_bytes = counted(trainer._next_values, (r1, traj, final_values), 1)
    step_flops, step_bytes = counted(
        gae_one, (jax.tree.map(first, traj), jnp.zeros((1, e, n)), reward[:1]), t
    )  # V(o_{t+1}) once, the recursion T times
    add("gae", c_s, run_s, _sum(nv_flops, step_flops), _sum(nv_bytes, step_bytes))

    batch = ppo.PPOBatch(
        trainer.normalize(r1.norm, traj.obs).reshape(-1, d),
        traj.u.reshape(-1, 2),
        traj.log_prob.reshape(-1),
        adv.reshape(-1),
        ret.reshape(-1),
        traj.value.reshape(-1),
    )
    c_s, run_s, _ = timed(trainer._ppo_update, (r1, hp, batch, keys[4], 1.0), reps)
    mb, steps = b // cfg.ppo.n_minibatches, cfg.ppo.n_epochs * cfg.ppo.n_minibatches
    one_mb = None
    if mb % n == 0:  # one epoch of one minibatch of the same rows: E = 1, T = mb / N
        one_mb = one_step({"n_envs": 1, "n_steps": mb // n, "n_epochs": 1, "n_minibatches": 1})
    mb_batch = jax.tree.map(lambda x: x[:mb], batch)
    ppo_count = counted(one_mb._ppo_update, (r1, hp, mb_batch, keys[4], 1.0), steps) if one_mb else (None, None)
    add("ppo", c_s, run_s, *ppo_count)

    # the host loop: `train_run` over 3 chunks of the shipped length, then its chunk program alone
    chunk = 2 if quick else chunk_length(cfg.n_iterations)
    looped = Trainer(dataclasses.replace(cfg, n_iterations=(2 if quick else 3) * chunk))
    programs, chunk_walls = {}, []
    runner, _, _, timings = train_run(
        looped,
        keys[5],
        hp,
        expert,
        chunk=chunk,
        programs=programs,
        on_chunk=lambda it, s, row: chunk_walls.append(s),
    )
    run = next(p for (name, _), p in programs.items() if name in (f"run{chunk}", f"run{chunk}-nogp"))
    state = {"r": runner}

    def one_chunk():
        state["r"], metrics = run(state["r"], hp, expert)
        return metrics

    jax.block_until_ready(one_chunk())
    chunk_s = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(one_chunk())
        chunk_s = min(chunk_s, time.perf_counter() - t0)
    host_chunk = min(chunk_walls[1:] or chunk_walls) - chunk_s
    phases["host"] = dict(s=max(0.0, host_chunk) / chunk, compile_s=0.0, flops=0.0, bytes_accessed=None)
    iteration_s = chunk_s / chunk

    peak = max(peak[0], mm())
    rollout = phases.pop("rollout")
    other = rollout["s"] - sum(phases[k]["s"] for k in ("env_step", "observation", "policy_value"))
    parts = [phases[k]["flops"] for k in ("env_step", "observation", "policy_value")]
    phases["rollout_other"] = dict(
        s=other,
        compile_s=rollout["compile_s"],
        flops=None if rollout["flops"] is None or None in parts else max(0.0, rollout["flops"] - sum(parts)),
        bytes_accessed=None,
    )
    for ph in phases.values():
        ph["flop_per_s"] = ph["flops"] / ph["s"] if ph["flops"] is not None and ph["s"] > 0 else None
        ph["matmul_fraction"] = None if ph["flop_per_s"] is None else ph["flop_per_s"] / peak
        ph["flops_per_byte"] = ph["flops"] / ph["bytes_accessed"] if ph["flops"] and ph["bytes_accessed"] else None
        ph["share"] = ph["s"] / iteration_s
    device_s = rollout["s"] + sum(phases[k]["s"] for k in DEVICE_PHASES[4:])
    total_flops = [rollout["flops"], *(phases[k]["flops"] for k in DEVICE_PHASES[4:])]
    flops = None if None in total_flops else sum(total_flops)
    return dict(
        benchmark="iteration_profile",
        scenario=scenario,
        n_agents=n,
        threads=threads,
        n_envs=e,
        n_steps=t,
        batch=b,
        n_epochs=cfg.ppo.n_epochs,
        n_minibatches=cfg.ppo.n_minibatches,
        disc_steps=cfg.airl.disc_steps,
        disc_batch=cfg.airl.disc_batch,
        hidden=list(cfg.ppo.hidden),
        chunk=chunk,
        demo_rows=int(expert.rows()),
        neighbour_method=env.neighbour_method,
        matmul_size=QUICK_MATMUL_SIZE if quick else MATMUL_SIZE,
        matmul_flop_per_s=peak,
        iteration_s=iteration_s,
        iteration_compile_s=timings["compile_s"],
        agent_steps_per_s=b / iteration_s,
        iteration_flops=flops,
        iteration_matmul_fraction=None if flops is None else flops / iteration_s / peak,
        rollout_s=rollout["s"],
        device_phases_s=device_s,
        unaccounted_s=iteration_s - device_s - phases["host"]["s"],
        host_chunk_s=host_chunk,
        phases={k: phases[k] for k in PHASES},
        reps=reps,
    )


def _sum(*xs):
    return None if None in xs else sum(xs)


def child(threads: int, specs: list[str], quick: bool) -> None:
    """Profile each "scenario:N" in this process (threads set before jax is imported); one JSON line each."""
    flags = use_threads(threads)
    from env_scaling import peak_rss_bytes

    for spec in specs:
        scenario, n = spec.split(":")
        rec = profile(scenario, int(n), threads, quick)
        rec.update(xla_flags=flags, cores=allowed_cores(), peak_rss_bytes=peak_rss_bytes())
        print(json.dumps(rec), flush=True)


# --------------------------------------------------------------------------- parent: tables and figure


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def table(records: list[dict]) -> str:
    """Markdown: ms per iteration of each phase (its fraction of the matmul rate) per configuration."""
    head = ["scenario", "N", "threads", "E x T", "iteration ms", *PHASES, "unaccounted ms", "iteration vs matmul"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for r in records:
        if r.get("error"):
            continue
        cells = [f"{1e3 * r['phases'][k]['s']:.1f} ({pct(r['phases'][k]['matmul_fraction'])})" for k in PHASES]
        lines.append(
            f"| {r['scenario']} | {r['n_agents']} | {r['threads']} | {r['n_envs']} x {r['n_steps']} | "
            f"{1e3 * r['iteration_s']:.1f} | " + " | ".join(cells) + f" | {1e3 * r['unaccounted_s']:.1f} | "
            f"{pct(r['iteration_matmul_fraction'])} |"
        )
    return "\n".join(lines)


def plot(records: list[dict], path: str) -> None:
    """Stacked bars: ms per iteration by phase, one bar per (scenario, N), one panel per thread count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in records if not r.get("error")]
    counts = sorted({r["threads"] for r in good}) or [1]
    fig, axes = plt.subplots(1, len(counts), figsize=(7 * len(counts), 5), squeeze=False)
    for ax, th in zip(axes[0], counts, strict=True):
        rows = [r for r in good if r["threads"] == th]
        labels = [f"{r['scenario'][:3]}\nN={r['n_agents']}" for r in rows]
        bottom = [0.0] * len(rows)
        for i, k in enumerate([*PHASES, "unaccounted"]):
            ms = [1e3 * max(0.0, r["unaccounted_s"] if k == "unaccounted" else r["phases"][k]["s"]) for r in rows]
            ax.bar(labels, ms, bottom=bottom, label=k.replace("_", " "), color=f"C{i % 10}")
            bottom = [a + c for a, c in zip(bottom, ms, strict=True)]
        ax.set_title(f"{th} thread{'s' if th > 1 else ''}")
        ax.set_ylabel("ms per iteration (each configuration's E x T)")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0][-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle("One PS-AIRL iteration by phase (benchmarks/iteration_profile.py)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ints(text: str, allowed: tuple | None, flag: str) -> tuple[int, ...]:
    """A comma-separated list of positive integers (a subset of `allowed` if given); ValueError naming the flag."""
    try:
        vals = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} takes comma-separated integers, got {text!r}") from None
    if allowed and not set(vals) <= set(allowed):
        raise ValueError(f"{flag} must list values from {', '.join(map(str, allowed))}, got {text!r}")
    if min(vals) < 1:
        raise ValueError(f"{flag} must list positive integers, got {text!r}")
    return vals


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick", action="store_true", help="a smoke run in seconds (Vicsek N = 5, one thread, same records)"
    )
    p.add_argument("--json", metavar="PATH", help="write {meta, records} to PATH")
    p.add_argument("--plot", metavar="PATH", help="write the stacked-bar figure to PATH (PNG)")
    p.add_argument("--threads", help="comma-separated XLA thread counts (default 1,2; quick: 1)")
    p.add_argument("--scenarios", help="comma-separated scenarios (default vicsek,rendezvous)")
    p.add_argument("--sizes", help="comma-separated N (default 5,10,20,100; quick: 5)")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(int(args.child[0]), args.child[1:], args.quick)
        return 0
    try:
        threads = ints(args.threads, (1, 2), "--threads") if args.threads else QUICK_THREADS if args.quick else THREADS
        sizes = ints(args.sizes, None, "--sizes") if args.sizes else QUICK_SIZES if args.quick else SIZES
        scenarios = tuple(args.scenarios.split(",")) if args.scenarios else QUICK_SCENARIOS if args.quick else SCENARIOS
        if not set(scenarios) <= set(SCENARIOS):
            raise ValueError(f"--scenarios must list values from {', '.join(SCENARIOS)}, got {args.scenarios!r}")
    except ValueError as exc:
        print(f"iteration_profile.py: {exc}", file=sys.stderr)
        return 2

    started, load_start = time.perf_counter(), os.getloadavg()[0]
    records: list[dict] = []
    for th in threads:
        for scenario in scenarios:
            specs = [f"{scenario}:{n}" for n in sizes]
            cmd = [sys.executable, os.path.abspath(__file__), "--child", str(th), *specs] + ["--quick"] * args.quick
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=CHILD_TIMEOUT)
                out, err = proc.stdout, (proc.stderr.strip().splitlines() or [""])[-1] if proc.returncode else None
            except subprocess.TimeoutExpired as exc:
                out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
                err = f"timed out after {CHILD_TIMEOUT} s"
            got = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
            for r in got:
                print(
                    f"  {r['scenario']:10s} N={r['n_agents']:<4d} {th} thr  iteration {1e3 * r['iteration_s']:.1f} ms  "
                    f"({pct(r['iteration_matmul_fraction'])} of matmul)  (t = {time.perf_counter() - started:.0f} s)",
                    flush=True,
                )
            records += got
            if err:
                missing = specs[len(got) :]
                print(f"  {missing} at {th} thread(s) failed: {err}", file=sys.stderr, flush=True)
                records += [dict(benchmark="iteration_profile", spec=s, threads=th, error=err) for s in missing]
    meta = run_info(
        args.quick,
        started,
        load_average_start=load_start,
        load_average_end=os.getloadavg()[0],
        phases=list(PHASES),
        command=" ".join(["python", "benchmarks/iteration_profile.py", *(sys.argv[1:] if argv is None else argv)]),
    )
    print()
    print(table(records))
    if args.json:
        write_json(args.json, {"meta": meta, "records": records})
        print(f"\nwrote {len(records)} records to {args.json}")
    if args.plot:
        plot(records, args.plot)
        print(f"wrote {args.plot}")
    return 1 if any(r.get("error") for r in records) else 0


if __name__ == "__main__":
    sys.exit(main())
