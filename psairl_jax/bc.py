"""Behavioural cloning: maximum likelihood of expert actions under the Gaussian PolicyNet, for
every caller (the job's BC baseline, the tracks job's, the experiments' batched BC and PS-AIRL's
warm start).

One loss (`bc_loss`) and one Adam step (`bc_update`), driven two ways:
- `clone_steps`: a fixed number of steps on minibatches drawn with replacement from the first
  n_rows rows: pure and jittable, so it runs inside `Trainer.init` (the warm start) and vmapped
  over runs with different amounts of data (`experiments/common.bc_many`);
- `train_bc`: epochs of shuffled minibatches with early stopping on a held-out split (whole
  episodes when their ids are given); `clone_demos` runs it on a Demonstrations object, with the
  settings of the job or of the tracks job (`defaults.BC_JOB`, `defaults.BC_TRACKS`).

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


def bc_update(tx, policy_apply, likelihood: str = "gaussian"):
    """`update(params, opt_state, obs [B, D], actions [B, A]) -> (params, opt_state, loss [])`: one
    step of optimiser `tx` on `bc_loss`."""

    def update(params, opt_state, obs, actions):
        loss, grads = jax.value_and_grad(bc_loss)(params, policy_apply, obs, actions, likelihood)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return update


def clone_steps(
    policy_params: Params,
    policy_apply,
    obs: jnp.ndarray,
    actions: jnp.ndarray,
    key: jax.Array,
    *,
    steps: int,
    batch: int,
    lr: float,
    likelihood: str = "gaussian",
    n_rows=None,
) -> tuple[Params, jnp.ndarray]:
    """`steps` Adam steps (lr `lr`) of `bc_loss` from `policy_params`, each on `batch` rows drawn
    with replacement from the first n_rows ([] int, traced; None: all M) of obs [M, D] and actions
    [M, A] (already in the policy's action space). Pure and jittable. Returns (params, losses [steps])."""
    tx = optax.adam(lr)
    update = bc_update(tx, policy_apply, likelihood)
    m = obs.shape[0] if n_rows is None else n_rows

    def step(carry, k):
        idx = jax.random.randint(k, (batch,), 0, m)
        p, s, loss = update(*carry, obs[idx], actions[idx])
        return (p, s), loss

    (params, _), losses = jax.lax.scan(step, (policy_params, tx.init(policy_params)), jax.random.split(key, steps))
    return params, losses


def clone_demos(
    key,
    demos,
    env_params,
    *,
    hidden,
    settings: dict,
    likelihood: str = "gaussian",
    by_episode: bool = True,
    clip_actions: bool = False,
):
    """`train_bc` on a Demonstrations object's valid transitions (`Demonstrations.flat`), its actions
    normalised into the policy's space (clipped into [-1, 1] with clip_actions); settings:
    batch_size, max_epochs, patience (`defaults.BC_JOB`, `defaults.BC_TRACKS`). by_episode: the
    validation split holds whole episodes (when there are at least 2).
    Returns (params, {"best_val_loss", "epochs_run", "samples_seen"})."""
    from psairl_jax.rollout import from_env_action

    obs, actions, _ = demos.flat()
    u = np.asarray(from_env_action(jnp.asarray(actions), env_params))
    if clip_actions:
        u = np.clip(u, -1.0, 1.0)
    ids = demos.flat_episode_ids() if by_episode and demos.obs.shape[0] >= 2 else None
    params, info = train_bc(key, obs, u, hidden=tuple(hidden), likelihood=likelihood, episode_ids=ids, **settings)
    return params, {
        "best_val_loss": float(info["best_val_loss"]),
        "epochs_run": int(info["epochs_run"]),
        "samples_seen": int(info["samples_seen"]),
    }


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
    max_samples: int | None = None,
    check_every: int | None = None,
    min_delta: float = 0.0,
) -> tuple[Params, dict[str, Any]]:
    """Fit a PolicyNet to demonstrations by minibatch Adam, with early stopping on a held-out split.

    Training runs in rounds, each followed by a validation check: a round is one epoch (a fresh
    shuffle of the training split in minibatches, its remainder dropped) or, with `check_every`,
    the minibatches of the first `check_every` samples of a fresh shuffle when that is fewer (so a
    large data set is checked before a whole epoch has been spent on it).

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
        size is capped at the training-split size. Training stops after `patience` checks
        without a new best validation loss, or after `max_epochs` epochs' worth of samples.
      max_samples: a budget in samples seen (minibatch rows summed over the steps), whichever of it
        and `max_epochs` comes first; None: no budget but the epochs.
      check_every: samples between validation checks (None: one epoch).
      min_delta: patience starts again only at a check that lowers the validation loss by more
        than this (nats per sample) below the last such check: with min_delta > 0 a loss that
        still creeps down but is flat stops training. The best check is kept either way.

    Returns:
      (params of the check with the best validation loss, info) where info has best_val_loss
      (float), epochs_run (int, checks run: epochs unless `check_every` makes rounds shorter),
      samples_seen (int), train_losses and val_losses (lists of float, one per check).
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
    if (max_samples is not None and max_samples < 1) or (check_every is not None and check_every < 1):
        raise ValueError(f"max_samples and check_every must be >= 1 or None, got {max_samples} and {check_every}.")
    if not min_delta >= 0.0:
        raise ValueError(f"min_delta must be >= 0, got {min_delta}.")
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
        val_idx, train_idx = episode_split(perm_key, np.asarray(episode_ids), val_fraction)
    n_train = len(train_idx)
    val_obs, val_act = obs[val_idx], actions[val_idx]
    train_obs, train_act = obs[train_idx], actions[train_idx]

    policy = PolicyNet(hidden=tuple(hidden), action_dim=actions.shape[1], init_log_std=init_log_std)
    params = policy.init(init_key, train_obs[:1])
    tx = optax.adam(lr)
    opt_state = tx.init(params)
    bs = min(batch_size, n_train)
    n_batches = n_train // bs  # minibatches per epoch
    per_round = n_batches if check_every is None else max(1, min(n_batches, -(-check_every // bs)))
    budget = max_epochs * n_batches * bs if max_samples is None else min(max_samples, max_epochs * n_batches * bs)
    max_rounds = max(1, -(-budget // (per_round * bs)))

    update = bc_update(tx, policy.apply, likelihood)

    def loss_fn(p, o, a):
        return bc_loss(p, policy.apply, o, a, likelihood)

    @jax.jit
    def run_round(params, opt_state, key):
        idx = jax.random.permutation(key, n_train)[: per_round * bs].reshape(per_round, bs)

        def step(carry, batch_idx):
            p, s, loss = update(*carry, train_obs[batch_idx], train_act[batch_idx])
            return (p, s), loss

        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), idx)
        return params, opt_state, jnp.mean(losses), loss_fn(params, val_obs, val_act)

    best_params, best_val = params, np.inf
    train_losses: list[float] = []
    val_losses: list[float] = []
    since_best, last_gain = 0, np.inf  # checks since, and loss at, the last gain of more than min_delta
    for _ in range(max_rounds):
        key, round_key = jax.random.split(key)
        params, opt_state, train_loss, val_loss = run_round(params, opt_state, round_key)
        train_losses.append(float(train_loss))
        val_losses.append(float(val_loss))
        if val_losses[-1] < best_val:
            best_params, best_val = params, val_losses[-1]
        if val_losses[-1] < last_gain - min_delta:  # progress: patience starts again
            last_gain, since_best = val_losses[-1], 0
        else:
            since_best += 1
            if since_best >= patience:
                break

    info = {
        "best_val_loss": float(best_val),
        "epochs_run": len(train_losses),
        "samples_seen": len(train_losses) * per_round * bs,
        "train_losses": train_losses,
        "val_losses": val_losses,
    }
    return best_params, info


def episode_split(key, episode_ids: np.ndarray, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(validation indices, training indices) with whole episodes in each: round(val_fraction x
    episodes) episodes, at least one, drawn at random, go to validation. episode_ids [M] int."""
    episodes = np.unique(episode_ids)
    if episodes.size < 2:
        raise ValueError(f"an episode-wise validation split needs at least 2 episodes, got {episodes.size}.")
    n_val = min(episodes.size - 1, max(1, int(round(val_fraction * episodes.size))))
    val_eps = np.asarray(jax.random.permutation(key, episodes))[:n_val]
    is_val = np.isin(episode_ids, val_eps)
    return np.flatnonzero(is_val), np.flatnonzero(~is_val)
