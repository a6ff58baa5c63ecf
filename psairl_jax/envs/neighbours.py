"""Neighbour search and the observation features of appendix A (eq. 14).

Two searches give the same answers (up to the order of exact distance ties):
- dense: every agent is a candidate of every agent, O(N^2) work; fastest for small N. Above
  `DENSE_BLOCK` agents the rows are processed in blocks so memory stays O(N * DENSE_BLOCK).
- grid (cell list): agents are binned into G x G cells of side >= R and sorted by cell
  (column-major), so the three cells (x + dx, y - 1 .. y + 1) of each column of an agent's 3 x 3
  block are one contiguous run of the sorted agents (on the torus each column is followed by a
  copy of its first two cells, so runs never break at the y seam). Each agent scans its three
  runs `GRID_SLOTS` candidates at a time in a `while_loop` that stops when the longest run is
  done: the work follows the real occupancy, clustered swarms cost more but are never truncated.
  `capacity` bounds a run: a longer one sets `overflow` (and only its first `capacity` members
  are seen), as does a cell side smaller than R (possible when the world size is vmapped away
  from the value the grid was built for).

Distances are compared as squared distances: agent j is visible to i when |p_j - p_i|^2 <= R^2.
Axes: N agents, M candidates per agent, K neighbours, F values per agent.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from psairl_jax.envs.swarm import TORUS, EnvParams, materialise, min_image

DENSE = "dense"
GRID = "grid"
AUTO = "auto"
METHODS = (AUTO, DENSE, GRID)
DENSE_MAX_AGENTS = 256  # above this, auto picks the cell list (when the world is wide enough)
DENSE_BLOCK = 1024  # rows per block of the dense search for larger swarms
RANK_MAX_CANDIDATES = 32  # up to this many candidates, K-nearest selection by ranks instead of top_k
GRID_SLOTS = 16  # candidates of each run looked at per pass of the cell-list search

NEIGHBOUR_FEATURES = 8  # [d/R, cos phi_ij, sin phi_ij, cos theta_ij, sin theta_ij, dvx, dvy, valid]


def grid_side(world_size: float, radius: float) -> int:
    """Number of cells per side so that the cell side is at least R."""
    return max(1, int(world_size // radius))


def choose_method(method: str, n_agents: int, cells: int) -> str:
    """Resolve `auto`: dense for small swarms or when a grid would not have 3 x 3 distinct cells."""
    if method not in METHODS:
        raise ValueError(f"unknown neighbour method {method!r}; choose one of {', '.join(METHODS)}")
    if method == AUTO:
        return GRID if (n_agents > DENSE_MAX_AGENTS and cells >= 3) else DENSE
    if method == GRID and cells < 3:
        raise ValueError(
            f"the grid search needs at least 3 cells per side of width >= R, but the world fits {cells}"
        )
    return method


def _pair_disp(xi, yi, xj, yj, world_size, boundary: str):
    """Displacement p_j - p_i (minimum image on the torus) and its squared length, broadcast."""
    dx = min_image(xj - xi, world_size, boundary)
    dy = min_image(yj - yi, world_size, boundary)
    return dx, dy, dx * dx + dy * dy


def _over_row_blocks(fn, n: int, block: int = DENSE_BLOCK):
    """Apply fn(rows [B] int32) -> pytree of [B, ...] to all N rows, in blocks when N > block."""
    if n <= block:
        return fn(jnp.arange(n, dtype=jnp.int32))
    blocks = -(-n // block)
    rows = jnp.minimum(jnp.arange(blocks * block, dtype=jnp.int32), n - 1).reshape(blocks, block)
    out = jax.lax.map(fn, rows)
    return jax.tree.map(lambda a: a.reshape((blocks * block,) + a.shape[2:])[:n], out)


# --- K nearest: selection -------------------------------------------------------------------
def _select_by_rank(d2, visible, k: int):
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
    key = materialise((raw & ~((1 << bits) - 1)) | col)  # stored once, not recomputed per compare
    rank = jnp.sum(key[..., None, :] < key[..., :, None], axis=-1, dtype=jnp.int32)  # [B, M]
    hit = rank[..., None, :] == jnp.arange(k, dtype=jnp.int32)[:, None]  # [B, k, M]
    return jnp.sum(jnp.where(hit, col, 0), axis=-1)


def _select(d2, visible, k: int):
    """(slot [B, k] int32, ok [B, k] bool): the k nearest visible candidates of each row."""
    m = d2.shape[-1]
    if m <= RANK_MAX_CANDIDATES:
        slot = _select_by_rank(d2, visible, k)
    else:
        slot = jax.lax.top_k(-jnp.where(visible, d2, jnp.inf), k)[1]
    ok = jnp.arange(k) < jnp.sum(visible, axis=-1, keepdims=True)
    return slot, ok


# --- dense search ---------------------------------------------------------------------------
def dense_nearest(pos, params: EnvParams, boundary: str, k: int):
    """idx [N, k] of each agent's k nearest other visible agents (N on empty rows). pos [N, 2]."""
    n = pos.shape[0]
    x, y = pos[:, 0], pos[:, 1]
    r2 = params.radius * params.radius
    k_eff = min(k, n)

    def rows_fn(rows):
        _, _, d2 = _pair_disp(x[rows][:, None], y[rows][:, None], x[None, :], y[None, :],
                              params.world_size, boundary)  # fmt: skip
        visible = (d2 <= r2) & (rows[:, None] != jnp.arange(n, dtype=jnp.int32)[None, :])
        slot, ok = _select(d2, visible, k_eff)
        return jnp.where(ok, slot, n)

    return _over_row_blocks(rows_fn, n)


def dense_sums(pos, values, params: EnvParams, boundary: str):
    """[N, F]: sum of values [N, F] over the agents within R of each agent, itself included."""
    n = pos.shape[0]
    x, y = pos[:, 0], pos[:, 1]
    r2 = params.radius * params.radius

    def rows_fn(rows):
        _, _, d2 = _pair_disp(x[rows][:, None], y[rows][:, None], x[None, :], y[None, :],
                              params.world_size, boundary)  # fmt: skip
        near = d2 <= r2
        return jnp.stack([jnp.sum(jnp.where(near, v[None, :], 0.0), axis=-1) for v in values.T], -1)

    return _over_row_blocks(rows_fn, n)


# --- cell list ------------------------------------------------------------------------------
class CellList(NamedTuple):
    """Agents binned into G x G cells and laid out, sorted by cell, in an extended array.

    runs_lo [N, 3] and runs_len [N, 3]: start (in the extended layout) and length of the run of
    candidates in each of the three columns around every agent; ext_pos [N] and copy_pos [N]:
    where each agent sits in the extended layout (copy_pos = size for "no copy"); size: static
    length of the extended layout (padded so every window of GRID_SLOTS fits); overflow [] bool.
    """

    runs_lo: jax.Array
    runs_len: jax.Array
    ext_pos: jax.Array
    copy_pos: jax.Array
    size: int
    overflow: jax.Array

    def layout(self, values, fill=0):
        """values [N, ...] in the extended layout [size, ...]; empty slots hold `fill`."""
        out = jnp.full((self.size,) + values.shape[1:], fill, values.dtype)
        out = out.at[self.ext_pos].set(values, unique_indices=True)
        return out.at[self.copy_pos].set(values, mode="drop")


def _sort_by_cell(cell_id, n_cells: int):
    """(order [N], sorted cell ids [N]): agents sorted by cell id, ties by agent index.

    One single-key sort of packed (cell, index) integers when they fit in int32 (several times
    faster on CPU than an argsort), else a stable argsort.
    """
    n = cell_id.shape[0]
    bits = max(1, (n - 1).bit_length())
    if n_cells << bits < 2**31:
        packed = jnp.sort((cell_id << bits) | jnp.arange(n, dtype=jnp.int32))
        return packed & ((1 << bits) - 1), packed >> bits
    order = jnp.argsort(cell_id, stable=True).astype(jnp.int32)
    return order, cell_id[order]


def build_cells(pos, params: EnvParams, boundary: str, cells: int, capacity: int) -> CellList:
    """Bin pos [N, 2] into cells x cells cells of side L / cells and find every agent's runs."""
    n = pos.shape[0]
    g = cells
    side = params.world_size / g
    cxy = jnp.clip(jnp.floor(pos / side).astype(jnp.int32), 0, g - 1)  # [N, 2]
    order, sorted_id = _sort_by_cell(cxy[:, 0] * g + cxy[:, 1], g * g)
    counts = jnp.zeros((g * g,), jnp.int32).at[sorted_id].add(1, indices_are_sorted=True)
    start = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(counts, dtype=jnp.int32)])
    cols = cxy[:, :1] + jnp.arange(-1, 2, dtype=jnp.int32)[None, :]  # [N, 3] neighbouring columns
    cy = cxy[:, 1:]
    rank = jnp.arange(n, dtype=jnp.int32)  # position in the sorted order
    col_sorted = sorted_id // g
    if boundary == TORUS:
        # column c is laid out as its cells 0 .. G-1 followed by a copy of its cells 0 and 1
        grid_counts = counts.reshape(g, g)
        extra = grid_counts[:, 0] + grid_counts[:, 1]
        col_base = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(extra, dtype=jnp.int32)[:-1]])
        col_len = start[g :: g] - start[: g * g : g]
        size = 2 * n + GRID_SLOTS
        ext_sorted = rank + col_base[col_sorted]
        copy_sorted = jnp.where(sorted_id % g < 2, ext_sorted + col_len[col_sorted], size)
        cols = jnp.mod(cols, g)
        base = cols * g
        y_lo = jnp.mod(cy - 1, g)
        runs_len = counts[base + y_lo] + counts[base + cy] + counts[base + jnp.mod(cy + 1, g)]
        runs_lo = start[base + y_lo] + col_base[cols]
    else:
        size = n + GRID_SLOTS
        ext_sorted = rank
        copy_sorted = jnp.full((n,), size, jnp.int32)
        inside = (cols >= 0) & (cols < g)
        base = jnp.clip(cols, 0, g - 1) * g
        y_lo = jnp.maximum(cy - 1, 0)
        runs_lo = start[base + y_lo]
        runs_len = jnp.where(inside, start[base + jnp.minimum(cy + 1, g - 1) + 1] - runs_lo, 0)
    # back to agent order (order is a permutation, so these scatters are exact)
    ext_pos = jnp.zeros((n,), jnp.int32).at[order].set(ext_sorted, unique_indices=True)
    copy_pos = jnp.zeros((n,), jnp.int32).at[order].set(copy_sorted, unique_indices=True)
    overflow = (side < params.radius) | (jnp.max(runs_len) > capacity)
    return CellList(runs_lo, runs_len, ext_pos, copy_pos, size, overflow)


def _windows(ext, lo):
    """ext [X, ...], lo [N, 3] -> [N, 3, GRID_SLOTS, ...]: the slices ext[lo : lo + GRID_SLOTS]."""
    take = lambda start: jax.lax.dynamic_slice_in_dim(ext, start, GRID_SLOTS, axis=0)
    return jax.vmap(jax.vmap(take))(lo)


def _grid_passes(cl: CellList, capacity: int, init, update):
    """Run update(carry, k, in_run [N, 3, S]) over passes k until every run (<= capacity) is seen."""
    limit = jnp.minimum(jnp.max(cl.runs_len), capacity)
    span = jnp.minimum(cl.runs_len, capacity)[..., None]  # [N, 3, 1]
    slots = jnp.arange(GRID_SLOTS, dtype=jnp.int32)

    def body(c):
        k, carry = c
        offset = k * GRID_SLOTS
        return k + 1, update(carry, cl.runs_lo + offset, offset + slots < span)

    _, out = jax.lax.while_loop(lambda c: c[0] * GRID_SLOTS < limit, body, (jnp.int32(0), init))
    return out


def grid_sums(pos, values, params: EnvParams, boundary: str, cells: int, capacity: int):
    """(sums [N, F], overflow []): like `dense_sums`, with the cell list."""
    cl = build_cells(pos, params, boundary, cells, capacity)
    r2 = params.radius * params.radius
    ext = cl.layout(jnp.concatenate([pos, values], axis=-1))  # [X, 2 + F]
    x, y = pos[:, 0, None, None], pos[:, 1, None, None]

    def update(acc, lo, in_run):
        w = _windows(ext, lo)  # [N, 3, S, 2 + F]
        _, _, d2 = _pair_disp(x, y, w[..., 0], w[..., 1], params.world_size, boundary)
        near = in_run & (d2 <= r2)
        return acc + jnp.sum(jnp.where(near[..., None], w[..., 2:], 0.0), axis=(1, 2))

    return _grid_passes(cl, capacity, jnp.zeros_like(values), update), cl.overflow


def grid_nearest(pos, params: EnvParams, boundary: str, cells: int, capacity: int, k: int):
    """(idx [N, k], overflow []): like `dense_nearest`, with the cell list (ties: scan order)."""
    n = pos.shape[0]
    cl = build_cells(pos, params, boundary, cells, capacity)
    r2 = params.radius * params.radius
    ext = cl.layout(pos)
    ext_idx = cl.layout(jnp.arange(n, dtype=jnp.int32), fill=n)
    x, y = pos[:, 0, None, None], pos[:, 1, None, None]
    me = jnp.arange(n, dtype=jnp.int32)[:, None, None]

    def update(carry, lo, in_run):
        best_d2, best_idx = carry
        w, j = _windows(ext, lo), _windows(ext_idx, lo)
        _, _, d2 = _pair_disp(x, y, w[..., 0], w[..., 1], params.world_size, boundary)
        d2 = jnp.where(in_run & (d2 <= r2) & (j != me), d2, jnp.inf).reshape(n, -1)
        all_d2 = jnp.concatenate([best_d2, d2], axis=-1)
        all_idx = jnp.concatenate([best_idx, j.reshape(n, -1)], axis=-1)
        neg, slot = jax.lax.top_k(-all_d2, k)
        return -neg, jnp.take_along_axis(all_idx, slot, axis=-1)

    init = (jnp.full((n, k), jnp.inf, pos.dtype), jnp.full((n, k), n, jnp.int32))
    best_d2, best_idx = _grid_passes(cl, capacity, init, update)
    return jnp.where(jnp.isfinite(best_d2), best_idx, n), cl.overflow


# --- dispatch -------------------------------------------------------------------------------
def nearest_neighbours(pos, params: EnvParams, boundary: str, method: str, cells: int, capacity: int, k: int):
    """The K nearest other agents within R, nearest first.

    Returns (idx [N, K] int32, disp [N, K, 2] p_j - p_i (minimum image), dist [N, K],
    valid [N, K] bool, overflow [] bool). Rows beyond the number of visible agents (including
    K > N - 1) are padding: idx = N, disp = 0, dist = inf, valid = False.
    """
    n = pos.shape[0]
    pos = materialise(pos)
    if method == GRID:
        idx, overflow = grid_nearest(pos, params, boundary, cells, capacity, k)
    else:
        idx, overflow = dense_nearest(pos, params, boundary, k), jnp.zeros((), bool)
        if idx.shape[1] < k:
            idx = jnp.pad(idx, ((0, 0), (0, k - idx.shape[1])), constant_values=n)
    valid = idx < n
    other = pos[jnp.minimum(idx, n - 1)]
    dx, dy, d2 = _pair_disp(pos[:, None, 0], pos[:, None, 1], other[..., 0], other[..., 1],
                            params.world_size, boundary)  # fmt: skip
    disp = jnp.where(valid[..., None], jnp.stack([dx, dy], -1), 0.0)
    dist = jnp.where(valid, jnp.sqrt(d2), jnp.inf)
    return idx, disp, dist, valid, overflow


def neighbour_sums(pos, values, params: EnvParams, boundary: str, method: str, cells: int, capacity: int):
    """(sums [N, F], overflow []): values [N, F] summed over each agent's radius, itself included."""
    pos, values = materialise(pos), materialise(values)
    if method == GRID:
        return grid_sums(pos, values, params, boundary, cells, capacity)
    return dense_sums(pos, values, params, boundary), jnp.zeros((), bool)


# --- eq. 14 ---------------------------------------------------------------------------------
def neighbour_features(heading, speed, idx, disp, dist, valid, params: EnvParams) -> jax.Array:
    """Eq. 14 features of each agent's K neighbours, [N, K, 8].

    For agent i and neighbour j (displacement p_j - p_i = (dx, dy), minimum image):
      d_ij / R;
      phi_ij = atan2(dy, dx) - phi_i    bearing of j seen from i, relative to i's heading
                                        (positive: j lies counter-clockwise of i's heading);
      theta_ij = atan2(-dy, -dx) - phi_j  direction from j back to i, relative to j's heading;
      dv_ij = v_i (cos phi_i, sin phi_i) - v_j (cos phi_j, sin phi_j), world frame, / (2 v_max)
              so that it lies in [-1, 1];
      valid = 1, and every feature is 0 on padded rows.
    Angles enter as (cos, sin) so the features are continuous. They are computed without
    trigonometry from the unit vector u = (dx, dy) / d (u = (1, 0) when d = 0, as atan2(0, 0) = 0)
    and the headings h = (cos phi, sin phi): cos phi_ij = u . h_i, sin phi_ij = h_i x u,
    cos theta_ij = -u . h_j, sin theta_ij = h_j x (-u).
    idx [N, K], disp [N, K, 2], dist [N, K], valid [N, K]; heading, speed [N].
    """
    n = heading.shape[0]
    j = jnp.clip(idx, 0, n - 1)
    c, s = jnp.cos(heading), jnp.sin(heading)
    table = materialise(jnp.stack([c, s, speed * c, speed * s], axis=-1))  # [N, 4], stored once
    some = dist > 0
    inv = jnp.where(some & valid, 1.0 / jnp.where(some, dist, 1.0), 0.0)
    ux = jnp.where(some, disp[..., 0] * inv, 1.0)
    uy = disp[..., 1] * inv
    d = jnp.where(valid, dist, 0.0) / params.radius
    # per neighbour inputs stored once, so the final (interleaving) fusion does not recompute them
    theirs = materialise(jnp.concatenate([table[j], jnp.stack([ux, uy, d], -1)], axis=-1))  # [N, K, 7]
    mine = table[:, None, :]  # [N, 1, 4]
    ci, si, cj, sj = mine[..., 0], mine[..., 1], theirs[..., 0], theirs[..., 1]
    ux, uy, d = theirs[..., 4], theirs[..., 5], theirs[..., 6]
    scale = 1.0 / (2.0 * params.v_max)
    feats = [
        d,
        ux * ci + uy * si,  # cos(phi_ij)
        uy * ci - ux * si,  # sin(phi_ij)
        -(ux * cj + uy * sj),  # cos(theta_ij): the direction -u relative to phi_j
        ux * sj - uy * cj,  # sin(theta_ij)
        (mine[..., 2] - theirs[..., 2]) * scale,
        (mine[..., 3] - theirs[..., 3]) * scale,
        jnp.ones_like(dist),
    ]
    return jnp.where(valid[..., None], jnp.stack(feats, axis=-1), 0.0)
