"""The job's configuration: the job's settings (`JobConfig`), overrides of the shipped defaults
(`psairl_jax.defaults`, re-exported here) at a budget, and the named PRNG key schedule. Used by
`run`, `sweep`, the experiments and the tracks job alike.

This room sits below the job (`pipeline`) and above training (`train`): it builds configs, it
runs nothing.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax

from psairl_jax.defaults import (  # noqa: F401  (re-exported: the job's defaults are read here too)
    PAPER_VARIANT,
    default_airl_config,
    default_expert_config,
    envs_for,
    small_swarm_warmup,
)
from psairl_jax.engine.config import FLAT_FIELDS, HParams, TrainConfig, with_budget


class JobKeys(NamedTuple):
    """The named keys of one job, each derived from the job's seed alone (never from its place in a
    batch): demonstrations, PS-AIRL training, BC, evaluation, reward maps."""

    demos: jax.Array
    airl: jax.Array
    bc: jax.Array
    eval: jax.Array
    reward_map: jax.Array


def job_keys(seed: int) -> JobKeys:
    """The key schedule of a job with this seed (the split the job has always used)."""
    _, k_demo, k_airl, k_bc, k_eval, k_map = jax.random.split(jax.random.key(seed), 6)
    return JobKeys(k_demo, k_airl, k_bc, k_eval, k_map)


# the job's learners (`run --algos`); the training program's algorithms are engine.config.TRAIN_ALGOS
LEARNERS = ("ps-airl", "bc")
RESULT_KEYS = {"ps-airl": "ps_airl", "bc": "bc"}


def with_overrides(cfg: TrainConfig, overrides: dict) -> TrainConfig:
    """cfg with `overrides` applied (apply_overrides) at cfg's budget in agent-steps: the iterations
    follow a changed batch size, unless the overrides set n_iterations themselves."""
    if not overrides:
        return cfg
    budget = cfg.n_iterations * cfg.agent_steps_per_iteration
    cfg = apply_overrides(cfg, overrides)
    return cfg if "n_iterations" in overrides else with_budget(cfg, budget)


@dataclasses.dataclass(frozen=True)
class JobConfig:
    """Everything `run_job` needs; `algos` is a subset of LEARNERS."""

    scenario: str = "rendezvous"
    agents: int = 10
    neighbours: int = 10
    demos: int = 100
    seed: int = 0
    algos: tuple = LEARNERS
    budget: int | None = None
    expert_budget: int | None = None
    demos_file: str | None = None
    eval_seeds: int = 5
    eval_episodes: int = 10
    eval_deterministic: bool = False
    airl_overrides: tuple = ()  # ((TrainConfig or HParams field, value), ...)
    checkpoint_every: int = 1  # checkpoint every this many chunks (a run has about 20 chunks)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["algos"] = list(self.algos)
        d["airl_overrides"] = dict(self.airl_overrides)
        return d


def apply_overrides(cfg: TrainConfig, overrides: dict) -> TrainConfig:
    """Set TrainConfig fields (flat names, routed to their part by `TrainConfig.with_fields`) or
    HParams fields by name (sweeps and --config files use this); scenario, n_agents and algo are
    the job's, not overrides. A PS-AIRL field on a PS-PPO config is a ValueError."""
    hp_fields = {f.name for f in dataclasses.fields(HParams)}
    settable = set(FLAT_FIELDS) - {"scenario", "n_agents", "algo"}
    hp = {k: float(v) for k, v in overrides.items() if k in hp_fields}
    rest = {k: v for k, v in overrides.items() if k not in hp_fields}
    unknown = sorted(set(rest) - settable)
    if unknown:
        raise ValueError(f"unknown training setting(s) {', '.join(unknown)}")
    return cfg.with_fields(hparams=dataclasses.replace(cfg.hparams, **hp), **rest)


def airl_config(job: JobConfig) -> TrainConfig:
    cfg = default_airl_config(job.scenario, job.agents, job.neighbours, job.budget)
    cfg = apply_overrides(cfg, dict(job.airl_overrides))
    if job.budget is not None or "n_iterations" not in dict(job.airl_overrides):
        cfg = with_budget(cfg, job.budget or cfg.n_iterations * cfg.agent_steps_per_iteration)
    return cfg
