"""The job's configuration: shipped defaults per scenario and N, overrides, budget -> iterations,
and the named PRNG key schedule. Used by `run`, `sweep`, the experiments and the tracks job alike.

This room sits below the job (`pipeline`) and above training (`train`): it builds configs, it
runs nothing.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax

from psairl_jax.engine.program import HParams, TrainConfig

# The paper's PS-AIRL as published (no BC warm start, the policy trained from the first update, the
# Gaussian density on the unclipped sample): `--config` with {"ps_airl": PAPER_VARIANT} runs it.
PAPER_VARIANT = {"action_likelihood": "gaussian", "bc_warm_start": 0, "policy_freeze": 0, "policy_warmup": 0}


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


ALGOS = ("ps-airl", "bc")
RESULT_KEYS = {"ps-airl": "ps_airl", "bc": "bc"}


def envs_for(agents: int) -> int:
    """Parallel envs per iteration: 8 up to N = 10, then fewer so that an iteration stays near
    8,000 agent-steps (N = 15: 5, N = 20: 4, N >= 160: 1) and a fixed budget keeps its number of
    updates (measured: the N = 20 rendezvous expert with 8 envs, 150 iterations, stayed at -162)."""
    return max(1, min(8, round(80 / agents)))


def default_expert_config(agents: int, neighbours: int = 10, budget: int | None = None) -> TrainConfig:
    """PS-PPO on the true rendezvous reward, sized to train on 2 CPU cores in a few minutes.

    Each agent trains on its own share of eq. 11 (`reward_split="agent"`): the same objective and
    score as the team reward, but with credit assigned per agent (measured at N = 20: the team
    reward left seeds 2 and 3 at 0.86 and 0.55 of the scripted controller, the shares 0.98 both).
    """
    cfg = TrainConfig(
        scenario="rendezvous",
        n_agents=agents,
        n_neighbours=neighbours,
        algo="ppo",
        env_overrides=(("reward_split", "agent"),),
        n_envs=envs_for(agents),
        n_steps=100,
        n_epochs=4,
        n_minibatches=4,
        init_log_std=-1.0,
        hparams=HParams(lr=3e-4, ent_coef=0.0),
    )
    return with_budget(cfg, budget or 2_400_000)


def default_airl_config(scenario: str, agents: int, neighbours: int = 10, budget: int | None = None) -> TrainConfig:
    """PS-AIRL defaults per scenario (budget in agent-steps).

    g is a 2 x 64 MLP here rather than the paper's linear g: a reward linear in the action cannot
    prefer one turning rate in a given state, so r = g - log pi has no interior optimum and the
    policy's entropy grows without bound (measured: linear g stays at the random score on Vicsek).
    The policy starts from BC on the demonstrations and is frozen for the first iterations while the
    discriminator and the value function learn, and actions are scored by the censored likelihood
    (README, "Deviations from the paper"); PAPER_VARIANT switches them off.

    Vicsek below N = 10 also ramps the policy's step size in over 20 iterations after the freeze
    (`policy_warmup`): at N = 5 the first full steps collapsed one Table II run in 20 and left the
    row 0.02-0.03 below BC, the ramp kept all 20 runs at 0.93 or above, within 0.015 of BC; at
    N = 10 the same ramp cost 0.01-0.03 (experiments/README.md, section 1b), so N >= 10 keeps full steps.
    """
    cfg = TrainConfig(
        scenario=scenario,
        n_agents=agents,
        n_neighbours=neighbours,
        algo="airl",
        n_envs=envs_for(agents),
        n_steps=100,
        n_epochs=4,
        n_minibatches=4,
        disc_steps=8,
        disc_batch=2048,
        g_hidden=(64, 64),
        init_log_std=-1.0,
        action_likelihood="censored",
        bc_warm_start=2000,
        policy_freeze=10,
        anneal_lr=True,
        policy_warmup=small_swarm_warmup(scenario, agents),
        hparams=HParams(lr=3e-3, disc_lr=1e-3, ent_coef=0.0),
    )
    return with_budget(cfg, budget or (1_600_000 if scenario == "vicsek" else 2_400_000))


def small_swarm_warmup(scenario: str, agents: int) -> int:
    """The shipped `policy_warmup`: 20 iterations for Vicsek below N = 10, else 0 (full steps at once)."""
    return 20 if scenario == "vicsek" and agents < 10 else 0


def with_overrides(cfg: TrainConfig, overrides: dict) -> TrainConfig:
    """cfg with `overrides` applied (apply_overrides) at cfg's budget in agent-steps: the iterations
    follow a changed batch size, unless the overrides set n_iterations themselves."""
    if not overrides:
        return cfg
    budget = cfg.n_iterations * cfg.agent_steps_per_iteration
    cfg = apply_overrides(cfg, overrides)
    return cfg if "n_iterations" in overrides else with_budget(cfg, budget)


def with_budget(cfg: TrainConfig, budget: int) -> TrainConfig:
    """The config with as many iterations as `budget` agent-steps need (rounded up, at least 1)."""
    iters = max(1, math.ceil(budget / cfg.agent_steps_per_iteration))
    return dataclasses.replace(cfg, n_iterations=iters)


@dataclasses.dataclass(frozen=True)
class JobConfig:
    """Everything `run_job` needs; `algos` is a subset of ALGOS."""

    scenario: str = "rendezvous"
    agents: int = 10
    neighbours: int = 10
    demos: int = 100
    seed: int = 0
    algos: tuple = ALGOS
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
    """Set TrainConfig or HParams fields by name (sweeps and --config files use this)."""
    hp_fields = {f.name for f in dataclasses.fields(HParams)}
    cfg_fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"hparams", "scenario", "n_agents", "algo"}
    hp = {k: float(v) for k, v in overrides.items() if k in hp_fields}
    rest = {k: v for k, v in overrides.items() if k not in hp_fields}
    unknown = sorted(set(rest) - cfg_fields)
    if unknown:
        raise ValueError(f"unknown training setting(s) {', '.join(unknown)}")
    for k in ("hidden", "g_hidden", "h_hidden"):
        if k in rest:
            rest[k] = tuple(int(x) for x in rest[k])
    return dataclasses.replace(cfg, hparams=dataclasses.replace(cfg.hparams, **hp), **rest)


def airl_config(job: JobConfig) -> TrainConfig:
    cfg = default_airl_config(job.scenario, job.agents, job.neighbours, job.budget)
    cfg = apply_overrides(cfg, dict(job.airl_overrides))
    if job.budget is not None or "n_iterations" not in dict(job.airl_overrides):
        cfg = with_budget(cfg, job.budget or cfg.n_iterations * cfg.agent_steps_per_iteration)
    return cfg
