"""Behavioural cloning: maximum likelihood of expert actions under the Gaussian PolicyNet.

The likelihood is the one the policy is trained with (`networks.action_log_prob`): under
"censored" an expert action on a bound of the box [-1, 1]^A is scored by its probability mass, so
the likelihood stays bounded where a Gaussian density on a constant action would not.

Axis names: M demonstration samples, B minibatch, D observation features, A action dimension.
"""

from collections.abc import Callable, Sequence
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax

from psairl_jax.networks import PolicyNet, action_log_prob

Params = Any


def bc_loss(
    policy_params: Params,
    policy_apply: Callable[[Params, jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]],
    obs: jnp.ndarray,
    actions: jnp.ndarray,
    likelihood: str = "gaussian",
) -> jnp.ndarray:
    """Negative mean log-likelihood of `actions` [B, A] given `obs` [B, D]. Returns a scalar."""
    chex.assert_rank([obs, actions], 2)
    chex.assert_type([obs, actions], float)
    chex.assert_equal_shape_prefix([obs, actions], 1)
    mean, log_std = policy_apply(policy_params, obs)
    return -jnp.mean(action_log_prob(mean, log_std, actions, likelihood))


def train_bc(
    key: jax.Array,
    obs: jnp.ndarray,
    actions: jnp.ndarray,
    *,
    hidden: Sequence[int] = (64, 64),
    lr: float = 1e-3,
    batch_size: int = 256,
    max_epochs: int = 200,
    patience: int = 10,
    val_fraction: float = 0.1,
    init_log_std: float = -0.5,
    likelihood: str = "gaussian",
    episode_ids: np.ndarray | None = None,
) -> tuple[Params, dict[str, Any]]:
    """Fit a PolicyNet to demonstrations by minibatch Adam, with early stopping on a held-out split.

    Args:
      key: typed PRNG key (jax.random.key).
      obs: [M, D] demonstration observations.
      actions: [M, A] demonstration actions.
      hidden, init_log_std: PolicyNet architecture and initial log std.
      likelihood: how actions are scored (`networks.ACTION_LIKELIHOODS`); "censored" clips them
        into [-1, 1] first.
      episode_ids: [M] int, the episode each sample comes from; when given, the validation split
        holds whole episodes (transitions of one episode are near-copies of each other, so a
        random split would let early stopping see its training data).
      lr, batch_size, max_epochs, patience, val_fraction: optimisation settings. The batch
        size is capped at the training-split size; each epoch drops the remainder of a
        fresh shuffle. Training stops after `patience` epochs without a new best
        validation loss.

    Returns:
      (params of the epoch with the best validation loss, info) where info has
      best_val_loss (float), epochs_run (int), train_losses and val_losses (lists of float).
    """
    obs = jnp.asarray(obs, jnp.float32)
    actions = jnp.asarray(actions, jnp.float32)
    if obs.ndim != 2 or actions.ndim != 2:
        raise ValueError(f"obs and actions must be 2-D arrays [M, D] and [M, A], got {obs.shape} and {actions.shape}.")
    if obs.shape[0] != actions.shape[0]:
        raise ValueError(f"obs and actions need the same number of samples, got {obs.shape[0]} and {actions.shape[0]}.")
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be strictly between 0 and 1, got {val_fraction}.")
    if batch_size < 1 or max_epochs < 1 or patience < 1:
        raise ValueError(
            f"batch_size, max_epochs and patience must be >= 1, got {batch_size}, {max_epochs}, {patience}."
        )
    m = obs.shape[0]
    n_val = int(round(val_fraction * m))
    n_train = m - n_val
    if n_val < 1 or n_train < 1:
        raise ValueError(f"{m} samples are too few to split with val_fraction={val_fraction} (need one in each split).")

    if likelihood == "censored":
        actions = jnp.clip(actions, -1.0, 1.0)
    key, perm_key, init_key = jax.random.split(key, 3)
    if episode_ids is None:
        perm = np.asarray(jax.random.permutation(perm_key, m))
        val_idx, train_idx = perm[:n_val], perm[n_val:]
    else:
        val_idx, train_idx = _episode_split(perm_key, np.asarray(episode_ids), val_fraction)
    n_train = len(train_idx)
    val_obs, val_act = obs[val_idx], actions[val_idx]
    train_obs, train_act = obs[train_idx], actions[train_idx]

    policy = PolicyNet(hidden=tuple(hidden), action_dim=actions.shape[1], init_log_std=init_log_std)
    params = policy.init(init_key, train_obs[:1])
    tx = optax.adam(lr)
    opt_state = tx.init(params)
    bs = min(batch_size, n_train)
    n_batches = n_train // bs

    def loss_fn(p, o, a):
        return bc_loss(p, policy.apply, o, a, likelihood)

    @jax.jit
    def run_epoch(params, opt_state, key):
        idx = jax.random.permutation(key, n_train)[: n_batches * bs].reshape(n_batches, bs)

        def step(carry, batch_idx):
            p, s = carry
            loss, grads = jax.value_and_grad(loss_fn)(p, train_obs[batch_idx], train_act[batch_idx])
            updates, s = tx.update(grads, s, p)
            return (optax.apply_updates(p, updates), s), loss

        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), idx)
        return params, opt_state, jnp.mean(losses), loss_fn(params, val_obs, val_act)

    best_params, best_val = params, np.inf
    train_losses: list[float] = []
    val_losses: list[float] = []
    since_best = 0
    for _ in range(max_epochs):
        key, epoch_key = jax.random.split(key)
        params, opt_state, train_loss, val_loss = run_epoch(params, opt_state, epoch_key)
        train_losses.append(float(train_loss))
        val_losses.append(float(val_loss))
        if val_losses[-1] < best_val:
            best_params, best_val, since_best = params, val_losses[-1], 0
        else:
            since_best += 1
            if since_best >= patience:
                break

    info = {
        "best_val_loss": float(best_val),
        "epochs_run": len(train_losses),
        "train_losses": train_losses,
        "val_losses": val_losses,
    }
    return best_params, info


def _episode_split(key, episode_ids: np.ndarray, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(validation indices, training indices) with whole episodes in each: round(val_fraction x
    episodes) episodes, at least one, drawn at random, go to validation. episode_ids [M] int."""
    episodes = np.unique(episode_ids)
    if episodes.size < 2:
        raise ValueError(f"an episode-wise validation split needs at least 2 episodes, got {episodes.size}.")
    n_val = min(episodes.size - 1, max(1, int(round(val_fraction * episodes.size))))
    val_eps = np.asarray(jax.random.permutation(key, episodes))[:n_val]
    is_val = np.isin(episode_ids, val_eps)
    return np.flatnonzero(is_val), np.flatnonzero(~is_val)
