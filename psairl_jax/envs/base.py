"""The swarMDP environment shared by every scenario (section III-A).

A static env object (counts, boundary and search method are Python values) with pure functions
of explicit state and traced parameters, so that `jit`, `vmap` (over envs or over EnvParams) and
`lax.scan` apply directly:

    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

Shapes: obs [N, obs_size], action [N, 2] = (v, omega), reward [N]; terminated and truncated are
scalars (episodes end only at the time limit: truncation). At the time limit the state is reset
automatically and `info["final_obs"]` keeps the last observation of the finished episode.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from psairl_jax.envs import neighbours as nb
from psairl_jax.envs.swarm import (
    WALLS,
    EnvParams,
    EnvState,
    clip_action,
    integrate,
    order_parameter,
    wall_features,
)


@dataclasses.dataclass(frozen=True)
class SwarmEnv:
    """Common machinery; scenarios override `reward`, `expert_action` and `default_params`.

    n_agents N and n_neighbours K are static, so obs_size = 8 K + own features does not depend on N.
    """

    n_agents: int
    n_neighbours: int = 10
    n_substeps: int = 1
    max_steps: int = 300
    boundary: str = WALLS
    neighbour_method: str = nb.DENSE
    grid_cells: int = 1
    cell_capacity: int = 16
    knn_cells: int = 1  # cells per side of the K-nearest grid (neighbour_method "knn")
    name: str = "swarm"

    # --- sizes -------------------------------------------------------------------------------
    @property
    def own_size(self) -> int:
        """Own features: (v / v_max, omega / omega_max), plus three wall features with walls."""
        return 2 + (3 if self.boundary == WALLS else 0)

    @property
    def obs_size(self) -> int:
        return self.n_neighbours * nb.NEIGHBOUR_FEATURES + self.own_size

    @property
    def action_size(self) -> int:
        return 2

    def default_params(self) -> EnvParams:
        raise NotImplementedError

    # --- scenario hooks ----------------------------------------------------------------------
    def reward(self, state: EnvState, action: jax.Array, params: EnvParams) -> jax.Array:
        """Reward [N] for the clipped `action` [N, 2] that led to `state`."""
        raise NotImplementedError

    def expert_action(self, key, state: EnvState, params: EnvParams) -> jax.Array:
        """The scenario's scripted or rule expert, [N, 2]."""
        raise NotImplementedError

    # --- shared pieces -----------------------------------------------------------------------
    def nearest(self, state: EnvState, params: EnvParams):
        """K nearest visible neighbours: (idx [N,K], disp [N,K,2], dist [N,K], valid [N,K], overflow)."""
        return nb.nearest_neighbours(
            state.pos,
            params,
            self.boundary,
            self.neighbour_method,
            self.grid_cells,
            self.cell_capacity,
            self.n_neighbours,
            self.knn_cells,
        )

    def neighbour_sums(self, state: EnvState, values: jax.Array, params: EnvParams):
        """(sums [N, F], overflow []): values [N, F] summed over the agents within R, self included."""
        return nb.neighbour_sums(
            state.pos, values, params, self.boundary, self.neighbour_method, self.grid_cells, self.cell_capacity
        )

    def observe(self, state: EnvState, params: EnvParams) -> jax.Array:
        """Observations [N, obs_size]: K neighbour rows of eq. 14 features, then own features."""
        return self.observe_with_overflow(state, params)[0]

    def observe_with_overflow(self, state: EnvState, params: EnvParams):
        idx, disp, dist, valid, overflow = self.nearest(state, params)
        feats = nb.neighbour_features(state.heading, state.speed, idx, disp, dist, valid, params)
        own = [state.speed / params.v_max, state.omega / params.omega_max]
        own = jnp.stack(own, axis=-1)
        if self.boundary == WALLS:
            own = jnp.concatenate([own, wall_features(state.pos, state.heading, params.world_size)], -1)
        obs = jnp.concatenate([feats.reshape(self.n_agents, -1), own], axis=-1)
        return obs, overflow

    def init_state(self, key, params: EnvParams) -> EnvState:
        k_pos, k_head = jax.random.split(key)
        n = self.n_agents
        pos = jax.random.uniform(
            k_pos, (n, 2), minval=params.init_margin, maxval=params.world_size - params.init_margin
        )
        heading = jax.random.uniform(k_head, (n,), minval=-jnp.pi, maxval=jnp.pi)
        speed = jnp.full((n,), params.init_speed, jnp.float32)
        return EnvState(pos, heading, speed, jnp.zeros((n,), jnp.float32), jnp.zeros((), jnp.int32))

    def reset(self, key, params: EnvParams):
        """Returns (obs [N, D], state)."""
        state = self.init_state(key, params)
        return self.observe(state, params), state

    def random_action(self, key, params: EnvParams) -> jax.Array:
        """Uniform actions over the action box, [N, 2]."""
        u = jax.random.uniform(key, (self.n_agents, 2))
        return jnp.stack([u[:, 0] * params.v_max, (2.0 * u[:, 1] - 1.0) * params.omega_max], -1)

    def dynamics(self, state: EnvState, action: jax.Array, params: EnvParams) -> EnvState:
        """Kinematics only (no observation): the clipped action moves every agent one step."""
        a = clip_action(action, params)
        pos, heading = integrate(state.pos, state.heading, a, params, self.n_substeps, self.boundary)
        return EnvState(pos, heading, a[:, 0], a[:, 1], state.t + 1)

    def step_env(self, key, state: EnvState, action: jax.Array, params: EnvParams):
        """One step without auto-reset: (obs [N,D], state, reward [N], info)."""
        del key  # transitions are deterministic given the action; kept for a uniform signature
        new = self.dynamics(state, action, params)
        a = jnp.stack([new.speed, new.omega], axis=-1)
        obs, overflow = self.observe_with_overflow(new, params)
        reward = self.reward(new, a, params)
        info = {"order": order_parameter(new.heading), "overflow": overflow}
        return obs, new, reward, info

    def step(self, key, state: EnvState, action: jax.Array, params: EnvParams):
        """One step with auto-reset at the time limit.

        Returns (obs [N,D], state, reward [N], terminated [], truncated [], info) where
        info = {"order": [] eq. 13 of the stepped state, "overflow": [] bool, "final_obs": [N,D]}.
        """
        k_step, k_reset = jax.random.split(key)
        obs, new, reward, info = self.step_env(k_step, state, action, params)
        truncated = new.t >= self.max_steps
        reset_obs, reset_state = self.reset(k_reset, params)
        out_state = jax.tree.map(lambda r, s: jnp.where(truncated, r, s), reset_state, new)
        out_obs = jnp.where(truncated, reset_obs, obs)
        info = dict(info, final_obs=obs)
        return out_obs, out_state, reward, jnp.zeros((), bool), truncated, info
