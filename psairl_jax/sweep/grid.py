"""What a sweep trains: `--grid` specifications parsed into {field: [values]}, expanded into
configurations (the product, or random samples), and each configuration's TrainConfig, grouped by
what decides the compiled program.

Traced fields (the `HParams` leaves) become the batch axis; static fields (INT_FIELDS, and widths
written `64x64` or `linear`) change shapes or loop counts, so each distinct combination is a group
of its own.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from psairl_jax.config import apply_overrides, default_airl_config, with_budget
from psairl_jax.engine.config import HPARAM_FIELDS, HParams, TrainConfig
from psairl_jax.errors import UsageError

PREFIXES = ("ppo.", "airl.")
# Fields that change shapes or loop counts: one compiled program per distinct combination.
INT_FIELDS = (
    "n_envs",
    "n_steps",
    "n_epochs",
    "n_minibatches",
    "disc_steps",
    "disc_batch",
    "agents",
    "neighbours",
    "bc_warm_start",
    "policy_freeze",
)
ZERO_OK = ("bc_warm_start", "policy_freeze")  # 0 switches the PS-AIRL remedy off
WIDTH_FIELDS = ("hidden", "g_hidden", "h_hidden")
STATIC_FIELDS = INT_FIELDS + WIDTH_FIELDS
ALIASES = {"n_agents": "agents", "n_neighbours": "neighbours"}
DISC_ONLY = (
    "disc_lr",
    "grad_penalty",
    "disc_steps",
    "disc_batch",
    "g_hidden",
    "h_hidden",
    "bc_warm_start",
    "policy_freeze",
)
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


class SweepError(UsageError):
    """Bad sweep input, reported in one sentence with exit status 2 (a `UsageError`, so a ValueError)."""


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
    return " ".join(f"{k}={fmt_value(v)}" for k, v in config.items())


def fmt_value(v) -> str:
    if isinstance(v, tuple):
        return "x".join(str(w) for w in v) if v else "linear"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


# --------------------------------------------------------------------------- configurations


def train_config(scenario: str, algo: str, agents: int, neighbours: int, budget: int | None, config: dict):
    """The TrainConfig of one configuration (static fields set, hparams set, iterations from budget)."""
    agents = config.get("agents", agents)
    neighbours = config.get("neighbours", neighbours)
    base = default_airl_config(scenario, agents, neighbours, budget)
    over = {k: v for k, v in config.items() if k not in ("agents", "neighbours")}
    cfg = apply_overrides(base.with_fields(algo=algo), over)  # PS-PPO: base without its AIRL part
    return with_budget(cfg, run_budget(base) if budget is None else budget)


def run_budget(cfg: TrainConfig) -> int:
    """Agent-steps one run of `cfg` trains for."""
    return cfg.n_iterations * cfg.agent_steps_per_iteration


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
