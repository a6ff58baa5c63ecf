"""Optimisation pieces of the training program: the policy/value optimiser, PS-AIRL's policy step
schedule, a finiteness check of parameter trees and a fast uniform permutation for minibatch
shuffling."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optax


def adam_optimizer(lr, max_grad_norm, anneal_over: int | None = None):
    """Adam after global-norm clipping; with `anneal_over` updates, lr decays linearly to 0 over them."""
    if anneal_over is None:
        return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(lr, eps=1e-5))
    frac = lambda count: jnp.maximum(1.0 - count / anneal_over, 0.0)  # noqa: E731
    return optax.chain(
        optax.clip_by_global_norm(max_grad_norm),
        optax.scale_by_adam(eps=1e-5),
        optax.scale_by_schedule(lambda count: -lr * frac(count)),
    )


def policy_step(iteration, freeze: int, warmup: int) -> jax.Array:
    """PS-AIRL's scale of the policy's updates at `iteration` (traced int): 0 for the first `freeze`
    iterations, then a linear ramp to 1 over `warmup` iterations (1 at once when warmup is 0). A
    BC-warm-started policy is near its optimum, and full Adam steps at once knock it off (an
    approximate KL of 1.6 in one iteration, measured on Vicsek N = 10)."""
    after = (iteration - freeze + 1).astype(jnp.float32)
    return jnp.clip(after / max(warmup, 1), 0.0, 1.0)


def all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


def fast_permutation(key, n: int) -> jax.Array:
    """A uniformly random permutation of range(n), int32 [n], built from single-operand sorts.

    XLA:CPU sorts a plain uint32 array several times faster than the (key, index) pair that
    `jax.random.permutation` sorts, so each round sorts packed words (random high bits | position)
    and reads the position back from the low bits. Round r sorts by its random bits with ties kept
    in the order of round r - 1, so the result is ordered by all rounds' random bits
    lexicographically; rounds are added until they hold 3 log2(n) random bits, the criterion
    `jax.random.permutation` uses (an unresolved tie then has probability below 1/n).
    Falls back to `jax.random.permutation` when n needs more than 24 index bits.
    """
    idx_bits = max(1, (n - 1).bit_length())
    if idx_bits > 24:
        return jax.random.permutation(key, n).astype(jnp.int32)
    rounds = max(1, math.ceil(3 * math.log2(max(n, 2)) / (32 - idx_bits)))
    mask = jnp.uint32((1 << idx_bits) - 1)
    pos = jnp.arange(n, dtype=jnp.uint32)
    perm = None
    for k in jax.random.split(key, rounds):
        order = jnp.sort((jax.random.bits(k, (n,), jnp.uint32) & ~mask) | pos) & mask
        perm = order if perm is None else perm[order]
    return perm.astype(jnp.int32)
