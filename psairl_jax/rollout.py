"""Scan-based episodes shared by evaluation and demonstration collection, and the action mapping.

Policies act in normalised units u in roughly [-1, 1]^2; the environment sees
    v = v_max (u_0 + 1) / 2,   omega = omega_max u_1
and clips. Expert actions map back with `from_env_action`, so the learners, the discriminator
and behavioural cloning all work in the same normalised space.

Axes: E envs, T time, N agents, D observation features.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from psairl_jax.envs.swarm import EnvParams


def to_env_action(u: jax.Array, params: EnvParams) -> jax.Array:
    """Normalised action [..., 2] -> physical (v, omega) [..., 2] (not yet clipped)."""
    return jnp.stack([params.v_max * 0.5 * (u[..., 0] + 1.0), params.omega_max * u[..., 1]], axis=-1)


def from_env_action(a: jax.Array, params: EnvParams) -> jax.Array:
    """Physical (v, omega) [..., 2] -> normalised action [..., 2]."""
    return jnp.stack([2.0 * a[..., 0] / params.v_max - 1.0, a[..., 1] / params.omega_max], axis=-1)


class Episodes(NamedTuple):
    """Recorded full episodes, axes [E, T, N, ...] (truncated [E, T])."""

    obs: jax.Array
    actions: jax.Array  # executed (clipped) physical actions
    next_obs: jax.Array
    states: jax.Array  # (x, y, phi, v) before the step
    truncated: jax.Array
    reward: jax.Array  # [E, T, N]
    order: jax.Array  # [E, T]


# act(key, obs [N, D], state) -> physical action [N, 2]
ActFn = Callable[[jax.Array, jax.Array, object], jax.Array]


def run_episodes(env, params: EnvParams, act: ActFn, key, n_episodes: int) -> Episodes:
    """Run `n_episodes` independent full episodes (T = env.max_steps) in parallel.

    Pure and jittable; no auto-reset inside an episode, truncation is flagged at its last step.
    """

    def one(k):
        k_reset, k_run = jax.random.split(k)
        obs, state = env.reset(k_reset, params)

        def body(carry, k_t):
            obs, state = carry
            k_act, k_step = jax.random.split(k_t)
            a = act(k_act, obs, state)
            next_obs, new_state, reward, info = env.step_env(k_step, state, a, params)
            executed = jnp.stack([new_state.speed, new_state.omega], -1)
            s = jnp.concatenate([state.pos, state.heading[:, None], state.speed[:, None]], -1)
            out = (obs, executed, next_obs, s, reward, info["order"])
            return (next_obs, new_state), out

        _, (o, a, no, s, r, order) = jax.lax.scan(body, (obs, state), jax.random.split(k_run, env.max_steps))
        trunc = jnp.arange(env.max_steps) == env.max_steps - 1
        return Episodes(o, a, no, s, trunc, r, order)

    return jax.vmap(one)(jax.random.split(key, n_episodes))


def episode_scores(env_name: str, ep: Episodes) -> jax.Array:
    """Scenario score per episode [E]: rendezvous true return (per agent; all agents share it),
    Vicsek sum over the episode of the order parameter (eq. 13)."""
    if env_name == "vicsek":
        return jnp.sum(ep.order, axis=1)
    return jnp.sum(jnp.mean(ep.reward, axis=-1), axis=1)


def score_episodes(env, params: EnvParams, act: ActFn, key, n_episodes: int) -> jax.Array:
    """Scores [E] of `n_episodes` episodes without keeping the trajectories (less memory)."""

    def one(k):
        k_reset, k_run = jax.random.split(k)
        obs, state = env.reset(k_reset, params)

        def body(carry, k_t):
            obs, state = carry
            k_act, k_step = jax.random.split(k_t)
            a = act(k_act, obs, state)
            next_obs, new_state, reward, info = env.step_env(k_step, state, a, params)
            score = info["order"] if env.name == "vicsek" else jnp.mean(reward)
            return (next_obs, new_state), score

        _, s = jax.lax.scan(body, (obs, state), jax.random.split(k_run, env.max_steps))
        return jnp.sum(s)

    return jax.vmap(one)(jax.random.split(key, n_episodes))
