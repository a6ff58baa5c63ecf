"""Networks for PS-AIRL: Gaussian policy, value function and the AIRL discriminator.

Modules hold architecture only (layer sizes); data and hyperparameters live elsewhere.
Axis names: B batch, D observation features, A action dimension.

Parameter sharing is done by the caller: the agent axis is folded into B before a
network sees it, so one set of parameters serves every agent.
"""

from collections.abc import Sequence

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import log_ndtr

_SQRT2 = float(np.sqrt(2.0))


def orthogonal(scale: float = 1.0, iterations: int = 40):
    """Orthogonal initializer (gain `scale`) computed with matmuls only.

    The kernel is the orthogonal polar factor of a Gaussian matrix, which is Haar distributed like
    the QR-based initializer, found by Newton-Schulz iteration X <- 1.5 X - 0.5 X X^T X. Unlike
    `nn.initializers.orthogonal` it needs no LAPACK QR: under `jax.vmap` (many seeds in one
    program) the batched QR kernel deadlocks XLA:CPU on two threads.
    """

    def init(key, shape, dtype=jnp.float32):
        rows, cols = int(np.prod(shape[:-1])), shape[-1]
        tall = rows >= cols
        a = jax.random.normal(key, (rows, cols) if tall else (cols, rows), jnp.float32)
        x = a / jnp.linalg.norm(a)  # every singular value now in (0, 1]: inside the basin (0, sqrt 3)

        def step(x, _):
            return 1.5 * x - 0.5 * x @ (x.T @ x), None

        x, _ = jax.lax.scan(step, x, None, length=iterations)
        x = x if tall else x.T
        return (scale * x).reshape(shape).astype(dtype)

    return init


def _dense(features: int, scale: float) -> nn.Dense:
    """Dense layer with orthogonal kernel of gain `scale` and zero bias (PPO-style init)."""
    return nn.Dense(features, kernel_init=orthogonal(scale), bias_init=nn.initializers.zeros)


class MLP(nn.Module):
    """tanh MLP with a linear output head.

    `__call__(x [B, D]) -> [B, out_dim]`. An empty `hidden` gives a single linear layer.
    """

    hidden: Sequence[int]
    out_dim: int
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        for width in self.hidden:
            x = nn.tanh(_dense(width, _SQRT2)(x))
        return _dense(self.out_dim, self.out_scale)(x)


class PolicyNet(nn.Module):
    """Diagonal Gaussian policy with a state-independent learned log standard deviation.

    `__call__(obs [B, D]) -> (mean [B, A], log_std [B, A])`. Actions are not squashed:
    the environment is responsible for clipping to its action bounds.
    """

    hidden: Sequence[int] = (64, 64)
    action_dim: int = 2
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        # Small head gain keeps the initial mean near zero, so early actions are pure exploration noise.
        mean = MLP(self.hidden, self.action_dim, out_scale=0.01, name="mean")(obs)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_dim,))
        return mean, jnp.broadcast_to(log_std, mean.shape)


class ValueNet(nn.Module):
    """State-value function. `__call__(obs [B, D]) -> [B]`."""

    hidden: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        return MLP(self.hidden, 1, out_scale=1.0, name="v")(obs)[..., 0]


class Discriminator(nn.Module):
    """AIRL discriminator term f(o, a, o') = g(o, a) + gamma * h(o') - h(o)  (paper eq. 2).

    g is the reward estimator, h the potential-shaping term. With the default
    `g_hidden=()` g is linear in concat(obs, act), as in the paper's appendix B.
    `__call__` touches both g and h, so `init` through it creates every parameter and
    `apply(params, obs, act, method=Discriminator.g)` works afterwards.
    With `state_only`, g(o) ignores the action: the disentangled reward of AIRL (Fu et al. 2018,
    section 5), which a policy trained on it later cannot exploit through actions the
    demonstrations never took.
    """

    g_hidden: Sequence[int] = ()
    h_hidden: Sequence[int] = (64, 64)
    state_only: bool = False

    def setup(self) -> None:
        self.g_net = MLP(self.g_hidden, 1, out_scale=1.0)
        self.h_net = MLP(self.h_hidden, 1, out_scale=1.0)

    def g(self, obs: jnp.ndarray, act: jnp.ndarray) -> jnp.ndarray:
        """Reward estimator. obs [B, D], act [B, A] -> [B] (act unused when state_only)."""
        return self.g_net(obs if self.state_only else jnp.concatenate([obs, act], axis=-1))[..., 0]

    def h(self, obs: jnp.ndarray) -> jnp.ndarray:
        """Shaping potential. obs [B, D] -> [B]."""
        return self.h_net(obs)[..., 0]

    def __call__(
        self, obs: jnp.ndarray, act: jnp.ndarray, next_obs: jnp.ndarray, gamma: float | jnp.ndarray
    ) -> jnp.ndarray:
        """obs [B, D], act [B, A], next_obs [B, D], gamma scalar (may be traced) -> f [B]."""
        return self.g(obs, act) + gamma * self.h(next_obs) - self.h(obs)


def action_distribution(mean: jnp.ndarray, log_std: jnp.ndarray) -> distrax.MultivariateNormalDiag:
    """Diagonal Gaussian over actions. mean [B, A], log_std [B, A]."""
    return distrax.MultivariateNormalDiag(loc=mean, scale_diag=jnp.exp(log_std))


def log_prob(mean: jnp.ndarray, log_std: jnp.ndarray, actions: jnp.ndarray) -> jnp.ndarray:
    """log pi(a|o) summed over action dims. mean, log_std, actions [B, A] -> [B]."""
    return action_distribution(mean, log_std).log_prob(actions)


# How an action in the box [-1, 1]^A is scored by the policy, the discriminator and BC alike:
#   "gaussian": the Gaussian density at the action (the landed form; PPO trains on the unclipped
#               sample, the discriminator on the clipped one);
#   "censored": the likelihood of the clipped sample: the density inside the box and the
#               probability mass P(u >= 1) or P(u <= -1) on a bound, so an expert that always acts
#               on a bound (the Vicsek speed) has a finite likelihood and PPO, the discriminator and
#               BC all see the same action.
ACTION_LIKELIHOODS = ("gaussian", "censored")
BOUND_TOL = 1e-6  # an action within this of a bound is on it (float rounding of v / v_max)


def censored_log_prob(mean: jnp.ndarray, log_std: jnp.ndarray, actions: jnp.ndarray) -> jnp.ndarray:
    """log-likelihood of actions in [-1, 1]^A under u ~ N(mean, std) clipped into the box.

    Per dimension: log Phi((mean - 1) / std) at the upper bound, log Phi((-1 - mean) / std) at the
    lower bound, the Gaussian log-density inside; summed over A. mean, log_std, actions [B, A] -> [B].
    """
    std = jnp.exp(log_std)
    upper = log_ndtr((mean - 1.0) / std)
    lower = log_ndtr((-1.0 - mean) / std)
    inner = -0.5 * jnp.square((actions - mean) / std) - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    per_dim = jnp.where(actions >= 1.0 - BOUND_TOL, upper, jnp.where(actions <= -1.0 + BOUND_TOL, lower, inner))
    return jnp.sum(per_dim, axis=-1)


def action_log_prob(mean: jnp.ndarray, log_std: jnp.ndarray, actions: jnp.ndarray, likelihood: str) -> jnp.ndarray:
    """log pi(a|o) under `likelihood` (one of ACTION_LIKELIHOODS). mean, log_std, actions [B, A] -> [B]."""
    if likelihood == "censored":
        return censored_log_prob(mean, log_std, actions)
    if likelihood == "gaussian":
        return log_prob(mean, log_std, actions)
    raise ValueError(f"unknown action likelihood {likelihood!r}; choose one of {', '.join(ACTION_LIKELIHOODS)}")


def stored_action(u: jnp.ndarray, likelihood: str) -> jnp.ndarray:
    """The action PPO trains on for a sampled u [..., A]: the clipped one under "censored" (it is
    what the environment executes and what the discriminator scores), u itself under "gaussian"."""
    return jnp.clip(u, -1.0, 1.0) if likelihood == "censored" else u


def entropy(log_std: jnp.ndarray) -> jnp.ndarray:
    """Differential entropy of the diagonal Gaussian. log_std [B, A] -> [B].

    Closed form sum_a (log_std_a + 0.5 * log(2 pi e)); it does not depend on the mean.
    """
    return jnp.sum(log_std + 0.5 * jnp.log(2.0 * jnp.pi * jnp.e), axis=-1)
