"""Pair geometry and the dense neighbour search: minimum-image displacements, the K nearest of a
row's candidates (by ranks for few candidates, else top_k), and the O(N^2) search itself, in row
blocks of `DENSE_BLOCK` above that many agents. The cell list and the K-nearest grid reuse all of
it (see `neighbours` for how the three searches compare).

Distances are compared as squared distances: agent j is visible to i when |p_j - p_i|^2 <= R^2.
Axes: N agents, M candidates per agent, K neighbours, F values per agent.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from psairl_jax.envs.swarm import TORUS, EnvParams, materialise

DENSE_BLOCK = 1024  # rows per block of the dense search for larger swarms
RANK_MAX_CANDIDATES = 32  # up to this many candidates, K-nearest selection by ranks instead of top_k


def wrap_once(d, world_size, boundary: str):
    """Minimum image of differences d in (-L, L) (positions inside the world): at most one shift."""
    if boundary != TORUS:
        return d
    half = 0.5 * world_size
    return jnp.where(d > half, d - world_size, jnp.where(d < -half, d + world_size, d))


def pair_disp(xi, yi, xj, yj, world_size, boundary: str):
    """Displacement p_j - p_i (minimum image on the torus) and its squared length, broadcast."""
    dx = wrap_once(xj - xi, world_size, boundary)
    dy = wrap_once(yj - yi, world_size, boundary)
    return dx, dy, dx * dx + dy * dy


def over_row_blocks(fn, n: int, block: int = DENSE_BLOCK):
    """Apply fn(rows [B] int32) -> pytree of [B, ...] to all N rows, in blocks when N > block."""
    if n <= block:
        return fn(jnp.arange(n, dtype=jnp.int32))
    blocks = -(-n // block)
    rows = jnp.minimum(jnp.arange(blocks * block, dtype=jnp.int32), n - 1).reshape(blocks, block)
    out = jax.lax.map(fn, rows)
    return jax.tree.map(lambda a: a.reshape((blocks * block,) + a.shape[2:])[:n], out)


# --- K nearest: selection
def select_by_rank(d2, visible, k: int):
    """Indices [B, k] of the k smallest visible d2 [B, M] per row, nearest first (ties: lower index).

    For few candidates this beats top_k on CPU: each key packs the float bits of d2 (non-negative,
    so ordered like integers) with the column index in the low bits, which makes all keys distinct;
    the rank of a candidate is the number of smaller keys. Only the order of distances that agree
    to about 2^-18 (relative) can differ from an exact sort.
    """
    m = d2.shape[-1]
    bits = max(1, (m - 1).bit_length())
    col = jnp.arange(m, dtype=jnp.int32)
    raw = jax.lax.bitcast_convert_type(jnp.where(visible, d2, jnp.inf), jnp.int32)
    key = materialise((raw & ~((1 << bits) - 1)) | col)  # stored once, not per compare
    rank = jnp.sum(key[..., None, :] < key[..., :, None], axis=-1, dtype=jnp.int32)  # [B, M]
    hit = rank[..., None, :] == jnp.arange(k, dtype=jnp.int32)[:, None]  # [B, k, M]
    return jnp.sum(jnp.where(hit, col, 0), axis=-1)


def select_rows(d2, visible, k: int):
    """(slot [B, k] int32, ok [B, k] bool): the k nearest visible candidates of each row."""
    m = d2.shape[-1]
    if m <= RANK_MAX_CANDIDATES:
        slot = select_by_rank(d2, visible, k)
    else:
        slot = jax.lax.top_k(-jnp.where(visible, d2, jnp.inf), k)[1]
    ok = jnp.arange(k) < jnp.sum(visible, axis=-1, keepdims=True)
    return slot, ok


# --- dense search
def dense_neighbour_rows(pos, params: EnvParams, boundary: str, k: int):
    """fn(rows [B] int32) -> idx [B, min(k, N)]: the dense search for the given agents. pos [N, 2]."""
    n = pos.shape[0]
    x, y = pos[:, 0], pos[:, 1]
    r2 = params.radius * params.radius
    k_eff = min(k, n)

    def rows_fn(rows):
        _, _, d2 = pair_disp(x[rows][:, None], y[rows][:, None], x[None, :], y[None, :], params.world_size, boundary)
        visible = (d2 <= r2) & (rows[:, None] != jnp.arange(n, dtype=jnp.int32)[None, :])
        slot, ok = select_rows(d2, visible, k_eff)
        return jnp.where(ok, slot, n)

    return rows_fn


def dense_nearest(pos, params: EnvParams, boundary: str, k: int):
    """idx [N, k] of each agent's k nearest other visible agents (N on empty rows). pos [N, 2]."""
    return over_row_blocks(dense_neighbour_rows(pos, params, boundary, k), pos.shape[0])


def dense_sums(pos, values, params: EnvParams, boundary: str):
    """[N, F]: sum of values [N, F] over the agents within R of each agent, itself included."""
    n = pos.shape[0]
    x, y = pos[:, 0], pos[:, 1]
    r2 = params.radius * params.radius

    def rows_fn(rows):
        _, _, d2 = pair_disp(x[rows][:, None], y[rows][:, None], x[None, :], y[None, :], params.world_size, boundary)
        near = d2 <= r2
        return jnp.stack([jnp.sum(jnp.where(near, v[None, :], 0.0), axis=-1) for v in values.T], -1)

    return over_row_blocks(rows_fn, n)
