"""`python -m psairl_jax.sweep`: hyperparameter sweeps as jitted, vmapped, sharded programs.

    python -m psairl_jax.sweep --scenario vicsek --agents 10 \\
        --grid ppo.lr=1e-4,3e-4,1e-3 --grid airl.disc_lr=1e-4,3e-4 --seeds 8 --out runs/sweep
    python -m psairl_jax.sweep --scenario vicsek --grid ppo.lr=1e-4,1e-2 --grid airl.disc_lr=1e-5,1e-3 \\
        --random 32 --seeds 4 --out runs/random_sweep
    python -m psairl_jax.sweep --scenario rendezvous --demos-file runs/rdv/demos.npz --grid n_envs=4,8 ...

Every combination of the `--grid` values (or `--random K` samples, log-uniform between the smallest
and largest value given for each field) is trained for every seed. Traced fields (the `HParams`
leaves: lr, clip_eps, ent_coef, vf_coef, vf_clip, gamma, lam, max_grad_norm, disc_lr,
grad_penalty, reward_scale; prefixes `ppo.` and `airl.` are accepted and dropped) become the batch
axis over configurations x seeds: the whole training is one `jax.jit(jax.vmap(Trainer.run))`
program, followed by a vmapped evaluation of the final policies. Network initialisation runs run
by run (`lax.map`, see `run_group`: a vmapped orthogonal init deadlocked XLA:CPU). Fields that
change shapes or loop counts (n_envs, n_steps, n_epochs, n_minibatches, disc_steps, disc_batch,
hidden, g_hidden, h_hidden, agents, neighbours) are grouped: one compiled set of programs per
distinct combination. Widths are written `64x64` (`linear` for an empty g_hidden).

Devices: the batch axis is sharded over `jax.devices()` with a one-axis `Mesh` and
`NamedSharding(mesh, PartitionSpec("batch"))`; the batch is padded to a multiple of the device
count (the padding runs are dropped) and the expert data is replicated. Results do not depend on
the device count. Memory: the memory of one run is estimated from the batch sizes, checked against
XLA's `compiled.memory_analysis()`, and the batch is split into chunks that fit `--max-memory-gb`
(default: half the available RAM, or 80 % of the accelerators' memory); chunks reuse the programs.

Multi-host: start the same command on every host with `--distributed`, which calls
`jax.distributed.initialize(...)` before any backend starts, with `--coordinator HOST:PORT
--num-processes P --process-id I` when given (else JAX's cluster auto-detection: SLURM, Open MPI,
Kubernetes, Cloud TPU). `jax.devices()` then lists every host's devices and the mesh spans them
all; each process supplies only its own shards (`jax.make_array_from_callback`), results are
gathered with `multihost_utils.process_allgather`, and only process 0 writes the output directory.
`--max-memory-gb` is then per host.

Output in --out: results.jsonl (one line per configuration x seed: config, seed, score,
normalised, curve), leaderboard.md (mean ± std over seeds, best first), sweep.png (learning
curves of the best configurations), best_config.json (accepted by `python -m psairl_jax.run
--config`) and sweep.json (references, groups, timings). Bad input gets one sentence and exit
status 2 before anything compiles.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import os
import shutil
import sys
import time

import numpy as np

from psairl_jax.io import atomic_write, dumps, jsonl, write_json
from psairl_jax.train import HPARAM_FIELDS, HParams, TrainConfig

EXIT_BAD_INPUT = 2
PREFIXES = ("ppo.", "airl.")
SCENARIOS = ("vicsek", "rendezvous")
EVAL_MODES = ("stochastic", "deterministic", "both")
# Fields that change shapes or loop counts: one compiled program per distinct combination.
INT_FIELDS = ("n_envs", "n_steps", "n_epochs", "n_minibatches", "disc_steps", "disc_batch", "agents", "neighbours",
              "bc_warm_start", "policy_freeze")
ZERO_OK = ("bc_warm_start", "policy_freeze")  # 0 switches the PS-AIRL remedy off
WIDTH_FIELDS = ("hidden", "g_hidden", "h_hidden")
STATIC_FIELDS = INT_FIELDS + WIDTH_FIELDS
ALIASES = {"n_agents": "agents", "n_neighbours": "neighbours"}
DISC_ONLY = ("disc_lr", "grad_penalty", "disc_steps", "disc_batch", "g_hidden", "h_hidden", "bc_warm_start",
             "policy_freeze")
NOT_SWEPT = {
    "scenario": "it is set with --scenario",
    "algo": "it is set with --algo",
    "n_iterations": "the training length is set with --budget",
    "env_overrides": "environment settings are not swept here",
    "normalize_obs": "it is a switch, not a hyperparameter",
    "normalize_reward": "it is a switch, not a hyperparameter",
    "action_likelihood": "it is a switch, not a hyperparameter",
    "init_log_std": "it is not a traced hyperparameter",
    "hparams": "its fields are swept one by one",
}


class SweepError(ValueError):
    """Bad sweep input, reported in one sentence with exit status 2."""


# --------------------------------------------------------------------------- grid specification


def _field_name(raw: str) -> str:
    name = raw.strip()
    for p in PREFIXES:
        if name.startswith(p):
            name = name[len(p) :]
            break
    name = ALIASES.get(name, name)
    if name in HPARAM_FIELDS or name in STATIC_FIELDS:
        return name
    if name in NOT_SWEPT:
        raise SweepError(f"field {raw!r} cannot be traced or swept: {NOT_SWEPT[name]}")
    valid = ", ".join(HPARAM_FIELDS + STATIC_FIELDS)
    raise SweepError(f"unknown sweep field {raw!r}; valid fields are {valid} (optionally prefixed ppo. or airl.)")


def _parse_value(name: str, text: str):
    t = text.strip()
    if name in WIDTH_FIELDS:
        if t.lower() in ("linear", "none"):
            return ()
        try:
            widths = tuple(int(w) for w in t.lower().split("x"))
        except ValueError:
            raise SweepError(f"{name} value {text!r} is not a list of widths like 64x64 (or 'linear')") from None
        if any(w < 1 for w in widths):
            raise SweepError(f"{name} value {text!r} has a width below 1")
        return widths
    if name in INT_FIELDS:
        try:
            v = int(t)
        except ValueError:
            raise SweepError(f"{name} value {text!r} is not a whole number") from None
        lo = 2 if name == "agents" else (0 if name in ZERO_OK else 1)
        if v < lo:
            raise SweepError(f"{name} must be at least {lo}, got {v}")
        return v
    try:
        v = float(t)
    except ValueError:
        raise SweepError(f"{name} value {text!r} is not a number") from None
    if not math.isfinite(v):
        raise SweepError(f"{name} value {text!r} is not a finite number")
    return v


def parse_grid(specs) -> dict:
    """['ppo.lr=1e-4,3e-4', 'hidden=32x32,64x64'] -> {'lr': [1e-4, 3e-4], 'hidden': [(32, 32), (64, 64)]}.

    Raises SweepError (one sentence) for a malformed entry, an unknown or unsweepable field, an
    empty list, a malformed number or a field given twice.
    """
    grid: dict = {}
    for spec in specs:
        if "=" not in spec:
            raise SweepError(f"grid entry {spec!r} must look like FIELD=V1,V2,... (e.g. ppo.lr=1e-4,3e-4)")
        raw, _, values = spec.partition("=")
        if not raw.strip():
            raise SweepError(f"grid entry {spec!r} has no field name before '='")
        name = _field_name(raw)
        if name in grid:
            raise SweepError(f"field {name} is given more than once in --grid")
        items = [v for v in values.split(",")]
        if not values.strip() or any(not v.strip() for v in items):
            raise SweepError(f"grid field {raw.strip()} has an empty list or an empty value in {values!r}")
        grid[name] = [_parse_value(name, v) for v in items]
    return grid


def expand(grid: dict, random_k: int | None = None, seed: int = 0) -> list[dict]:
    """The configurations to train: the full product of the grid, or `random_k` random samples.

    Random samples draw each traced field log-uniformly between its smallest and largest value
    (uniformly when the smallest is not positive) and each shape field from its listed values.
    """
    names = list(grid)
    if not names:
        return [{}]
    if random_k is None:
        return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*(grid[n] for n in names))]
    rng = np.random.default_rng(seed)
    configs = []
    for _ in range(random_k):
        c = {}
        for n in names:
            vals = grid[n]
            if n in STATIC_FIELDS:
                c[n] = vals[int(rng.integers(len(vals)))]
            else:
                lo, hi = min(vals), max(vals)
                if lo > 0:
                    c[n] = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
                else:
                    c[n] = float(rng.uniform(lo, hi))
        configs.append(c)
    return configs


def describe(config: dict) -> str:
    """Short text for a configuration: 'lr=0.0003 disc_lr=0.0001 hidden=64x64'."""
    if not config:
        return "(defaults)"
    return " ".join(f"{k}={_fmt_value(v)}" for k, v in config.items())


def _fmt_value(v) -> str:
    if isinstance(v, tuple):
        return "x".join(str(w) for w in v) if v else "linear"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


# --------------------------------------------------------------------------- configurations


def train_config(scenario: str, algo: str, agents: int, neighbours: int, budget: int | None, config: dict):
    """The TrainConfig of one configuration (static fields set, hparams set, iterations from budget)."""
    from psairl_jax.pipeline import apply_overrides, default_airl_config

    agents = config.get("agents", agents)
    neighbours = config.get("neighbours", neighbours)
    base = default_airl_config(scenario, agents, neighbours, budget)
    budget = base.n_iterations * base.agent_steps_per_iteration if budget is None else budget
    over = {k: v for k, v in config.items() if k not in ("agents", "neighbours")}
    cfg = dataclasses.replace(apply_overrides(base, over), algo=algo)
    return dataclasses.replace(cfg, n_iterations=max(1, math.ceil(budget / cfg.agent_steps_per_iteration)))


def static_key(cfg: TrainConfig) -> TrainConfig:
    """What decides the compiled program: the config with its traced hyperparameters reset."""
    return dataclasses.replace(cfg, hparams=HParams())


def group_configs(configs: list[dict], make_cfg) -> list[tuple[TrainConfig, list[int]]]:
    """[(static TrainConfig, [indices into configs])], in order of first appearance."""
    groups: dict = {}
    for i, c in enumerate(configs):
        key = static_key(make_cfg(c))
        groups.setdefault(key, []).append(i)
    return list(groups.items())


def stack_hparams(cfgs: list[TrainConfig]) -> dict:
    """{field: float32 [B]} from the concrete hyperparameters of B configs."""
    return {k: np.asarray([float(getattr(c.hparams, k)) for c in cfgs], np.float32) for k in HPARAM_FIELDS}


# --------------------------------------------------------------------------- the program


class Pieces:
    """The pure functions of one run, for one static config (each is vmapped by `run_group`).

    start(key_data [2] uint32, hp) -> (runner, k_eval_data [2]); k_train, k_eval = split(key).
    run(runner, hp, expert) -> (runner, metrics [length]): `length` iterations (Trainer.run).
    finish(runner, k_eval_data) -> {score_<mode> [], policy_norm []}: the final policy scored on
    `eval_episodes` fresh episodes per evaluation mode (deterministic: the mean action).
    """

    def __init__(self, trainer, eval_modes: tuple = ("stochastic",), eval_episodes: int = 10):
        self.trainer, self.eval_modes, self.eval_episodes = trainer, tuple(eval_modes), eval_episodes

    def start(self, key_data, hp):
        import jax

        k_train, k_eval = jax.random.split(jax.random.wrap_key_data(key_data))
        return self.trainer.init(k_train, hp), jax.random.key_data(k_eval)

    def run(self, runner, hp, expert, length: int):
        return self.trainer.run(runner, hp, expert, length)

    def finish(self, runner, k_eval_data):
        import jax
        import jax.numpy as jnp
        import optax

        from psairl_jax.rollout import score_episodes

        tr = self.trainer
        k_eval = jax.random.wrap_key_data(k_eval_data)
        out = {"policy_norm": optax.global_norm(runner.params["policy"])}
        for mode in self.eval_modes:
            act = tr.act_fn(runner.params, runner.norm, deterministic=mode == "deterministic")
            out[f"score_{mode}"] = jnp.mean(score_episodes(tr.env, tr.env_params, act, k_eval, self.eval_episodes))
        return out


def summarise_metrics(metrics: dict) -> dict:
    """Per-run outputs from training metrics [..., I]: curve, finite, policy_loss (last iteration)."""
    import jax.numpy as jnp

    return {
        "curve": metrics["mean_return"],
        "finite": jnp.all(metrics["finite"], axis=-1),
        "policy_loss": metrics["policy_loss"][..., -1],
    }


def make_program(trainer, eval_modes: tuple = ("stochastic",), eval_episodes: int = 10):
    """`program(key_data [2] uint32, hp: HParams, expert) -> dict` for one whole run (train + score).

    The reference a sweep's batched result must equal: `trainer.train` with k_train, then
    `Pieces.finish`. Outputs: curve [n_iterations] (mean true episode return during training),
    finite [], policy_loss [] (last iteration), policy_norm [] (final policy), score_<mode> [].
    """
    pieces = Pieces(trainer, eval_modes, eval_episodes)

    def program(key_data, hp, expert):
        runner, k_eval = pieces.start(key_data, hp)
        runner, metrics = pieces.run(runner, hp, expert, trainer.config.n_iterations)
        return {**summarise_metrics(metrics), **pieces.finish(runner, k_eval)}

    return program


def run_keys(seeds) -> np.ndarray:
    """Raw key data [S, 2] uint32 for `jax.random.key(seed)` of each seed."""
    import jax

    return np.stack([np.asarray(jax.random.key_data(jax.random.key(int(s)))) for s in seeds])


def estimate_run_bytes(cfg: TrainConfig, obs_size: int, eval_episodes: int) -> int:
    """Rough peak memory of one run: the rollout [T, E, N] with its copies in GAE, PPO and the
    discriminator (about six observation-sized arrays per transition), plus evaluation."""
    transitions = cfg.n_steps * cfg.n_envs * cfg.n_agents
    floats = transitions * (6 * obs_size + 24)
    floats += cfg.disc_batch * 4 * (2 * obs_size + 8)
    floats += eval_episodes * cfg.n_agents * (4 * obs_size + cfg.n_agents * 4)
    return int(1.5 * 4 * floats) + (8 << 20)


def default_memory_budget(devices) -> int:
    """Bytes one chunk may use over the local devices: 80 % of accelerator memory, else half the free RAM."""
    local = [d for d in devices if d.process_index == devices[0].client.process_index()]
    if local and local[0].platform != "cpu":
        try:
            limits = [d.memory_stats()["bytes_limit"] for d in local]
            return int(0.8 * sum(limits))
        except Exception:  # noqa: BLE001 - memory_stats is optional on some platforms
            pass
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        avail = 8 << 30
    return int(0.5 * avail)


def _compiled_bytes(compiled) -> int | None:
    try:
        m = compiled.memory_analysis()
        total = m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes
        return int(total)
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def _chunking(n_runs: int, per_device: int, n_dev: int) -> tuple[int, int]:
    """(chunk size, number of chunks): chunks of at most per_device * n_dev runs, padding minimised."""
    cap = max(1, per_device) * n_dev
    n_chunks = max(1, math.ceil(n_runs / cap))
    size = math.ceil(math.ceil(n_runs / n_chunks) / n_dev) * n_dev
    return size, n_chunks


def _global_array(x: np.ndarray, sharding):
    import jax

    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def _fetch(tree):
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, jax.device_get(tree))


def run_group(
    trainer,
    hp: dict,
    keys: np.ndarray,
    expert=None,
    *,
    eval_modes: tuple = ("stochastic",),
    eval_episodes: int = 10,
    devices=None,
    max_memory_bytes: int | None = None,
    iterations_per_call: int | None = None,
    log=None,
) -> tuple[dict, dict]:
    """Train and evaluate B runs of one static config, vmapped and sharded, in memory-sized chunks.

    hp: {HParams field: float32 [B]}; keys: uint32 [B, 2] (see run_keys); expert: Expert or None.
    Each chunk runs start (initialisation) -> run -> finish (evaluation): the whole training is one
    `jit(vmap(Trainer.run))` call whose batch axis is sharded over `devices`, or a host loop of
    calls of `iterations_per_call` iterations each (progress lines); chunks reuse the programs.
    Returns ({output: numpy [B, ...]}, info: chunk size, chunks, compile and run seconds, memory).
    """
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    log = log or (lambda m: None)
    devices = list(devices if devices is not None else jax.devices())
    n_dev = len(devices)
    n_runs = keys.shape[0]
    cfg = trainer.config
    per_call = iterations_per_call or cfg.n_iterations
    per_call = max(d for d in range(1, min(per_call, cfg.n_iterations) + 1) if cfg.n_iterations % d == 0)
    n_calls = cfg.n_iterations // per_call
    mesh = Mesh(np.asarray(devices), ("batch",))
    batch = NamedSharding(mesh, PartitionSpec("batch"))
    repl = NamedSharding(mesh, PartitionSpec())
    pieces = Pieces(trainer, eval_modes, eval_episodes)
    # Network initialisation runs run by run (lax.map on each device's shard), not vmapped: a
    # vmapped orthogonal init is a batched LAPACK QR (geqrf), whose ParallelBatchMap blocks
    # XLA:CPU's intra-op threads waiting on work queued behind them; with 2 threads two concurrent
    # QRs deadlocked for good (seen with jaxlib 0.10.2). Per run it is cheap and identical.
    start_local = jax.shard_map(
        lambda k, h: jax.lax.map(lambda a: pieces.start(*a), (k, h)),
        mesh=mesh,
        in_specs=(PartitionSpec("batch"), PartitionSpec("batch")),
        out_specs=PartitionSpec("batch"),
    )
    start = jax.jit(start_local, in_shardings=(batch, batch), out_shardings=batch)
    step = jax.jit(
        jax.vmap(lambda r, h, e: pieces.run(r, h, e, per_call), in_axes=(0, 0, None)),
        in_shardings=(batch, batch, repl),
        out_shardings=batch,
        donate_argnums=0,
    )
    finish = jax.jit(jax.vmap(pieces.finish), in_shardings=(batch, batch), out_shardings=batch)

    n_local = sum(1 for d in devices if d.process_index == jax.process_index())
    budget = max_memory_bytes if max_memory_bytes is not None else default_memory_budget(devices)
    per_device_budget = budget / max(n_local, 1)
    per_run = estimate_run_bytes(cfg, trainer.env.obs_size, eval_episodes)
    size, n_chunks = _chunking(n_runs, max(1, int(per_device_budget // per_run)), n_dev)
    if expert is not None:
        expert = jax.tree.map(lambda x: _global_array(np.asarray(x), repl), expert)

    def compile_all(size):
        k = jax.ShapeDtypeStruct((size, keys.shape[1]), keys.dtype, sharding=batch)
        h = HParams(**{f: jax.ShapeDtypeStruct((size,), np.float32, sharding=batch) for f in HPARAM_FIELDS})
        c_start = start.lower(k, h).compile()
        r_shape, k_shape = jax.eval_shape(start, k, h)
        r_abs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=batch), r_shape)
        c_step = step.lower(r_abs, h, expert).compile()
        k_abs = jax.ShapeDtypeStruct(k_shape.shape, k_shape.dtype, sharding=batch)
        c_finish = finish.lower(r_abs, k_abs).compile()
        sizes = [_compiled_bytes(c) for c in (c_step, c_finish)]
        measured = None if None in sizes else max(sizes)
        return (c_start, c_step, c_finish), measured

    t0 = time.perf_counter()
    programs, measured = compile_all(size)
    for _ in range(4):  # XLA's figure overrides the estimate when a chunk does not fit
        per_dev_runs = size // n_dev
        if measured is None or measured <= per_device_budget or per_dev_runs <= 1:
            break
        new = min(per_dev_runs - 1, max(1, int(per_dev_runs * per_device_budget / measured)))
        log(f"[sweep]   {measured / 2**20:.0f} MiB per device exceeds the budget; chunks of {new * n_dev} runs")
        size, n_chunks = _chunking(n_runs, new, n_dev)
        programs, measured = compile_all(size)
    if measured is not None and measured > per_device_budget:
        log(f"[sweep]   warning: one run per device needs ~{measured / 2**20:.0f} MiB, above the memory budget")
    compile_s = time.perf_counter() - t0
    mem = f"{measured / 2**20:.0f} MiB per device (XLA)" if measured is not None else "memory unknown"
    log(
        f"[sweep]   compiled in {compile_s:.1f} s; {n_chunks} chunk(s) of {size} runs on {n_dev} device(s), "
        f"{n_calls} call(s) of {per_call} iteration(s) each; {mem}"
    )
    c_start, c_step, c_finish = programs

    pad = size * n_chunks - n_runs
    keys_p = np.concatenate([keys, np.repeat(keys[-1:], pad, 0)]) if pad else keys
    hp_p = {k: (np.concatenate([v, np.repeat(v[-1:], pad)]) if pad else v) for k, v in hp.items()}
    outs = []
    t_run = time.perf_counter()
    for c in range(n_chunks):
        t = time.perf_counter()
        sl = slice(c * size, (c + 1) * size)
        k = _global_array(np.ascontiguousarray(keys_p[sl]), batch)
        h = HParams(**{f: _global_array(np.ascontiguousarray(hp_p[f][sl]), batch) for f in HPARAM_FIELDS})
        runner, k_eval = c_start(k, h)
        metrics = []
        for i in range(n_calls):
            runner, m = c_step(runner, h, expert)
            metrics.append(_fetch(summarise_metrics(m)))
            if n_calls > 1 and (i + 1) % max(1, n_calls // 4) == 0 and i + 1 < n_calls:
                log(f"[sweep]   chunk {c + 1}/{n_chunks}: iteration {(i + 1) * per_call}/{cfg.n_iterations}")
        out = _fetch(c_finish(runner, k_eval))
        out["curve"] = np.concatenate([m["curve"] for m in metrics], axis=-1)
        out["finite"] = np.all(np.stack([m["finite"] for m in metrics]), axis=0)
        out["policy_loss"] = metrics[-1]["policy_loss"]
        outs.append(out)
        log(f"[sweep]   chunk {c + 1}/{n_chunks} ({size} runs) in {time.perf_counter() - t:.1f} s")
    run_s = time.perf_counter() - t_run
    result = {k: np.concatenate([o[k] for o in outs])[:n_runs] for k in outs[0]}
    info = {
        "chunk_size": size,
        "chunks": n_chunks,
        "devices": n_dev,
        "iterations_per_call": per_call,
        "compile_s": compile_s,
        "run_s": run_s,
        "estimated_run_mib": per_run / 2**20,
        "xla_chunk_mib_per_device": None if measured is None else measured / 2**20,
        "memory_budget_mib": budget / 2**20,
    }
    return result, info


# --------------------------------------------------------------------------- command line


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one sentence, exit 2, no usage dump
        raise SweepError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m psairl_jax.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", required=True, help=f"one of {', '.join(SCENARIOS)}")
    p.add_argument("--agents", type=int, default=10, help="swarm size N (default 10)")
    p.add_argument("--neighbours", type=int, default=10, help="neighbours K in each observation (default 10)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="FIELD=V1,V2,...",
        help="values of one field (repeat the flag for more fields)",
    )
    p.add_argument("--random", type=int, default=None, metavar="K", help="K random configurations instead of the grid")
    p.add_argument("--seeds", default="4", help="number of seeds per configuration (default 4)")
    p.add_argument("--seed", type=int, default=0, help="first seed; also seeds demos and --random (default 0)")
    p.add_argument("--budget", type=int, default=None, help="training agent-steps per run (scenario default)")
    p.add_argument("--demos", type=int, default=None, help="expert episodes to learn from (default 100)")
    p.add_argument("--demos-file", default=None, help="demonstrations .npz (e.g. from a run) instead of the expert")
    p.add_argument("--algo", default="airl", help="airl (PS-AIRL, default) or ppo (PS-PPO on the true reward)")
    p.add_argument("--eval", default="both", help="final-policy evaluation: stochastic, deterministic or both")
    p.add_argument("--eval-episodes", type=int, default=10, help="evaluation episodes per run (default 10)")
    p.add_argument("--max-memory-gb", type=float, default=None, help="memory one chunk may use (default from RAM)")
    p.add_argument(
        "--iterations-per-call",
        type=int,
        default=None,
        metavar="K",
        help="train K iterations per compiled call, with a progress line between calls (default: all)",
    )
    p.add_argument("--top", type=int, default=5, help="configurations drawn in sweep.png (default 5)")
    p.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() (multi-host)")
    p.add_argument("--coordinator", default=None, help="with --distributed: coordinator HOST:PORT")
    p.add_argument("--num-processes", type=int, default=None, help="with --distributed: number of processes")
    p.add_argument("--process-id", type=int, default=None, help="with --distributed: this process's id")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out directory")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    return p


@dataclasses.dataclass
class Plan:
    """A validated sweep: everything needed before anything compiles."""

    args: argparse.Namespace
    grid: dict
    configs: list
    seeds: list
    cfgs: list  # TrainConfig per configuration
    groups: list  # [(static TrainConfig, [config indices])]
    eval_modes: tuple
    demos: int
    demos_data: object = None  # Demonstrations from --demos-file, validated


def plan_from_args(args) -> Plan:
    """Validate every flag and configuration; raise SweepError (one sentence) for bad input."""
    if args.scenario not in SCENARIOS:
        raise SweepError(f"unknown scenario {args.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    if args.algo not in ("airl", "ppo"):
        raise SweepError(f"--algo must be airl or ppo, got {args.algo!r}")
    try:
        n_seeds = int(args.seeds)
    except ValueError:
        raise SweepError(f"--seeds must be a whole number of seeds, got {args.seeds!r}") from None
    if n_seeds < 1:
        raise SweepError(f"--seeds must be at least 1, got {n_seeds}")
    for flag, v, lo in (
        ("agents", args.agents, 2),
        ("neighbours", args.neighbours, 1),
        ("budget", args.budget, 1),
        ("demos", args.demos, 1),
        ("random", args.random, 1),
        ("eval-episodes", args.eval_episodes, 1),
        ("top", args.top, 1),
        ("seed", args.seed, 0),
        ("iterations-per-call", args.iterations_per_call, 1),
    ):
        if v is not None and v < lo:
            raise SweepError(f"--{flag} must be at least {lo}, got {v}")
    if args.max_memory_gb is not None and not (math.isfinite(args.max_memory_gb) and args.max_memory_gb > 0):
        raise SweepError(f"--max-memory-gb must be a positive number, got {args.max_memory_gb}")
    if args.eval not in EVAL_MODES:
        raise SweepError(f"--eval must be one of {', '.join(EVAL_MODES)}, got {args.eval!r}")
    if not args.grid:
        raise SweepError("give at least one --grid FIELD=V1,V2,... to sweep")
    grid = parse_grid(args.grid)
    if args.algo == "ppo":
        used = [k for k in grid if k in DISC_ONLY]
        if used:
            raise SweepError(f"{', '.join(used)} only affect PS-AIRL and cannot be swept with --algo ppo")
    if args.demos_file:
        if not os.path.isfile(args.demos_file):
            raise SweepError(f"demonstrations file {args.demos_file} does not exist")
        fixed = [k for k in ("agents", "neighbours") if k in grid]
        if fixed:
            raise SweepError(f"{', '.join(fixed)} cannot be swept with --demos-file, which holds one swarm")
    configs = expand(grid, args.random, args.seed)

    def make_cfg(c):
        return train_config(args.scenario, args.algo, args.agents, args.neighbours, args.budget, c)

    cfgs = []
    for c in configs:
        try:
            cfg = make_cfg(c)
            cfg.validate()
        except ValueError as e:
            raise SweepError(f"configuration {describe(c)} is invalid: {e}") from None
        cfgs.append(cfg)
    groups = group_configs(configs, make_cfg)
    from psairl_jax.train import Trainer

    for g, _ in groups:
        try:
            Trainer(g)
        except ValueError as e:
            raise SweepError(f"the environment for {g.n_agents} agents and {g.n_neighbours} neighbours: {e}") from None
    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise SweepError(f"output path {out} exists and is not a directory")
    if os.path.isdir(out) and os.listdir(out) and not args.force:
        raise SweepError(f"output directory {out} already exists; pass --force to overwrite it")
    modes = ("stochastic", "deterministic") if args.eval == "both" else (args.eval,)
    seeds = [args.seed + i for i in range(n_seeds)]
    demos_data = None
    n_demos = args.demos or 100
    if args.demos_file:
        from psairl_jax import demos as demos_io

        g = groups[0][0]
        env = Trainer(g).env
        try:
            demos_data = demos_io.load_demos(
                args.demos_file,
                scenario=args.scenario,
                n_agents=g.n_agents,
                n_neighbours=g.n_neighbours,
                obs_size=env.obs_size,
            )
        except demos_io.DemosError as e:
            raise SweepError(str(e)) from None
        if args.demos is not None and demos_data.n_episodes < args.demos:
            raise SweepError(
                f"{args.demos_file} holds {demos_data.n_episodes} episodes but {args.demos} "
                "demonstrations were asked for"
            )
        n_demos = min(n_demos, demos_data.n_episodes)
        demos_data = demos_data.subset(n_demos)
    return Plan(args, grid, configs, seeds, cfgs, groups, modes, n_demos, demos_data)


def references_and_expert(plan: Plan, cfg: TrainConfig, log):
    """(references {random, expert, expert_source}, Expert or None) for the swarm of `cfg`.

    The job's own pieces (`config.job_keys`, `pipeline.get_expert`, `pipeline.collect_demos`) with
    the same seed, so the references, the expert and the demonstrations are a `run` job's: for
    rendezvous the PS-PPO expert (trained once and cached beside --out, where `run` caches it too),
    for Vicsek the rule. `best_config.json` therefore means the same thing in both commands.
    """
    from psairl_jax.config import JobConfig, job_keys
    from psairl_jax.evaluate import evaluate, expert_act, random_act
    from psairl_jax.pipeline import collect_demos, get_expert
    from psairl_jax.train import Trainer, expert_from_demos

    args = plan.args
    trainer = Trainer(cfg)
    env, env_params = trainer.env, trainer.env_params
    keys = job_keys(args.seed)
    k_demo, k_eval = keys.demos, keys.eval
    ref = {"random": evaluate(env, env_params, random_act(env, env_params), k_eval)}
    rule = "rule expert (eq. 12)" if args.scenario == "vicsek" else "PS-PPO expert"
    act = expert_act(env, env_params)
    if args.scenario == "rendezvous" and plan.demos_data is None:
        job = JobConfig(scenario="rendezvous", agents=cfg.n_agents, neighbours=cfg.n_neighbours, seed=args.seed)
        _, act = get_expert(job, args.out, None, False, log)
    demos = plan.demos_data
    if demos is not None:
        score = demos.meta.get("expert_score")
        if score is not None:
            ref["expert"] = {"mean": float(score), "std": 0.0}
            ref["expert_source"] = f"demonstrations file {args.demos_file}"
    if "expert" not in ref:
        ref["expert"] = evaluate(env, env_params, act, k_eval)
        ref["expert_source"] = rule + (f" (demonstrations from {args.demos_file})" if args.demos_file else "")
    if args.algo == "ppo":
        return ref, None
    if demos is None:
        log(f"[sweep] demonstrations: {plan.demos} episodes of the {rule}, N = {cfg.n_agents}")
        demos = collect_demos(
            env,
            env_params,
            act,
            k_demo,
            plan.demos,
            seed=args.seed,
            score=ref["expert"]["mean"],
            source="rule" if args.scenario == "vicsek" else "expert",
        )
    return ref, expert_from_demos(demos, env_params)


def _mean_std(x) -> tuple[float, float]:
    x = np.asarray(x, np.float64)
    ok = x[np.isfinite(x)]
    if not ok.size:
        return float("nan"), float("nan")
    return float(ok.mean()), float(ok.std())


def _nan(x) -> float:
    return np.nan if x is None else float(x)


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _json_value(v):
    return list(v) if isinstance(v, tuple) else v


def leaderboard_rows(rows: list[dict], configs: list[dict], modes: tuple) -> list[dict]:
    """Per configuration: mean ± std over seeds per evaluation mode, sorted by the first mode's normalised mean."""
    table = []
    for i, c in enumerate(configs):
        mine = [r for r in rows if r["config_id"] == i]
        entry = {"config_id": i, "config": c, "seeds": len(mine), "diverged": sum(not r["finite"] for r in mine)}
        for mode in modes:
            entry[mode] = {
                "score": _mean_std([_nan(r[f"score_{mode}"]) for r in mine]),
                "normalised": _mean_std([_nan(r[f"normalised_{mode}"]) for r in mine]),
            }
        table.append(entry)
    primary = modes[0]

    def rank(e):
        norm, score = e[primary]["normalised"][0], e[primary]["score"][0]
        return (
            -norm if math.isfinite(norm) else math.inf,
            -score if math.isfinite(score) else math.inf,
            e["config_id"],
        )

    table.sort(key=rank)
    return table


def leaderboard_markdown(table: list[dict], meta: dict) -> str:
    modes = meta["eval_modes"]
    pm = lambda ms: "nan" if not math.isfinite(ms[0]) else f"{ms[0]:.3f} ± {ms[1]:.3f}"  # noqa: E731
    lines = [f"# Sweep: {meta['scenario']}, {meta['algo_name']}, {meta['metric'].replace('_', ' ')}", ""]
    for r in meta["references"]:
        lines.append(
            f"- N = {r['agents']}: random {r['random']['mean']:.3f}, expert {r['expert']['mean']:.3f} "
            f"({r['expert_source']})"
        )
    lines += [
        f"- {meta['n_configs']} configurations x {meta['n_seeds']} seeds, {meta['budget']} agent-steps per run; "
        f"mean ± std over seeds; normalised: random 0, expert 1; ranked by the {modes[0]} policy.",
        "",
    ]
    head = "| rank | configuration |"
    rule = "|---|---|"
    for m in modes:
        head += f" {m} normalised | {m} score |"
        rule += "---|---|"
    head += " seeds | diverged |"
    rule += "---|---|"
    lines += [head, rule]
    for rank, e in enumerate(table, 1):
        row = f"| {rank} | {describe(e['config'])} |"
        for m in modes:
            row += f" {pm(e[m]['normalised'])} | {pm(e[m]['score'])} |"
        row += f" {e['seeds']} | {e['diverged']} |"
        lines.append(row)
    return "\n".join(lines) + "\n"


def best_config_json(plan: Plan, best: dict) -> dict:
    """The best configuration in the format `python -m psairl_jax.run --config PATH` accepts."""
    args = plan.args
    c = best["config"]
    cfg = plan.cfgs[best["config_id"]]
    job = {
        "scenario": args.scenario,
        "agents": cfg.n_agents,
        "neighbours": cfg.n_neighbours,
        "demos": plan.demos,
        "seed": args.seed,
        "budget": cfg.n_iterations * cfg.agent_steps_per_iteration,
        "eval_deterministic": plan.eval_modes[0] == "deterministic",
    }
    if args.demos_file:
        job["demos_file"] = os.path.abspath(args.demos_file)
    ps_airl = {k: float(getattr(cfg.hparams, k)) for k in HPARAM_FIELDS}
    ps_airl.update(
        {k: _json_value(v) for k, v in c.items() if k not in ("agents", "neighbours") and k in STATIC_FIELDS}
    )
    return {"job": job, "ps_airl": ps_airl}


def write_outputs(out: str, plan: Plan, rows: list[dict], meta: dict, curves: dict) -> dict:
    """results.jsonl, leaderboard.md, sweep.png, best_config.json and sweep.json (each written atomically)."""
    os.makedirs(out, exist_ok=True)
    atomic_write(os.path.join(out, "results.jsonl"), jsonl(rows))
    table = leaderboard_rows(rows, plan.configs, plan.eval_modes)
    atomic_write(os.path.join(out, "leaderboard.md"), leaderboard_markdown(table, meta))
    best = table[0]
    write_json(os.path.join(out, "best_config.json"), best_config_json(plan, best))
    meta = dict(
        meta,
        leaderboard=[
            {
                "config_id": e["config_id"],
                "config": {k: _json_value(v) for k, v in e["config"].items()},
                **{m: e[m] for m in plan.eval_modes},
            }
            for e in table
        ],
    )
    write_json(os.path.join(out, "sweep.json"), meta, default=_json_value)
    try:
        from psairl_jax.plots import plot_learning_curves

        top = table[: plan.args.top]
        sel = {describe(e["config"]): curves[e["config_id"]] for e in top}
        hl = {}
        if len(meta["references"]) == 1:
            r = meta["references"][0]
            hl = {"expert": r["expert"]["mean"], "random": r["random"]["mean"]}
        plot_learning_curves(
            os.path.join(out, "sweep.png"),
            sel,
            xlabel="agent-steps",
            ylabel=f"{meta['metric'].replace('_', ' ')} (training)",
            hlines=hl,
            title=f"sweep: {meta['scenario']}, best {len(top)} of {len(table)}",
        )
    except ValueError as e:  # a plot problem should not lose the results
        print(f"warning: sweep.png not drawn ({e})", file=sys.stderr)
    return best


def run_plan(plan: Plan, log) -> dict:
    """Collect references and demonstrations, run every group, write the outputs. Returns the best entry."""
    import jax

    from psairl_jax.evaluate import METRICS, normalised
    from psairl_jax.train import Trainer

    args = plan.args
    devices = jax.devices()
    budget = None if args.max_memory_gb is None else int(args.max_memory_gb * 2**30)
    log(
        f"[sweep] {len(plan.configs)} configurations x {len(plan.seeds)} seeds in {len(plan.groups)} compiled "
        f"program(s) on {len(devices)} {devices[0].platform} device(s)"
    )
    t_start = time.perf_counter()
    rows: list = [None] * (len(plan.configs) * len(plan.seeds))
    curves: dict = {}
    refs: dict = {}
    groups_info = []
    keys_one = run_keys(plan.seeds)
    for gi, (gcfg, idx) in enumerate(plan.groups):
        swarm = (gcfg.n_agents, gcfg.n_neighbours)
        if swarm not in refs:
            refs[swarm] = references_and_expert(plan, gcfg, log)
            r = refs[swarm][0]
            log(
                f"[sweep] references N = {gcfg.n_agents}: random {r['random']['mean']:.3f}, expert "
                f"{r['expert']['mean']:.3f} ({r['expert_source']})"
            )
        ref, expert = refs[swarm]
        statics = {k: _fmt_value(plan.configs[idx[0]][k]) for k in STATIC_FIELDS if k in plan.configs[idx[0]]}
        log(
            f"[sweep] group {gi + 1}/{len(plan.groups)} {statics or ''}: {len(idx)} configurations x "
            f"{len(plan.seeds)} seeds, {gcfg.n_iterations} iterations of {gcfg.agent_steps_per_iteration} agent-steps"
        )
        cfgs = [plan.cfgs[i] for i in idx for _ in plan.seeds]
        hp = stack_hparams(cfgs)
        keys = np.concatenate([keys_one] * len(idx))
        res, info = run_group(
            Trainer(gcfg),
            hp,
            keys,
            expert,
            eval_modes=plan.eval_modes,
            eval_episodes=args.eval_episodes,
            devices=devices,
            max_memory_bytes=budget,
            iterations_per_call=args.iterations_per_call,
            log=log,
        )
        groups_info.append(dict(info, configs=len(idx), static=statics, n_iterations=gcfg.n_iterations))
        steps = (np.arange(gcfg.n_iterations) + 1) * gcfg.agent_steps_per_iteration
        lo, hi = ref["random"]["mean"], ref["expert"]["mean"]
        for j, ci in enumerate(idx):
            curves[ci] = (steps, res["curve"][j * len(plan.seeds) : (j + 1) * len(plan.seeds)])
            for si, seed in enumerate(plan.seeds):
                b = j * len(plan.seeds) + si
                row = {
                    "config_id": ci,
                    "config": {k: _json_value(v) for k, v in plan.configs[ci].items()},
                    "seed": seed,
                    "finite": bool(res["finite"][b]),
                }
                for m in plan.eval_modes:
                    s = float(res[f"score_{m}"][b])
                    row[f"score_{m}"] = _num(s)
                    row[f"normalised_{m}"] = _num(normalised(s, lo, hi)) if math.isfinite(s) else None
                row["score"] = row[f"score_{plan.eval_modes[0]}"]
                row["normalised"] = row[f"normalised_{plan.eval_modes[0]}"]
                row["eval"] = plan.eval_modes[0]
                row["policy_norm"] = float(res["policy_norm"][b])  # fingerprint of the final parameters
                row["curve_agent_steps"] = [int(x) for x in steps]
                row["curve"] = [_num(x) for x in res["curve"][b]]
                rows[ci * len(plan.seeds) + si] = row
    wall = time.perf_counter() - t_start
    meta = {
        "scenario": args.scenario,
        "algo": args.algo,
        "algo_name": "PS-AIRL" if args.algo == "airl" else "PS-PPO",
        "metric": METRICS[args.scenario],
        "grid": {k: [_json_value(v) for v in vs] for k, vs in plan.grid.items()},
        "random": args.random,
        "n_configs": len(plan.configs),
        "n_seeds": len(plan.seeds),
        "seeds": plan.seeds,
        "budget": args.budget or plan.cfgs[0].n_iterations * plan.cfgs[0].agent_steps_per_iteration,
        "eval_modes": list(plan.eval_modes),
        "eval_episodes": args.eval_episodes,
        "demos": plan.demos,
        "demos_file": args.demos_file,
        "devices": [str(d) for d in devices],
        "references": [dict(r[0], agents=a, neighbours=k) for (a, k), r in refs.items()],
        "groups": groups_info,
        "wall_s": wall,
    }
    if jax.process_index() != 0:
        return {}
    best = write_outputs(args.out, plan, rows, meta, curves)
    log(
        f"[sweep] done in {wall:.1f} s; best: {describe(best['config'])} (normalised "
        f"{best[plan.eval_modes[0]]['normalised'][0]:.3f}); outputs in {args.out}"
    )
    if args.algo == "ppo":
        log("[sweep] note: best_config.json holds PS-PPO hyperparameters; `run --config` applies them to PS-AIRL")
    return best


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.distributed:  # before anything touches a backend
            import jax

            jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        plan = plan_from_args(args)
        log = (lambda m: None) if args.no_progress else (lambda m: print(m, file=sys.stderr, flush=True))
        if not args.distributed or jax.process_index() == 0:
            if os.path.isdir(args.out) and args.force:
                shutil.rmtree(args.out)
            os.makedirs(args.out, exist_ok=True)
    except (SweepError, ValueError, OSError) as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        best = run_plan(plan, log)
    except KeyboardInterrupt:
        print("interrupted; no outputs were written", file=sys.stderr)
        return 130
    if best:
        print(
            dumps(
                {
                    "best": {k: _json_value(v) for k, v in best["config"].items()},
                    "normalised": best[plan.eval_modes[0]]["normalised"][0],
                    "out": args.out,
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
