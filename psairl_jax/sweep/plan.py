"""The sweep's command line and plan: flags parsed and every value checked (one sentence and exit
status 2 for bad input, before anything compiles), then the references, expert and demonstrations
a `run` job with the same seed would use.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os

from psairl_jax import compile_cache
from psairl_jax.cli import Parser, at_least
from psairl_jax.engine.config import TrainConfig
from psairl_jax.sweep.grid import DISC_ONLY, SweepError, describe, expand, group_configs, parse_grid, train_config

SCENARIOS = ("vicsek", "rendezvous")
EVAL_MODES = ("stochastic", "deterministic", "both")
DESCRIPTION = "`python -m psairl_jax.sweep`: hyperparameter sweeps as jitted, vmapped, sharded programs."


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m psairl_jax.sweep", description=DESCRIPTION, error=SweepError)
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
    p.add_argument("--no-compile-cache", action="store_true", help=compile_cache.FLAG_HELP)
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
    """Validate every flag and configuration; raise a UsageError (one sentence; a SweepError for what
    only a sweep checks) for bad input."""
    if args.scenario not in SCENARIOS:
        raise SweepError(f"unknown scenario {args.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    if args.algo not in ("airl", "ppo"):
        raise SweepError(f"--algo must be airl or ppo, got {args.algo!r}")
    try:
        n_seeds = int(args.seeds)
    except ValueError:
        raise SweepError(f"--seeds must be a whole number of seeds, got {args.seeds!r}") from None
    at_least("--seeds", n_seeds, 1)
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
        at_least(f"--{flag}", v, lo)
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
    from psairl_jax.engine.program import Trainer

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
    from psairl_jax.engine.program import Trainer, expert_from_demos
    from psairl_jax.evaluate import evaluate, expert_act, random_act
    from psairl_jax.pipeline import collect_demos, get_expert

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
