"""Scores of any policy (expert, PS-AIRL, BC, random) and learned-reward maps (Figures 3 and 5).

Scores: rendezvous, the true episode return per agent; Vicsek, the sum over the 300 steps of the
order parameter (eq. 13). Normalised score: random 0, expert 1.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.rollout import ActFn, from_env_action, score_episodes

METRICS = {"rendezvous": "episode_return", "vicsek": "episode_order_parameter"}


def evaluate(env, params, act: ActFn, key, n_seeds: int = 5, n_episodes: int = 10) -> dict:
    """Mean and std over n_seeds x n_episodes episodes: {"mean", "std", "seed_means"}."""
    keys = jax.random.split(key, n_seeds)
    scores = jax.jit(jax.vmap(lambda k: score_episodes(env, params, act, k, n_episodes)))(keys)
    scores = np.asarray(scores, dtype=np.float64)  # [seeds, episodes]
    return {
        "mean": float(scores.mean()),
        "std": float(scores.std()),
        "seed_means": [float(x) for x in scores.mean(axis=1)],
    }


def normalised(score: float, random: float, expert: float) -> float:
    """(score - random) / (expert - random); nan when expert and random coincide."""
    gap = expert - random
    return float((score - random) / gap) if abs(gap) > 1e-12 else float("nan")


def random_act(env, params) -> ActFn:
    def act(key, obs, state):
        del obs, state
        return env.random_action(key, params)

    return act


def expert_act(env, params) -> ActFn:
    """The scenario's scripted (rendezvous) or rule (Vicsek) expert as an ActFn."""

    def act(key, obs, state):
        del obs
        return env.expert_action(key, state, params)

    return act


def reward_map(env, params, state, focal: int, reward_fn, others_act, key, n_grid: int = 41):
    """Learned reward over a grid of focal-agent actions, others acting by `others_act`.

    reward_fn(obs [B, D], u [B, 2], next_obs [B, D]) -> [B] receives normalised actions.
    state: one EnvState. Returns (v_grid [A], w_grid [B], values [B, A]) in physical units.
    """
    v_grid = jnp.linspace(0.0, params.v_max, n_grid)
    w_grid = jnp.linspace(-params.omega_max, params.omega_max, n_grid)
    obs = env.observe(state, params)
    base = others_act(key, obs, state)

    def value(v, w):
        a = base.at[focal].set(jnp.stack([v, w]))
        next_obs, _, _, _ = env.step_env(key, state, a, params)
        u = from_env_action(a[focal], params)
        return reward_fn(obs[focal][None], u[None], next_obs[focal][None])[0]

    vals = jax.jit(jax.vmap(jax.vmap(value, (0, None)), (None, 0)))(v_grid, w_grid)
    return np.asarray(v_grid), np.asarray(w_grid), np.asarray(vals)
