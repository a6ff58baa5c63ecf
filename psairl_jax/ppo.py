"""PS-PPO pieces: truncation-aware GAE and the clipped PPO loss (pure functions).

Axis names: T time, B batch (minibatch of flattened env x agent x time samples),
D observation features, A action dimension.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp

from psairl_jax.networks import entropy, log_prob

Params = Any


def gae(
    rewards: jnp.ndarray,
    values: jnp.ndarray,
    next_values: jnp.ndarray,
    terminated: jnp.ndarray,
    truncated: jnp.ndarray,
    gamma: float | jnp.ndarray,
    lam: float | jnp.ndarray,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Generalised advantage estimation for ONE sequence; the caller vmaps over envs and agents.

    Index convention: step t is the transition (o_t, a_t, r_t, o_{t+1}).
    `values[t] = V(o_t)` and `next_values[t] = V(o_{t+1})`, where o_{t+1} is the TRUE next
    observation (at a time-limit truncation, the final observation before auto-reset).

        delta_t = r_t + gamma * (1 - terminated_t) * next_values[t] - values[t]
        A_t     = delta_t + gamma * lam * (1 - terminated_t) * (1 - truncated_t) * A_{t+1}
        A_T     = 0 (beyond the last step), returns_t = A_t + values[t]

    Termination zeroes the bootstrap; truncation keeps it (the episode could have gone on)
    but cuts the recursion, because step t+1 belongs to a new episode.

    Args:
      rewards, values, next_values: float [T].
      terminated, truncated: bool [T].
      gamma, lam: scalars, may be traced.

    Returns:
      (advantages [T], returns [T]).
    """
    chex.assert_rank([rewards, values, next_values, terminated, truncated], 1)
    chex.assert_equal_shape([rewards, values, next_values, terminated, truncated])
    chex.assert_type([rewards, values, next_values], float)
    chex.assert_type([terminated, truncated], bool)

    not_term = 1.0 - terminated.astype(rewards.dtype)
    not_trunc = 1.0 - truncated.astype(rewards.dtype)
    deltas = rewards + gamma * not_term * next_values - values
    carry_mask = gamma * lam * not_term * not_trunc

    def step(next_adv, xs):
        delta, mask = xs
        adv = delta + mask * next_adv
        return adv, adv

    _, advantages = jax.lax.scan(step, jnp.zeros((), rewards.dtype), (deltas, carry_mask), reverse=True)
    return advantages, advantages + values


class PPOBatch(NamedTuple):
    """One PPO minibatch. obs [B, D], actions [B, A], log_probs/advantages/returns/values [B].

    `log_probs` and `values` are from the policy and value function that collected the data.
    """

    obs: jnp.ndarray
    actions: jnp.ndarray
    log_probs: jnp.ndarray
    advantages: jnp.ndarray
    returns: jnp.ndarray
    values: jnp.ndarray


def clipped_surrogate(ratio: jnp.ndarray, advantages: jnp.ndarray, clip_eps: float | jnp.ndarray) -> jnp.ndarray:
    """PPO clipped objective per sample (to be maximised). ratio [B], advantages [B] -> [B].

    min(ratio * A, clip(ratio, 1 - eps, 1 + eps) * A).
    """
    chex.assert_rank([ratio, advantages], 1)
    chex.assert_equal_shape([ratio, advantages])
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return jnp.minimum(ratio * advantages, clipped * advantages)


def ppo_loss(
    params: dict[str, Params],
    policy_apply: Callable[[Params, jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]],
    value_apply: Callable[[Params, jnp.ndarray], jnp.ndarray],
    batch: PPOBatch,
    clip_eps: float | jnp.ndarray,
    vf_coef: float | jnp.ndarray,
    ent_coef: float | jnp.ndarray,
    vf_clip: float | jnp.ndarray,
    normalize_advantages: bool = True,
    log_prob_fn: Callable[[jnp.ndarray, jnp.ndarray, jnp.ndarray], jnp.ndarray] = log_prob,
) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
    """Total PPO loss (to be minimised) and metrics for one minibatch.

    loss = -mean(clipped_surrogate) + vf_coef * value_loss - ent_coef * mean(entropy)

    value_loss = 0.5 * mean((V - R)^2); when vf_clip > 0 the PPO2 form
    0.5 * mean(max((V - R)^2, (V_old + clip(V - V_old, -vf_clip, vf_clip) - R)^2)) is used.
    The coefficients may be traced (vf_clip <= 0 disables clipping without a Python branch).
    `normalize_advantages` is static; `log_prob_fn(mean, log_std, actions) -> [B]` scores the stored
    actions (the same function that gave `batch.log_probs`). With AIRL rewards ent_coef is normally 0, since
    r = f - log pi already carries the entropy term.

    Args:
      params: {"policy": ..., "value": ...}.
      policy_apply: (policy_params, obs [B, D]) -> (mean [B, A], log_std [B, A]).
      value_apply: (value_params, obs [B, D]) -> [B].
      batch: PPOBatch with leading axis B.
    """
    chex.assert_rank([batch.obs, batch.actions], 2)
    chex.assert_rank([batch.log_probs, batch.advantages, batch.returns, batch.values], 1)
    chex.assert_type([batch.obs, batch.actions, batch.log_probs, batch.advantages], float)

    mean, log_std = policy_apply(params["policy"], batch.obs)
    new_log_probs = log_prob_fn(mean, log_std, batch.actions)
    log_ratio = new_log_probs - batch.log_probs
    ratio = jnp.exp(log_ratio)

    adv = batch.advantages
    if normalize_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    policy_loss = -jnp.mean(clipped_surrogate(ratio, adv, clip_eps))

    v = value_apply(params["value"], batch.obs)
    sq_unclipped = jnp.square(v - batch.returns)
    v_clipped = batch.values + jnp.clip(v - batch.values, -vf_clip, vf_clip)
    sq_clipped = jnp.maximum(sq_unclipped, jnp.square(v_clipped - batch.returns))
    value_loss = 0.5 * jnp.mean(jnp.where(vf_clip > 0, sq_clipped, sq_unclipped))

    ent = jnp.mean(entropy(log_std))
    loss = policy_loss + vf_coef * value_loss - ent_coef * ent

    metrics = {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": ent,
        # k3 estimator of KL(old || new): unbiased and non-negative (Schulman, "Approximating KL").
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }
    return loss, metrics
