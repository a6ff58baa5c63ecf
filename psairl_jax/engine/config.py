"""The static and traced settings of one training: `TrainConfig` (what every run shares: scenario,
swarm, rollout shape, loop counts), its `PPOConfig` (policy, value and PPO update) and, for PS-AIRL
only, its `AIRLConfig` (discriminator, BC warm start, policy freeze); and `HParams` (what a sweep may
vary without recompiling), with their range checks.

Stored files (results.json "config" blocks, checkpoint metadata, expert-cache and cell digests)
keep the flat form of `TrainConfig.to_dict`, one key per field with `algo` beside them: other tools
read it and digests hash it, so the split is the code's structure only. `from_dict` reads both the
flat and the nested form; `from_flat` / `with_fields` build by flat field name (sweep axes, --set).
"""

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
class PPOConfig:
    """The policy, the value function and their PPO update (both algorithms)."""

    n_epochs: int = 4
    n_minibatches: int = 4
    hidden: tuple = (64, 64)  # policy and value MLP widths
    init_log_std: float = -0.5
    normalize_obs: bool = True
    anneal_lr: bool = False  # policy/value lr decays linearly to 0 over the n_iterations

    def validate(self) -> None:
        """Raise ValueError (one sentence) for a setting out of range."""
        for k in ("n_epochs", "n_minibatches"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k} must be at least 1, got {getattr(self, k)}")


@dataclasses.dataclass(frozen=True)
class AIRLConfig:
    """What only PS-AIRL reads: the discriminator f = g + gamma h(o') - h(o), its update, and the
    remedies around the policy's start (BC warm start, freeze, warm-up)."""

    disc_steps: int = 4
    disc_batch: int = 2048
    g_hidden: tuple = ()
    g_state_only: bool = False  # g(o) instead of g(o, a) (networks.Discriminator.state_only)
    h_hidden: tuple = (64, 64)
    normalize_reward: bool = True
    # Adam steps of behavioural cloning on the expert transitions that initialise the policy (and
    # the observation statistics, from the expert's observations) in `init`; 0 = none
    bc_warm_start: int = 0
    bc_batch: int = 1024
    bc_lr: float = 1e-3
    # first iterations in which the policy is frozen while the discriminator and the value function
    # train on its rollouts (so the reward and the advantages mean something first)
    policy_freeze: int = 0
    # after the freeze, the policy's step size ramps linearly to full over this many iterations
    # (engine.optim.policy_step); 0 = full steps at once
    policy_warmup: int = 0
    # the policy's Adam moments follow its PPO gradients during the freeze (only its steps are
    # withheld). Policy and value share one Adam, whose step count runs on through the freeze; with
    # False the policy's gradients are zeroed there, its second moment stays near 0 and the first
    # unfrozen steps come out 1.2-2.6x a fresh Adam's (experiments/README.md, section 1b)
    adam_through_freeze: bool = False
    # fraction of the discriminator's negatives that are counterfactual transitions under uniform
    # random actions from the rollout's states (one extra env step per rollout step), so the learned
    # reward is trained over the whole action box (airl.mixture_log_pi); 0 = the paper's form
    disc_uniform_frac: float = 0.0

    def validate(self) -> None:
        """Raise ValueError (one sentence) for a setting out of range."""
        for k in ("disc_steps", "disc_batch", "bc_batch"):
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
        if not (0.0 < self.bc_lr < 1.0):
            raise ValueError(f"bc_lr must be between 0 and 1, got {self.bc_lr}")
        if any(w < 1 for w in self.g_hidden + self.h_hidden):
            raise ValueError("layer widths must be positive")


PPO_FIELDS = tuple(f.name for f in dataclasses.fields(PPOConfig))
AIRL_FIELDS = tuple(f.name for f in dataclasses.fields(AIRLConfig))
COMMON_FIELDS = (
    "scenario",
    "n_agents",
    "n_neighbours",
    "env_overrides",
    "n_envs",
    "n_steps",
    "n_iterations",
    "action_likelihood",
)
# The stored flat form's keys in their order (TrainConfig.to_dict; "hparams" comes last). The
# order is the one of the flat dataclass this split replaced, so results.json files read the same.
FLAT_FIELDS = (
    "scenario",
    "n_agents",
    "n_neighbours",
    "env_overrides",
    "algo",
    "n_envs",
    "n_steps",
    "n_iterations",
    "n_epochs",
    "n_minibatches",
    "hidden",
    "init_log_std",
    "normalize_obs",
    "disc_steps",
    "disc_batch",
    "g_hidden",
    "g_state_only",
    "h_hidden",
    "normalize_reward",
    "anneal_lr",
    "action_likelihood",
    "bc_warm_start",
    "bc_batch",
    "bc_lr",
    "policy_freeze",
    "policy_warmup",
    "adam_through_freeze",
    "disc_uniform_frac",
)
WIDTH_FIELDS = ("hidden", "g_hidden", "h_hidden")


def _widths(v) -> tuple:
    return tuple(int(x) for x in v)


def _check_part(where: str, part, names: tuple) -> None:
    """A nested config's part holds only its own fields (a misplaced one is an error, not moved)."""
    if not isinstance(part, dict):
        raise ValueError(f"the {where} of a nested training config must be an object, got {part!r}")
    wrong = sorted(set(part) - set(names))
    if wrong:
        raise ValueError(
            f"the {where} of a nested training config has no field(s) {', '.join(wrong)}; "
            f"its fields are {', '.join(names)}"
        )


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static training configuration. Batch per iteration: n_steps x n_envs x n_agents transitions.

    `airl` is None for PS-PPO and an AIRLConfig for PS-AIRL; `algo` ("ppo" | "airl") follows from it.
    """

    scenario: str = "rendezvous"
    n_agents: int = 10
    n_neighbours: int = 10
    env_overrides: tuple = ()  # ((name, value), ...) passed to envs.make
    n_envs: int = 8
    n_steps: int = 128
    n_iterations: int = 100
    # how the policy, the discriminator and BC score an action (networks.ACTION_LIKELIHOODS)
    action_likelihood: str = "gaussian"
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    airl: AIRLConfig | None = None
    hparams: HParams = dataclasses.field(default_factory=HParams)

    @property
    def algo(self) -> str:
        return "ppo" if self.airl is None else "airl"

    @property
    def batch_size(self) -> int:
        return self.n_steps * self.n_envs * self.n_agents

    @property
    def agent_steps_per_iteration(self) -> int:
        return self.batch_size

    # --- flat names -----------------------------------------------------------------------------
    @classmethod
    def from_flat(cls, **fields) -> TrainConfig:
        """A config from flat field names (those of `to_dict`, `algo` included, plus `hparams`): each
        routed to its part. `algo` defaults to "ppo", under which a PS-AIRL field is an error."""
        return cls().with_fields(**fields)

    def with_fields(self, **fields) -> TrainConfig:
        """This config with fields replaced by flat name, each routed to its part.

        `algo="airl"` adds an AIRLConfig of defaults to a PS-PPO config, `algo="ppo"` drops it; a
        PS-AIRL field (AIRL_FIELDS) is refused on a PS-PPO config, as is a name no part has."""
        fields = dict(fields)
        algo = fields.pop("algo", self.algo)
        if algo not in TRAIN_ALGOS:
            raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(TRAIN_ALGOS)}")
        unknown = sorted(set(fields) - set(FLAT_FIELDS) - {"hparams"})
        if unknown:
            raise ValueError(f"unknown training setting(s) {', '.join(unknown)}")
        airl_given = [k for k in fields if k in AIRL_FIELDS]
        if algo == "ppo" and airl_given:
            raise ValueError(f"PS-AIRL setting(s) {', '.join(airl_given)} given to a PS-PPO config (algo 'ppo')")
        for k in WIDTH_FIELDS:
            if k in fields:
                fields[k] = _widths(fields[k])
        if isinstance(fields.get("env_overrides"), dict):
            fields["env_overrides"] = tuple(sorted(fields["env_overrides"].items()))
        common = {k: v for k, v in fields.items() if k in COMMON_FIELDS or k == "hparams"}
        ppo = dataclasses.replace(self.ppo, **{k: v for k, v in fields.items() if k in PPO_FIELDS})
        airl = None
        if algo == "airl":
            airl = dataclasses.replace(self.airl or AIRLConfig(), **{k: fields[k] for k in airl_given})
        return dataclasses.replace(self, ppo=ppo, airl=airl, **common)

    # --- the stored form ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The flat JSON form, as stored since before the split: every field of the three parts at
        top level (a PS-PPO config carries AIRLConfig's defaults), `algo`, then `hparams`."""
        parts = {**dataclasses.asdict(self.ppo), **dataclasses.asdict(self.airl or AIRLConfig())}
        values = {**{k: getattr(self, k) for k in COMMON_FIELDS}, **parts, "algo": self.algo}
        d = {k: values[k] for k in FLAT_FIELDS}
        d["env_overrides"] = dict(self.env_overrides)
        for k in WIDTH_FIELDS:
            d[k] = list(d[k])
        d["hparams"] = {k: float(getattr(self.hparams, k)) for k in HPARAM_FIELDS}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """A config from a stored dict: the flat form of `to_dict` (every results.json "config"
        block, checkpoint metadata and sweep config written so far; fields added since take their
        defaults) or the nested form {common fields, "ppo": {...}, "airl": {...} | None}.

        A flat PS-PPO dict's PS-AIRL fields are dropped: PS-PPO never read them."""
        d = dict(d)
        hp = HParams(**{k: float(v) for k, v in d.pop("hparams", {}).items()})
        if "env_overrides" in d:
            d["env_overrides"] = tuple(sorted(dict(d["env_overrides"]).items()))
        if "ppo" in d or "airl" in d:
            ppo, airl = d.pop("ppo", {}), d.pop("airl", None)
            _check_part("top level", d, COMMON_FIELDS)
            _check_part("ppo part", ppo, PPO_FIELDS)
            if airl is not None:
                _check_part("airl part", airl, AIRL_FIELDS)
            flat = {**d, **ppo, **(airl or {}), "algo": "ppo" if airl is None else "airl"}
        else:
            flat = d
            if flat.get("algo", "ppo") == "ppo":
                flat = {k: v for k, v in flat.items() if k not in AIRL_FIELDS}
        return cls(hparams=hp).with_fields(**flat)

    def validate(self) -> None:
        """Raise ValueError (one sentence) for a setting out of range."""
        if not isinstance(self.ppo, PPOConfig):
            raise ValueError(f"the ppo part must be a PPOConfig, got {type(self.ppo).__name__}")
        if self.airl is not None and not isinstance(self.airl, AIRLConfig):
            raise ValueError(f"the airl part must be an AIRLConfig or None, got {type(self.airl).__name__}")
        for k in ("n_envs", "n_steps", "n_iterations"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k} must be at least 1, got {getattr(self, k)}")
        self.ppo.validate()
        if self.airl is not None:
            self.airl.validate()
        if self.action_likelihood not in networks.ACTION_LIKELIHOODS:
            raise ValueError(
                f"action_likelihood must be one of {', '.join(networks.ACTION_LIKELIHOODS)}, "
                f"got {self.action_likelihood!r}"
            )
        if self.batch_size % self.ppo.n_minibatches:
            raise ValueError(
                f"the batch of {self.batch_size} transitions does not split into {self.ppo.n_minibatches} minibatches"
            )
        if any(w < 1 for w in self.ppo.hidden):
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
