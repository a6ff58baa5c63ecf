"""Rendezvous (section V-B): agents in a walled square are rewarded for gathering.

True reward (eq. 11, normalised): with `reward_split="team"` (the default) every agent receives
the same
    r = - mean_{i<j} min(d_ij, R) / R  -  c * mean_{i,k} a_ik^2
with a = (v / v_max, omega / omega_max) the clipped action normalised to [0, 1] x [-1, 1]
and c = `action_cost` (0.001). With `reward_split="agent"` agent i receives its own share,
    r_i = - mean_{j != i} min(d_ij, R) / R  -  c * mean_k a_ik^2,
whose mean over the agents is exactly the team reward: the same objective and the same episode
score, but each agent's reward moves with its own actions (credit assignment; the PS-PPO expert
trains on it).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from psairl_jax.envs.base import SwarmEnv
from psairl_jax.envs.swarm import WALLS, EnvParams, EnvState, materialise, min_image, wrap_angle

PAIR_BLOCK = 1024  # rows per block when summing all pairs of a large swarm


REWARD_SPLITS = ("team", "agent")


def mean_pair_distance(pos: jax.Array, radius, world_size, boundary: str) -> jax.Array:
    """Mean over pairs i<j of min(d_ij, R) / R, for pos [N, 2]; blocked for large N to bound memory."""
    return jnp.mean(pair_distance_shares(pos, radius, world_size, boundary))


def pair_distance_shares(pos: jax.Array, radius, world_size, boundary: str) -> jax.Array:
    """Agent i's mean over j != i of min(d_ij, R) / R, [N] for pos [N, 2]; their mean is the mean
    over pairs (every unordered pair is counted twice). Blocked for large N to bound memory."""
    n = pos.shape[0]
    pos = materialise(pos)
    x, y = pos[:, 0], pos[:, 1]

    def row_sums(rows):  # rows [B, 2] -> [B]
        dx = min_image(x[None, :] - rows[:, :1], world_size, boundary)
        dy = min_image(y[None, :] - rows[:, 1:], world_size, boundary)
        return jnp.sum(jnp.minimum(jnp.sqrt(dx * dx + dy * dy), radius), axis=-1)

    if n <= PAIR_BLOCK:
        sums = row_sums(pos)
    else:
        blocks = -(-n // PAIR_BLOCK)
        padded = jnp.pad(pos, ((0, blocks * PAIR_BLOCK - n), (0, 0)))
        sums = jax.lax.map(row_sums, padded.reshape(blocks, PAIR_BLOCK, 2)).reshape(-1)[:n]
    # the diagonal contributes 0 (d_ii = 0)
    return sums / (n - 1) / radius


@dataclasses.dataclass(frozen=True)
class Rendezvous(SwarmEnv):
    name: str = "rendezvous"
    n_substeps: int = 10
    boundary: str = WALLS
    reward_split: str = "team"  # one of REWARD_SPLITS

    def default_params(self) -> EnvParams:
        return EnvParams(
            world_size=100.0,
            radius=70.0,
            v_max=10.0,
            omega_max=jnp.pi,
            dt=0.1,
            noise=0.0,
            action_cost=0.001,
            init_margin=5.0,
            init_speed=0.0,
        )

    def reward(self, state: EnvState, action: jax.Array, params: EnvParams) -> jax.Array:
        a = jnp.stack([action[:, 0] / params.v_max, action[:, 1] / params.omega_max], -1)
        if self.reward_split == "agent":
            shares = pair_distance_shares(state.pos, params.radius, params.world_size, self.boundary)
            return -shares - params.action_cost * jnp.mean(a**2, axis=-1)
        dist_term = mean_pair_distance(state.pos, params.radius, params.world_size, self.boundary)
        r = -dist_term - params.action_cost * jnp.mean(a**2)
        return jnp.full((self.n_agents,), r)

    def expert_action(self, key, state: EnvState, params: EnvParams) -> jax.Array:
        """Scripted centroid controller: steer toward the centroid of the visible neighbours.

        Turns at most omega_max toward it and slows down when facing away or arriving; with no
        neighbour in sight it keeps straight on at full speed.
        """
        del key
        _, disp, _, valid, _ = self.nearest(state, params)
        count = jnp.sum(valid, axis=-1)
        centroid = jnp.sum(jnp.where(valid[..., None], disp, 0.0), axis=1) / jnp.maximum(count, 1)[:, None]
        err = wrap_angle(jnp.arctan2(centroid[:, 1], centroid[:, 0]) - state.heading)
        dist = jnp.linalg.norm(centroid, axis=-1)
        seen = count > 0
        w = jnp.where(seen, jnp.clip(err / params.dt, -params.omega_max, params.omega_max), 0.0)
        arrive = jnp.clip(dist / (params.v_max * params.dt), 0.0, 1.0)
        v = jnp.where(seen, params.v_max * arrive * jnp.maximum(jnp.cos(err), 0.0), params.v_max)
        return jnp.stack([v, w], axis=-1)
