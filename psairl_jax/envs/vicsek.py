"""The Vicsek model (section V-C, eqs. 12-13) on a torus, driven through unicycle actions.

The rule expert, written as an action for every agent from the same snapshot:
    v = v_max (0.03),
    omega = wrap(atan2(sum_j sin theta_j, sum_j cos theta_j) + xi - theta_i) / dt,
over the neighbours j within the interaction radius including i itself, xi ~ U[-eta/2, eta/2].
With dt = 1, one sub-step and omega_max = pi this is exactly eq. 12: the heading becomes the
neighbourhood's mean heading plus noise, then the agent moves v along it.

There is no true reward; `reward` returns the order parameter (eq. 13) to every agent so that
PPO sanity checks have something to climb. The episode score is the sum of eq. 13 over 300 steps.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from psairl_jax.envs.base import SwarmEnv
from psairl_jax.envs.swarm import TORUS, EnvParams, EnvState, order_parameter, wrap_angle


@dataclasses.dataclass(frozen=True)
class Vicsek(SwarmEnv):
    name: str = "vicsek"
    n_substeps: int = 1
    boundary: str = TORUS

    def default_params(self) -> EnvParams:
        return EnvParams(
            world_size=1.0,
            radius=0.3,
            v_max=0.03,
            omega_max=jnp.pi,
            dt=1.0,
            noise=0.3,
            action_cost=0.0,
            init_margin=0.0,
            init_speed=0.03,
        )

    def reward(self, state: EnvState, action: jax.Array, params: EnvParams) -> jax.Array:
        return jnp.full((self.n_agents,), order_parameter(state.heading))

    def mean_neighbour_heading(self, state: EnvState, params: EnvParams) -> jax.Array:
        """[N] mean heading over the agents within the radius, self included (eq. 12)."""
        unit = jnp.stack([jnp.cos(state.heading), jnp.sin(state.heading)], axis=-1)
        sums, _ = self.neighbour_sums(state, unit, params)
        return jnp.arctan2(sums[:, 1], sums[:, 0])

    def expert_action(self, key, state: EnvState, params: EnvParams) -> jax.Array:
        mean = self.mean_neighbour_heading(state, params)
        xi = jax.random.uniform(key, (self.n_agents,), minval=-0.5, maxval=0.5) * params.noise
        w = wrap_angle(mean + xi - state.heading) / params.dt
        v = jnp.full((self.n_agents,), params.v_max)
        return jnp.stack([v, w], axis=-1)
