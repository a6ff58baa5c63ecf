"""Swarm scenarios as pure JAX environments: `make(name, **overrides) -> (env, params)`.

Overrides are either static fields of the env (n_agents, n_neighbours, max_steps, n_substeps,
neighbour_method, cell_capacity; rendezvous also reward_split, "team" or "agent") or traced
physical parameters (any EnvParams field).
neighbour_method is "auto" (dense up to 256 agents; above, the K-nearest grid when R is wide for
the density or the world is narrower than 3 R, else the cell list), "dense", "grid" or "knn"
(exactly the dense search's answer at a cost independent of R; see envs/neighbours.py);
cell_capacity bounds the agents in one run of three cells of the cell list (default N: never
truncated; a smaller bound that is exceeded sets info["overflow"]).
"""

from __future__ import annotations

import dataclasses
import math

from psairl_jax.envs import neighbours as nb
from psairl_jax.envs.base import SwarmEnv
from psairl_jax.envs.rendezvous import REWARD_SPLITS, Rendezvous
from psairl_jax.envs.swarm import EnvParams, EnvState, order_parameter
from psairl_jax.envs.vicsek import Vicsek

SCENARIOS = {"rendezvous": Rendezvous, "vicsek": Vicsek}
DEFAULT_AGENTS = {"rendezvous": 10, "vicsek": 10}
STATIC_FIELDS = ("n_agents", "n_neighbours", "max_steps", "n_substeps", "neighbour_method", "cell_capacity")
# static settings that only some scenarios have, and the values they take
SCENARIO_FIELDS = {"rendezvous": {"reward_split": REWARD_SPLITS}}
PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(EnvParams))

__all__ = ["SCENARIOS", "EnvParams", "EnvState", "SwarmEnv", "make", "order_parameter", "param_dict"]

_POSITIVE = ("world_size", "radius", "v_max", "omega_max", "dt")
_NON_NEGATIVE = ("noise", "action_cost", "init_margin", "init_speed")


def _check(name: str, static: dict, params: dict) -> None:
    """Raise ValueError (one sentence) for a value outside its range."""
    if static["n_agents"] < 2:
        raise ValueError(f"n_agents must be at least 2, got {static['n_agents']}")
    if static["n_neighbours"] < 1:
        raise ValueError(f"n_neighbours must be at least 1, got {static['n_neighbours']}")
    for k in ("max_steps", "n_substeps", "cell_capacity"):
        if static[k] < 1:
            raise ValueError(f"{k} must be at least 1, got {static[k]}")
    for k in _POSITIVE:
        if not (math.isfinite(params[k]) and params[k] > 0):
            raise ValueError(f"{k} must be a finite number > 0, got {params[k]}")
    for k in _NON_NEGATIVE:
        if not (math.isfinite(params[k]) and params[k] >= 0):
            raise ValueError(f"{k} must be a finite number >= 0, got {params[k]}")
    if 2 * params["init_margin"] >= params["world_size"]:
        raise ValueError("init_margin must be less than half the world size")


def _default_capacity(n_agents: int, cells: int) -> int:
    """Default bound on the agents in a run of three cells: N, so the cell list never truncates.

    The work of the cell-list search follows the real occupancy, not this bound (see neighbours.py).
    """
    del cells
    return n_agents


def make(name: str, **overrides) -> tuple[SwarmEnv, EnvParams]:
    """Build a scenario with its default parameters and the given overrides.

    Example: `env, params = make("vicsek", n_agents=20, noise=0.5)`.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    own = SCENARIO_FIELDS.get(name, {})
    for k, choices in own.items():
        if k in overrides and overrides[k] not in choices:
            raise ValueError(f"{k} must be one of {', '.join(choices)}, got {overrides[k]!r}")
    unknown = sorted(set(overrides) - set(STATIC_FIELDS) - set(PARAM_FIELDS) - set(own))
    if unknown:
        valid = ", ".join(STATIC_FIELDS + PARAM_FIELDS)
        raise ValueError(f"unknown environment setting(s) {', '.join(unknown)}; valid ones are {valid}")
    cls = SCENARIOS[name]
    proto = cls(n_agents=DEFAULT_AGENTS[name])
    params = {k: float(v) for k, v in param_dict(proto.default_params()).items()}
    params.update({k: float(v) for k, v in overrides.items() if k in PARAM_FIELDS})
    static = {f: getattr(proto, f) for f in STATIC_FIELDS}
    static.update({k: v for k, v in overrides.items() if k in STATIC_FIELDS})
    for k in STATIC_FIELDS:
        if k != "neighbour_method":
            static[k] = int(static[k])
    _check(name, static, params)
    cells = nb.grid_side(params["world_size"], params["radius"])
    geometry = (params["world_size"], params["radius"], static["n_agents"], static["n_neighbours"])
    static["neighbour_method"] = nb.choose_method(
        overrides.get("neighbour_method", nb.AUTO), static["n_agents"], cells, nb.knn_preferred(*geometry)
    )
    if "cell_capacity" not in overrides:
        static["cell_capacity"] = _default_capacity(static["n_agents"], cells)
    env = cls(
        grid_cells=cells,
        knn_cells=nb.knn_grid_side(*geometry),
        **static,
        **{k: overrides[k] for k in own if k in overrides},
    )
    return env, EnvParams(**params)


def param_dict(params: EnvParams) -> dict:
    """EnvParams as a plain dict of Python floats (for JSON metadata)."""
    return {f.name: float(getattr(params, f.name)) for f in dataclasses.fields(EnvParams)}
