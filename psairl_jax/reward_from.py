"""`python -m psairl_jax.run --reward-from RUN_DIR`: PS-PPO from scratch on a frozen learned reward.

The reward is g(o, a), the state-action part of the discriminator's f = g + gamma h(o') - h(o) of
a finished PS-AIRL run, scaled by 1 / std of g over that run's demonstrations. g, not f: the
shaping term gamma h(o') - h(o) is a potential fitted to the training swarm's own dynamics and
changes no optimal policy, and g is what the transfer experiment measured
(experiments/results/reward_transfer: 0.96 / 0.97 of the expert at N = 50 / 100 at twice the
training density; at N = 10 PPO on g and on f scored alike, 0.87 and 0.89, the f runs with four
times the spread, experiments/results/reward_recovery).

The new run may have another N and density (`--density k`: k times as many agents per area as the
training run, the square world's side grown as sqrt(N / (k N0))); the observation layout (scenario,
K, the environment's other settings) is the training run's, so the reward's network fits. The
policy is scored on the true metric beside the expert (Vicsek: the rule expert; rendezvous: the
scripted centroid controller) and random actions at that N and density, and the exploitation check
(`psairl_jax.exploit`) compares what g and the true metric say of it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.errors import UsageError
from psairl_jax.learned_reward import (  # noqa: F401  (re-exported: the experiments read them here)
    REWARD,
    check_budget_and_resume,
    g_scale,
    learned_reward,
    learned_reward_trainer,
    reward_params,
)

# PS-PPO settings on a learned Vicsek reward (measured, N = 10, 3 PS-AIRL seeds, PPO on g from scratch;
# summarised in experiments/README.md): the rendezvous expert's lr 3e-4 left PPO at 0.64 on g (0.68 on
# the true order parameter) after 1.6 M agent-steps; lr 3e-3 decaying to 0 reached 0.92 on the true
# reward but let PPO exploit g (0.24); lr 1e-3 decaying to 0 gave 0.85 at 1.6 M and 0.92-0.98 at 3.2 M.
VICSEK_RETRAIN = {"lr": 1e-3, "anneal_lr": True}
VICSEK_RETRAIN_BUDGET = 3_200_000
CHECK_EPISODES = 4  # rollouts per policy for the exploitation check (E * T * N agent-steps of g)


# --------------------------------------------------------------------------- PPO on a learned reward
def retrain_config(
    scenario: str, n: int, budget: int | None, world_size: float | None = None, *, neighbours: int = 10, env=()
):
    """PS-PPO settings for training on a learned reward: the rendezvous expert's
    (config.default_expert_config) with the scenario swapped; for Vicsek, VICSEK_RETRAIN (lr 1e-3
    decaying linearly to 0) and a default budget of VICSEK_RETRAIN_BUDGET agent-steps. The
    expert's rendezvous-only reward split is dropped (the learned reward is per agent anyway);
    `env` ((name, value), ...) are environment settings to keep, `world_size` overrides the world."""
    from psairl_jax.config import apply_overrides, default_expert_config, with_budget

    cfg = default_expert_config(n, neighbours, budget=budget)
    over = dict(env)
    over.pop("reward_split", None)
    if world_size is not None:
        over["world_size"] = float(world_size)
    cfg = dataclasses.replace(cfg, scenario=scenario, env_overrides=tuple(sorted(over.items())))
    if scenario == "vicsek":
        cfg = with_budget(apply_overrides(cfg, VICSEK_RETRAIN), budget or VICSEK_RETRAIN_BUDGET)
    return cfg


def world_side(world0: float, n: int, n0: int, k: float) -> float:
    """Side of the square world holding n agents at k times the density of n0 agents on world0 x world0."""
    return world0 * math.sqrt(n / (k * n0))


# --------------------------------------------------------------------------- the source run
class Source(NamedTuple):
    """A finished PS-AIRL run's learned reward: its directory, training config, discriminator
    parameters, demonstrations (obs [R, D], u [R, 2] normalised and clipped) and job settings."""

    path: str
    config: object  # TrainConfig of the PS-AIRL run
    disc_params: dict
    demos_obs: np.ndarray
    demos_u: np.ndarray
    job: dict


def _refuse(path: str, why: str):
    raise UsageError(f"--reward-from {path} {why}")


def read_source_config(path: str, scenario: str, neighbours: int | None):
    """The PS-AIRL TrainConfig and job dict of run directory `path`, checked against the new run.

    Reads only config.json and the checkpoint's directory listing; raises UsageError (one
    sentence) for a directory that holds no finished PS-AIRL model or whose observation layout
    does not fit (another scenario, another K).
    """
    from psairl_jax.train import TrainConfig

    if not os.path.isdir(path):
        _refuse(path, "is not a directory")
    cfg_path, ckpt_dir = os.path.join(path, "config.json"), os.path.join(path, "ps_airl", "ckpt")
    try:
        with open(cfg_path, encoding="utf-8") as f:
            saved = json.load(f)
    except (OSError, ValueError):
        saved = None
    if isinstance(saved, dict) and "tracks" in saved:
        _refuse(path, f"is a tracks run, not a {scenario} one; pass --scenario tracks to train on the fish's reward")
    if not isinstance(saved, dict) or not isinstance(saved.get("ps_airl"), dict) or not os.path.isdir(ckpt_dir):
        _refuse(path, "holds no PS-AIRL model (no config.json with a ps_airl config and ps_airl/ckpt beside it)")
    try:
        cfg = TrainConfig.from_dict(saved["ps_airl"])
        cfg.validate()
    except (TypeError, ValueError, KeyError) as e:
        _refuse(path, f"holds an unreadable PS-AIRL config ({' '.join(str(e).split())})")
    if cfg.airl is None:
        _refuse(path, "holds a PS-PPO run, not a PS-AIRL model")
    if cfg.scenario != scenario:
        _refuse(path, f"holds a reward learned in scenario {cfg.scenario}, not in --scenario {scenario}")
    if neighbours is not None and neighbours != cfg.n_neighbours:
        _refuse(
            path,
            f"holds a reward over observations of K = {cfg.n_neighbours} neighbours, so --neighbours "
            f"{neighbours} would not fit it",
        )
    job = saved.get("job") if isinstance(saved.get("job"), dict) else {}
    return cfg, job


def load_source(path: str, scenario: str, neighbours: int | None) -> Source:
    """`read_source_config`, then the learned reward's parameters and the demonstrations."""
    from psairl_jax import demos as demos_io
    from psairl_jax.checkpoint import Checkpointer, CheckpointError
    from psairl_jax.train import Trainer, expert_from_demos

    cfg, job = read_source_config(path, scenario, neighbours)
    trainer = Trainer(cfg)
    try:
        with Checkpointer(os.path.join(path, "ps_airl", "ckpt")) as ck:
            step = ck.latest_step()
            if step is None:
                _refuse(path, "holds no PS-AIRL model (its ps_airl/ckpt has no finished checkpoint)")
            if step < cfg.n_iterations:
                _refuse(path, f"holds an unfinished PS-AIRL run (iteration {step} of {cfg.n_iterations})")
            template = jax.eval_shape(trainer.init, jax.random.key(0))
            runner, _, _ = ck.restore(template)
    except CheckpointError as e:
        _refuse(path, f"holds a PS-AIRL checkpoint that does not fit its config ({str(e).rstrip('.')})")
    demos_path = os.path.join(path, "demos.npz")
    if not os.path.isfile(demos_path) and isinstance(job.get("demos_file"), str):
        demos_path = job["demos_file"]
    if not os.path.isfile(demos_path):
        _refuse(path, "holds no demonstrations (demos.npz) to scale its learned reward by")
    try:
        demos = demos_io.load_demos(
            demos_path, scenario=cfg.scenario, n_agents=cfg.n_agents, n_neighbours=cfg.n_neighbours
        )
    except demos_io.DemosError as e:
        _refuse(path, f"holds demonstrations that cannot be used ({str(e).rstrip('.')})")
    expert = expert_from_demos(demos, trainer.env_params)
    return Source(path, cfg, runner.disc_params, np.asarray(expert.obs), np.asarray(expert.actions), job)


# --------------------------------------------------------------------------- the job
def run_reward_from(
    source: Source,
    out: str,
    *,
    agents: int,
    density: float = 1.0,
    seed: int = 0,
    budget: int | None = None,
    eval_seeds: int = 5,
    eval_episodes: int = 10,
    checkpoint_every: int = 1,
    resume: bool = False,
    log=print,
    train_key=None,
    overrides: dict | None = None,
) -> dict:
    """Train PS-PPO on the source's g at N = agents and `density` times its density, score it and
    check for exploitation; writes config.json, ppo_on_g/ (checkpoints, metrics.jsonl),
    learning_curve.png, summary.md and results.json (last) into `out`; returns the results.
    train_key: PS-PPO's key (default: the job's PS-AIRL key of `seed`, config.job_keys); overrides:
    PS-PPO settings by name (config.apply_overrides) on top of `retrain_config`, at its budget."""
    from psairl_jax import exploit
    from psairl_jax.config import job_keys
    from psairl_jax.evaluate import METRICS, evaluate, expert_act, normalised, random_act
    from psairl_jax.io import atomic_write, write_json
    from psairl_jax.loop import train_run
    from psairl_jax.train import Trainer

    timings: dict[str, float] = {}
    scfg = source.config
    airl_trainer = Trainer(scfg)
    world = world_side(float(airl_trainer.env_params.world_size), agents, scfg.n_agents, density)
    env_kept = tuple((k, v) for k, v in scfg.env_overrides if k != "world_size")
    pcfg = retrain_config(scfg.scenario, agents, budget, world, neighbours=scfg.n_neighbours, env=env_kept)
    if overrides:
        from psairl_jax.config import with_overrides

        pcfg = with_overrides(pcfg, overrides)
    trainer = learned_reward_trainer(pcfg, airl_trainer)
    env, ep = trainer.env, trainer.env_params
    scale = g_scale(airl_trainer, source.disc_params, source.demos_obs, source.demos_u)
    rp = reward_params(source.disc_params, scale, 0.0)
    os.makedirs(out, exist_ok=True)
    settings = {
        "reward_from": os.path.abspath(source.path),
        "reward": REWARD,
        "reward_scale": scale,
        "source_agents": scfg.n_agents,
        "source_seed": source.job.get("seed"),
        "agents": agents,
        "density_factor": density,
        "world_size": world,
        "seed": seed,
    }
    write_json(os.path.join(out, "config.json"), {"reward_from": settings, "ppo": pcfg.to_dict()})

    keys = job_keys(seed)
    t = time.perf_counter()
    log(f"[ppo on learned g] {pcfg.n_iterations} iterations of {pcfg.agent_steps_per_iteration} agent-steps")
    runner, _, history, tm = train_run(
        trainer,
        keys.airl if train_key is None else train_key,
        disc_params=rp,
        ckpt_dir=os.path.join(out, "ppo_on_g", "ckpt"),
        resume=resume,
        log_path=os.path.join(out, "ppo_on_g", "metrics.jsonl"),
        checkpoint_every=checkpoint_every,
        on_chunk=lambda it, s, row: log(
            f"[ppo on learned g] iteration {it}/{pcfg.n_iterations}: true return {row.get('mean_return', math.nan):.2f}"
        ),
    )
    timings["ppo_train"] = time.perf_counter() - t
    timings["ppo_compile"] = tm["compile_s"]

    t = time.perf_counter()
    ev = lambda act: evaluate(env, ep, act, keys.eval, eval_seeds, eval_episodes)  # noqa: E731
    policy_act = trainer.act_fn(runner.params, runner.norm)
    reference = "expert" if scfg.scenario == "vicsek" else "scripted"
    results: dict = {
        "scenario": scfg.scenario,
        "agents": agents,
        "seed": seed,
        "metric": METRICS[scfg.scenario],
        "reward_from": settings,
        "reference": reference,
        reference: ev(expert_act(env, ep)),
        "random": ev(random_act(env, ep)),
        "ppo_on_learned_g": ev(policy_act),
    }
    lo, hi = results["random"]["mean"], results[reference]["mean"]
    norm = normalised(results["ppo_on_learned_g"]["mean"], lo, hi)
    results["normalised"] = {"ppo_on_learned_g": norm if math.isfinite(norm) else None}
    timings["evaluate"] = time.perf_counter() - t

    t = time.perf_counter()
    g_fn = lambda o, u: airl_trainer.reward_g(source.disc_params, o, u)  # noqa: E731
    k_pol, k_ref = jax.random.split(keys.reward_map)
    g_pol, true_pol = exploit.rollout_g(g_fn, env, ep, policy_act, k_pol, CHECK_EPISODES)
    g_ref, _ = exploit.rollout_g(g_fn, env, ep, expert_act(env, ep), k_ref, CHECK_EPISODES)
    g_demos = np.asarray(jax.jit(g_fn)(jnp.asarray(source.demos_obs), jnp.asarray(source.demos_u)), np.float64)
    check = {
        "pearson_g_true": exploit.pearson(g_pol, true_pol),
        "g_spread": exploit.spread(g_pol, g_demos),
        "g_reference_mean": float(g_ref.mean()),
        "rollout_episodes": CHECK_EPISODES,
    }
    check.update(exploit.learned_vs_true(float(g_pol.mean()), float(g_ref.mean()), float(g_demos.std()), norm))
    check.update(reference=reference, normalised_by=reference)
    # the learned-reward trainer's `true_reward` metric is the frozen reward's mean (train.Trainer)
    check["training"] = exploit.history_trend(history, "true_reward", "mean_return")
    results["exploitation"] = check
    timings["exploitation_check"] = time.perf_counter() - t
    timings["total"] = sum(v for k, v in timings.items() if not k.endswith("compile"))
    results["timings_s"] = timings
    results["config"] = {"reward_from": settings, "ppo": pcfg.to_dict(), "ps_airl": scfg.to_dict()}

    _learning_curve(out, history, results, pcfg, env)
    atomic_write(os.path.join(out, "summary.md"), summary_markdown(results))
    write_json(os.path.join(out, "results.json"), results)
    return results


def _learning_curve(out: str, history: list[dict], results: dict, pcfg, env) -> None:
    from psairl_jax.plots import plot_learning_curves

    rows = history[math.ceil(env.max_steps / pcfg.n_steps) - 1 :]  # no finished episode before
    if not rows:
        return
    x = np.array([h["agent_steps"] for h in rows])
    ref = results["reference"]
    plot_learning_curves(
        os.path.join(out, "learning_curve.png"),
        {"PS-PPO on learned g": (x, np.array([h["mean_return"] for h in rows]))},
        xlabel="agent-steps",
        ylabel=results["metric"].replace("_", " "),
        hlines={ref: results[ref]["mean"], "random": results["random"]["mean"]},
        title=f"{results['scenario']}, N = {results['agents']}, {results['reward_from']['density_factor']:g} x density",
        diagnostics={"learned reward": {"scaled g per agent-step": (x, np.array([h["true_reward"] for h in rows]))}},
    )


def summary_markdown(results: dict) -> str:
    """The scores at the new N and density, and the exploitation check, as a short table."""
    from psairl_jax import exploit

    s = results["reward_from"]
    ref = results["reference"]
    fmt = lambda r: f"{r['mean']:.2f} ± {r['std']:.2f}"  # noqa: E731
    norm = results["normalised"]["ppo_on_learned_g"]
    lines = [
        f"# {results['scenario']}: PS-PPO on the learned reward g of {s['reward_from']}",
        "",
        f"Learned at N = {s['source_agents']}; trained here at N = {s['agents']}, "
        f"{s['density_factor']:g} x its density (world side {s['world_size']:.3f}).",
        "",
        f"| #Agents | Policy | {results['metric'].replace('_', ' ')} | normalised |",
        "|---|---|---|---|",
        f"| {s['agents']} | {'Rule expert' if ref == 'expert' else 'Scripted centroid'} | {fmt(results[ref])} | 1 |",
        f"| {s['agents']} | PS-PPO on learned g | {fmt(results['ppo_on_learned_g'])} | "
        f"{'' if norm is None else f'{norm:.3f}'} |",
        f"| {s['agents']} | Random | {fmt(results['random'])} | 0 |",
        "",
        f"Mean ± std over seeds × episodes; normalised: random 0, {ref} 1.",
    ]
    c = results["exploitation"]
    num = lambda v, f: "n/a" if v is None else format(v, f)  # noqa: E731
    lines.append(
        f"Exploitation check: g rates the policy {num(c['learned_gap'], '+.2f')} demonstration stds "
        f"against the {ref}; Pearson(g, true per-agent reward) on its rollouts {num(c['pearson_g_true'], '.3f')}."
    )
    warn = exploit.summary_line(c)
    if warn:
        lines += ["", warn]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in results["timings_s"].items())]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the command's checks
# flags of the main job that a --reward-from run does not read (refused rather than ignored)
UNUSED_FLAGS = (
    ("demos", "--demos"),
    ("algos", "--algos"),
    ("algo", "--algo"),
    ("expert_budget", "--expert-budget"),
    ("demos_file", "--demos-file"),
    ("data", "--data"),
    ("fps", "--fps"),
    ("config", "--config"),
    ("expert_dir", "--expert-dir"),
)


def job_from_args(args, job_fields: dict):
    """`run.job_from_args` for --reward-from: (JobConfig, out dir), every flag checked, nothing written.

    `job_fields` is the command's checker per job field (`run.JOB_FIELDS`), passed in so that this
    module does not import the command above it."""
    from psairl_jax.cli import real_value
    from psairl_jax.config import JobConfig
    from psairl_jax.tracks.options import given_tracks_flags

    if args.scenario not in ("vicsek", "rendezvous", "tracks"):
        raise UsageError(f"unknown scenario {args.scenario!r}; --reward-from takes vicsek, rendezvous or tracks")
    tracks = args.scenario == "tracks"
    # a tracks source re-reads its recording (--data where it has moved) with its own tracks settings
    unused = [(n, f) for n, f in UNUSED_FLAGS if not (tracks and n == "data")]
    given = [flag for name, flag in unused if getattr(args, name, None) not in (None, False)]
    given += list(given_tracks_flags(args))
    if tracks and args.density is not None:
        given.append("--density")  # the arena is the recording's tank: only the group size changes
    if args.accept_env_mismatch:
        given.append("--accept-env-mismatch")
    if given:
        raise UsageError(
            f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} not read by --reward-from, "
            "which trains PS-PPO on a learned reward"
        )
    neighbours = None if args.neighbours is None else job_fields["neighbours"]("--neighbours", args.neighbours)
    if tracks:
        from psairl_jax.tracks_reward_from import is_tracks_run, read_tracks_source

        if not os.path.isdir(args.reward_from):
            _refuse(args.reward_from, "is not a directory")
        if not is_tracks_run(args.reward_from):
            _refuse(args.reward_from, "is not a tracks run (no config.json with a tracks part); drop --scenario tracks")
        cfg = read_tracks_source(args.reward_from, neighbours, args.data).config
    else:
        cfg, _ = read_source_config(args.reward_from, args.scenario, neighbours)
    base = {"scenario": args.scenario, "neighbours": cfg.n_neighbours, "agents": cfg.n_agents}
    for field in ("agents", "seed", "budget", "eval_seeds", "eval_episodes", "checkpoint_every"):
        v = getattr(args, field)
        if v is not None:
            base[field] = job_fields[field]("--" + field.replace("_", "-"), v)
    density = 1.0 if args.density is None else real_value("--density", args.density)
    if not (math.isfinite(density) and density > 0):
        raise UsageError(f"--density must be a positive factor of the training density, got {args.density}")
    job = JobConfig(**base)
    name = os.path.basename(os.path.normpath(args.reward_from))
    tag = f"N{job.agents}" if tracks else f"N{job.agents}_k{density:g}"
    out = args.out or os.path.join("runs", f"{args.scenario}_{tag}_from_{name}_seed{job.seed}")
    src, dst = os.path.realpath(args.reward_from), os.path.realpath(out)
    if dst == src or src.startswith(dst + os.sep):
        raise UsageError(f"--out {out} would overwrite the --reward-from run {args.reward_from}; choose another --out")
    return job, out


def check_args(job, args, out: str, max_iterations: int) -> None:
    """`run.check_job` for --reward-from: the source's model, checkpoint and demonstrations are read,
    the PS-PPO config built, and a --resume compared with the run's settings."""
    if job.scenario == "tracks":
        from psairl_jax.tracks_reward_from import check_args as check_tracks

        return check_tracks(job, args, out, max_iterations)
    source = load_source(args.reward_from, job.scenario, job.neighbours)
    density = 1.0 if args.density is None else float(args.density)
    from psairl_jax.train import Trainer

    world0 = float(Trainer(source.config).env_params.world_size)
    world = world_side(world0, job.agents, source.config.n_agents, density)
    env_kept = tuple((k, v) for k, v in source.config.env_overrides if k != "world_size")
    try:
        cfg = retrain_config(job.scenario, job.agents, job.budget, world, neighbours=job.neighbours, env=env_kept)
        cfg.validate()
        Trainer(cfg)  # the environment at this N and world
    except (TypeError, ValueError) as e:
        raise UsageError(f"invalid training settings for --reward-from: {e}") from None
    now = {
        "reward_from": os.path.abspath(args.reward_from),
        "agents": job.agents,
        "density_factor": density,
        "seed": job.seed,
    }
    check_budget_and_resume(cfg, max_iterations, out, args.resume, now)


def run_from_args(job, args, out: str) -> dict:
    """`run.run` for --reward-from."""
    import sys

    log = (lambda *a, **k: None) if args.no_progress else (lambda m: print(m, file=sys.stderr))
    shared = dict(
        agents=job.agents,
        seed=job.seed,
        budget=job.budget,
        eval_seeds=job.eval_seeds,
        eval_episodes=job.eval_episodes,
        checkpoint_every=job.checkpoint_every,
        resume=args.resume,
        log=log,
    )
    if job.scenario == "tracks":
        from psairl_jax.tracks_reward_from import read_tracks_source, run_tracks_reward_from

        return run_tracks_reward_from(read_tracks_source(args.reward_from, job.neighbours, args.data), out, **shared)
    density = 1.0 if args.density is None else float(args.density)
    return run_reward_from(load_source(args.reward_from, job.scenario, job.neighbours), out, density=density, **shared)
