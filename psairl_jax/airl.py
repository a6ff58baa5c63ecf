"""AIRL discriminator loss and learned reward (pure functions).

The discriminator has the AIRL form (paper eq. 1)

    D(o, a, o') = exp f(o, a, o') / (exp f(o, a, o') + pi(a|o)),

with f = g(o, a) + gamma * h(o') - h(o) (eq. 2). Its logit is therefore f - log pi,
which is all the code ever needs: nothing here exponentiates f or pi.
Axis names: B batch, D observation features, A action dimension.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax

from psairl_jax.networks import BOUND_TOL

Params = Any


class DiscBatch(NamedTuple):
    """Transitions for the discriminator. obs [B, D], actions [B, A], next_obs [B, D], log_pi [B].

    `log_pi` is log pi(a|o) under the CURRENT policy, computed by the caller; it is treated
    as a constant (no gradient flows into the policy through the discriminator loss).
    """

    obs: jnp.ndarray
    actions: jnp.ndarray
    next_obs: jnp.ndarray
    log_pi: jnp.ndarray


def disc_logit(f: jnp.ndarray, log_pi: jnp.ndarray) -> jnp.ndarray:
    """Logit of D = exp f / (exp f + pi), i.e. log D - log(1 - D) = f - log pi. [B], [B] -> [B].

    Computed as a plain difference, so it is exact and finite for any finite f and log pi.
    """
    chex.assert_equal_shape([f, log_pi])
    return f - log_pi


def airl_reward(f: jnp.ndarray, log_pi: jnp.ndarray) -> jnp.ndarray:
    """Learned reward r = log D - log(1 - D) (Algorithm 1, line 6). [B], [B] -> [B].

    With D = exp f / (exp f + pi): log D = f - log(exp f + pi) and
    log(1 - D) = log pi - log(exp f + pi), so the normaliser cancels and r = f - log pi
    exactly. The -log pi part is an entropy bonus, so PPO needs no extra one by default.
    """
    return disc_logit(f, log_pi)


def disc_loss(
    disc_params: Params,
    disc_apply: Callable[..., jnp.ndarray],
    expert: DiscBatch,
    policy: DiscBatch,
    gamma: float | jnp.ndarray,
    grad_penalty: float | jnp.ndarray,
) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
    """Balanced binary logistic loss: expert transitions labelled 1, policy transitions 0.

    loss = 0.5 * (mean_expert BCE(logit, 1) + mean_policy BCE(logit, 0))
           + grad_penalty * mean_expert ||d logit / d(obs, act)||^2

    Args:
      disc_params: discriminator parameters.
      disc_apply: (params, obs [B, D], act [B, A], next_obs [B, D], gamma) -> f [B].
      expert, policy: DiscBatch each (their B may differ).
      gamma: discount used inside f (may be traced).
      grad_penalty: coefficient >= 0 (may be traced); 0 disables the penalty, which is then not
        computed (its metric is 0).

    Returns:
      (loss scalar, metrics dict).
    """
    for b in (expert, policy):
        chex.assert_rank([b.obs, b.actions, b.next_obs], 2)
        chex.assert_rank(b.log_pi, 1)
        chex.assert_equal_shape([b.obs, b.next_obs])
        chex.assert_type([b.obs, b.actions, b.next_obs, b.log_pi], float)

    def logits_of(obs, act, batch):
        f = disc_apply(disc_params, obs, act, batch.next_obs, gamma)
        return disc_logit(f, jax.lax.stop_gradient(batch.log_pi))

    expert_logits = logits_of(expert.obs, expert.actions, expert)
    policy_logits = logits_of(policy.obs, policy.actions, policy)
    bce = 0.5 * (
        jnp.mean(optax.sigmoid_binary_cross_entropy(expert_logits, jnp.ones_like(expert_logits)))
        + jnp.mean(optax.sigmoid_binary_cross_entropy(policy_logits, jnp.zeros_like(policy_logits)))
    )

    def input_gradient_norm(_):
        # Each sample's logit depends only on its own inputs, so the gradient of the sum gives
        # per-sample input gradients in one backward pass.
        grad_obs, grad_act = jax.grad(lambda o, a: jnp.sum(logits_of(o, a, expert)), argnums=(0, 1))(
            expert.obs, expert.actions
        )
        return jnp.mean(jnp.sum(jnp.square(grad_obs), -1) + jnp.sum(jnp.square(grad_act), -1))

    # Off (the default), the penalty is not computed: its second-order gradient, multiplied by 0, cost
    # a seventh of an iteration. A coefficient known when tracing decides here; a traced one (HParams
    # in the training program) in a cond, which a vmap over grad_penalty turns into a select.
    off = lambda _: jnp.zeros((), bce.dtype)  # noqa: E731
    if isinstance(grad_penalty, int | float):
        penalty = input_gradient_norm(None) if grad_penalty > 0 else off(None)
    else:
        penalty = jax.lax.cond(jnp.asarray(grad_penalty) > 0, input_gradient_norm, off, None)
    loss = bce + grad_penalty * penalty

    metrics = {
        "loss": loss,
        "expert_accuracy": jnp.mean((expert_logits > 0).astype(jnp.float32)),
        "policy_accuracy": jnp.mean((policy_logits < 0).astype(jnp.float32)),
        "expert_logit_mean": jnp.mean(expert_logits),
        "policy_logit_mean": jnp.mean(policy_logits),
        "grad_penalty": penalty,
    }
    return loss, metrics


def mixture_log_pi(log_pi: jnp.ndarray, actions: jnp.ndarray, uniform_frac, on_bound_mass: bool) -> jnp.ndarray:
    """log of m(a|o) = (1 - alpha) pi(a|o) + alpha q(a), q uniform on the box [-1, 1]^A.

    The discriminator's negatives are a mixture when a fraction alpha of them are transitions under
    uniform random actions; D = exp f / (exp f + m) keeps AIRL's optimum f = log pi_E(a|o) (up to a
    state term) over the whole action box, not only where the policy acts. With `on_bound_mass`
    (the censored likelihood, where an action on a bound is scored by a probability mass) q has no
    mass on a bound, so there m = (1 - alpha) pi. alpha = 0 gives log_pi unchanged.
    log_pi [B], actions [B, A], uniform_frac scalar in [0, 1) -> [B].
    """
    a = actions.shape[-1]
    log_q = jnp.full(log_pi.shape, -a * jnp.log(2.0))
    if on_bound_mass:
        on_bound = jnp.any(jnp.abs(actions) >= 1.0 - BOUND_TOL, axis=-1)
        log_q = jnp.where(on_bound, -jnp.inf, log_q)
    alpha = jnp.asarray(uniform_frac, log_pi.dtype)
    mixed = jnp.logaddexp(jnp.log1p(-alpha) + log_pi, jnp.log(alpha) + log_q)
    return jnp.where(alpha > 0, mixed, log_pi)
