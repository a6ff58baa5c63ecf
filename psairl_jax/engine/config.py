"""The static and traced settings of one training: `TrainConfig` (shapes, loop counts, options)
and `HParams` (what a sweep may vary without recompiling), with their range checks."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from flax import struct

from psairl_jax import networks

# the training program's algorithms (TrainConfig.algo); the job's learners are config.LEARNERS
TRAIN_ALGOS = ("ppo", "airl")


@struct.dataclass
class HParams:
    """Traced hyperparameters (every leaf may carry a leading sweep axis).

    ent_coef defaults to 0: in PS-AIRL the reward f - log pi already contains the entropy term.
    vf_clip <= 0 disables value clipping. reward_scale multiplies the reward PPO sees.
    target_kl > 0 stops an iteration's policy updates at the first minibatch whose approximate KL
    from the rollout's policy exceeds 1.5 x target_kl (the value function keeps learning); 0 = off.
    """

    lr: Any = 3e-4
    clip_eps: Any = 0.2
    ent_coef: Any = 0.0
    vf_coef: Any = 0.5
    vf_clip: Any = 0.0
    gamma: Any = 0.99
    lam: Any = 0.95
    max_grad_norm: Any = 0.5
    disc_lr: Any = 3e-4
    grad_penalty: Any = 0.0
    reward_scale: Any = 1.0
    target_kl: Any = 0.0


HPARAM_FIELDS = tuple(f.name for f in dataclasses.fields(HParams))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static training configuration. Batch per iteration: n_steps x n_envs x n_agents transitions."""

    scenario: str = "rendezvous"
    n_agents: int = 10
    n_neighbours: int = 10
    env_overrides: tuple = ()  # ((name, value), ...) passed to envs.make
    algo: str = "ppo"
    n_envs: int = 8
    n_steps: int = 128
    n_iterations: int = 100
    n_epochs: int = 4
    n_minibatches: int = 4
    hidden: tuple = (64, 64)
    init_log_std: float = -0.5
    normalize_obs: bool = True
    disc_steps: int = 4
    disc_batch: int = 2048
    g_hidden: tuple = ()
    g_state_only: bool = False  # g(o) instead of g(o, a) (networks.Discriminator.state_only)
    h_hidden: tuple = (64, 64)
    normalize_reward: bool = True
    anneal_lr: bool = False  # policy/value lr decays linearly to 0 over the n_iterations
    # how the policy, the discriminator and BC score an action (networks.ACTION_LIKELIHOODS)
    action_likelihood: str = "gaussian"
    # PS-AIRL only: Adam steps of behavioural cloning on the expert transitions that initialise the
    # policy (and the observation statistics, from the expert's observations) in `init`; 0 = none
    bc_warm_start: int = 0
    bc_batch: int = 1024
    bc_lr: float = 1e-3
    # PS-AIRL only: first iterations in which the policy is frozen while the discriminator and the
    # value function train on its rollouts (so the reward and the advantages mean something first)
    policy_freeze: int = 0
    # PS-AIRL only: after the freeze, the policy's step size ramps linearly to full over this many
    # iterations (engine.optim.policy_step); 0 = full steps at once
    policy_warmup: int = 0
    # PS-AIRL only: the policy's Adam moments follow its PPO gradients during the freeze (only its steps
    # are withheld). Policy and value share one Adam, whose step count runs on through the freeze; with
    # False the policy's gradients are zeroed there, its second moment stays near 0 and the first
    # unfrozen steps come out 1.2-2.6x a fresh Adam's (experiments/README.md, section 1b)
    adam_through_freeze: bool = False
    # PS-AIRL only: fraction of the discriminator's negatives that are counterfactual transitions under
    # uniform random actions from the rollout's states (one extra env step per rollout step), so the
    # learned reward is trained over the whole action box (airl.mixture_log_pi); 0 = the paper's form
    disc_uniform_frac: float = 0.0
    hparams: HParams = dataclasses.field(default_factory=HParams)

    @property
    def batch_size(self) -> int:
        return self.n_steps * self.n_envs * self.n_agents

    @property
    def agent_steps_per_iteration(self) -> int:
        return self.batch_size

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "hparams"}
        d["env_overrides"] = dict(self.env_overrides)
        for k in ("hidden", "g_hidden", "h_hidden"):
            d[k] = list(d[k])
        d["hparams"] = {k: float(getattr(self.hparams, k)) for k in HPARAM_FIELDS}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        hp = HParams(**{k: float(v) for k, v in d.pop("hparams", {}).items()})
        d["env_overrides"] = tuple(sorted(dict(d.get("env_overrides", {})).items()))
        for k in ("hidden", "g_hidden", "h_hidden"):
            if k in d:
                d[k] = tuple(int(x) for x in d[k])
        return cls(hparams=hp, **d)

    def validate(self) -> None:
        """Raise ValueError (one sentence) for a setting out of range."""
        if self.algo not in TRAIN_ALGOS:
            raise ValueError(f"unknown algorithm {self.algo!r}; choose one of {', '.join(TRAIN_ALGOS)}")
        for k in (
            "n_envs",
            "n_steps",
            "n_iterations",
            "n_epochs",
            "n_minibatches",
            "disc_steps",
            "disc_batch",
            "bc_batch",
        ):
            if getattr(self, k) < 1:
                raise ValueError(f"{k} must be at least 1, got {getattr(self, k)}")
        for k in ("bc_warm_start", "policy_freeze", "policy_warmup"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be at least 0, got {getattr(self, k)}")
        if not (0.0 <= self.disc_uniform_frac < 1.0):
            raise ValueError(f"disc_uniform_frac must be in [0, 1), got {self.disc_uniform_frac}")
        for k in ("g_state_only", "adam_through_freeze"):
            if not isinstance(getattr(self, k), bool):
                raise ValueError(f"{k} must be true or false, got {getattr(self, k)!r}")
        if self.action_likelihood not in networks.ACTION_LIKELIHOODS:
            raise ValueError(
                f"action_likelihood must be one of {', '.join(networks.ACTION_LIKELIHOODS)}, "
                f"got {self.action_likelihood!r}"
            )
        if not (0.0 < self.bc_lr < 1.0):
            raise ValueError(f"bc_lr must be between 0 and 1, got {self.bc_lr}")
        if self.batch_size % self.n_minibatches:
            raise ValueError(
                f"the batch of {self.batch_size} transitions does not split into {self.n_minibatches} minibatches"
            )
        if any(w < 1 for w in self.hidden + self.g_hidden + self.h_hidden):
            raise ValueError("layer widths must be positive")
        check_hparams(self.hparams)


def with_budget(cfg: TrainConfig, budget: int) -> TrainConfig:
    """The config with as many iterations as `budget` agent-steps need (rounded up, at least 1): the
    one budget -> iterations rule of the job, the tracks job and the experiments."""
    iters = max(1, math.ceil(budget / cfg.agent_steps_per_iteration))
    return dataclasses.replace(cfg, n_iterations=iters)


def check_hparams(hp: HParams) -> None:
    """Range checks on concrete hyperparameters (skips traced / batched values)."""
    import numpy as np

    rules = {
        "lr": (0, 1, False),
        "disc_lr": (0, 1, False),
        "clip_eps": (0, 1, False),
        "gamma": (0, 1, True),
        "lam": (0, 1, True),
        "max_grad_norm": (0, None, False),
    }
    for k in HPARAM_FIELDS:
        v = np.asarray(getattr(hp, k), dtype=float)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"hyperparameter {k} must be finite, got {v}")
        lo, hi, hi_inclusive = rules.get(k, (None, None, True))
        if lo is not None and np.any(v <= lo):
            raise ValueError(f"hyperparameter {k} must be > {lo}, got {v}")
        if hi is not None and (np.any(v > hi) if hi_inclusive else np.any(v >= hi)):
            raise ValueError(f"hyperparameter {k} must be {'<=' if hi_inclusive else '<'} {hi}, got {v}")
        if k in ("ent_coef", "vf_coef", "grad_penalty", "reward_scale", "target_kl") and np.any(v < 0):
            raise ValueError(f"hyperparameter {k} must be >= 0, got {v}")
