"""Neighbour search and the observation features of appendix A (eq. 14).

Two searches give the same answers (up to the order of exact distance ties):
- dense: every agent is a candidate of every agent, O(N^2) work; fastest for small N. Above
  `DENSE_BLOCK` agents the rows are processed in blocks so memory stays O(N * DENSE_BLOCK).
  With few candidates the K nearest are picked by ranks (`_select_by_rank`), else by top_k.
- grid (cell list): agents are binned into G x G cells of side >= R and sorted by cell
  (column-major), so the three cells (x + dx, y - 1 .. y + 1) of each column of an agent's 3 x 3
  block are one contiguous run of the sorted agents (on the torus each column is followed by a
  copy of its first two cells, so runs never break at the y seam). Candidates are scanned
  `GRID_SLOTS` at a time in a `while_loop` that stops when every run is done, so the work
  follows the real occupancy: clustered swarms cost more but are never truncated. The sums
  (Vicsek rule) balance the work over blocks of `GRID_BLOCK` sorted agents (see `grid_sums`).
  `capacity` bounds a run: a longer one sets `overflow` (and only its first `capacity` members
  are seen), as does a cell side smaller than R (possible when the world size is vmapped away
  from the value the grid was built for). The default capacity, N, never truncates.

Distances are compared as squared distances: agent j is visible to i when |p_j - p_i|^2 <= R^2.
Axes: N agents, M candidates per agent, K neighbours, F values per agent.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from psairl_jax.envs.swarm import TORUS, EnvParams, materialise

DENSE = "dense"
GRID = "grid"
AUTO = "auto"
METHODS = (AUTO, DENSE, GRID)
DENSE_MAX_AGENTS = 256  # above this, auto picks the cell list (when the world is wide enough)
DENSE_BLOCK = 1024  # rows per block of the dense search for larger swarms
RANK_MAX_CANDIDATES = 32  # up to this many candidates, K-nearest selection by ranks instead of top_k
GRID_SLOTS = 16  # candidates of each run looked at per pass of the cell-list search
GRID_BLOCK = 32  # consecutive (sorted) agents that share a pass count in the cell-list sums
GRID_CHUNKS = 4  # the (block, pass) work items of the cell-list sums are run in chunks of n_blocks / 4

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


def _wrap_once(d, world_size, boundary: str):
    """Minimum image of differences d in (-L, L) (positions inside the world): at most one shift."""
    if boundary != TORUS:
        return d
    half = 0.5 * world_size
    return jnp.where(d > half, d - world_size, jnp.where(d < -half, d + world_size, d))


def _pair_disp(xi, yi, xj, yj, world_size, boundary: str):
    """Displacement p_j - p_i (minimum image on the torus) and its squared length, broadcast."""
    dx = _wrap_once(xj - xi, world_size, boundary)
    dy = _wrap_once(yj - yi, world_size, boundary)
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
    key = materialise((raw & ~((1 << bits) - 1)) | col)  # stored once, not per compare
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
    """Agents binned into G x G cells, sorted by cell and laid out in an extended array.

    All per-agent arrays are in sorted order (row p is agent order[p]). order [N] int32;
    runs_lo [N, 3], runs_len [N, 3]: start, in the extended layout, and length of the run of
    candidates in each of the three columns x - 1, x, x + 1 around the agent's cell (rows
    y - 1 .. y + 1); ext_src [X] int32: the agent at each slot of the extended layout (N marks
    an empty slot; X leaves GRID_SLOTS of padding after the last run); overflow [] bool.
    """

    order: jax.Array
    runs_lo: jax.Array
    runs_len: jax.Array
    ext_src: jax.Array
    overflow: jax.Array

    def layout(self, values, fill=0):
        """values [N] in the extended layout [X]; empty slots hold `fill`."""
        padded = jnp.concatenate([values, jnp.full((1,), fill, values.dtype)])
        return padded[self.ext_src]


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
    """Bin pos [N, 2] into cells x cells cells of side L / cells and find every agent's runs.

    Cells are numbered column-major (id = x * G + y), so the three cells y - 1 .. y + 1 of a
    column are consecutive in the sorted order. On the torus each column is laid out as its cells
    0 .. G-1 followed by a copy of its cells 0 and 1, so the run of cells G-1, 0, 1 (or G-2, G-1,
    0) is contiguous too.
    """
    n = pos.shape[0]
    g = cells
    side = params.world_size / g
    cxy = jnp.clip(jnp.floor(pos / side).astype(jnp.int32), 0, g - 1)  # [N, 2]
    order, sorted_id = _sort_by_cell(cxy[:, 0] * g + cxy[:, 1], g * g)
    counts = jnp.zeros((g * g,), jnp.int32).at[sorted_id].add(1, indices_are_sorted=True)
    start = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(counts, dtype=jnp.int32)])
    cx, cy = sorted_id // g, sorted_id % g  # [N] cell of each sorted agent
    cols = cx[:, None] + jnp.arange(-1, 2, dtype=jnp.int32)[None, :]  # [N, 3] neighbouring columns
    rows_y = cy[:, None]
    if boundary == TORUS:
        grid_counts = counts.reshape(g, g)
        extra = grid_counts[:, 0] + grid_counts[:, 1]
        col_base = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(extra, dtype=jnp.int32)[:-1]])
        col_len = start[g :: g] - start[: g * g : g]
        size = 2 * n + GRID_SLOTS
        ext_sorted = jnp.arange(n, dtype=jnp.int32) + col_base[cx]
        copy_sorted = jnp.where(cy < 2, ext_sorted + col_len[cx], size)
        ext_src = jnp.full((size,), n, jnp.int32).at[ext_sorted].set(order, unique_indices=True)
        ext_src = ext_src.at[copy_sorted].set(order, mode="drop")
        cols = jnp.mod(cols, g)
        base = cols * g
        y_lo = jnp.mod(rows_y - 1, g)
        runs_len = counts[base + y_lo] + counts[base + rows_y] + counts[base + jnp.mod(rows_y + 1, g)]
        runs_lo = start[base + y_lo] + col_base[cols]
    else:
        ext_src = jnp.concatenate([order, jnp.full((GRID_SLOTS,), n, jnp.int32)])
        inside = (cols >= 0) & (cols < g)
        base = jnp.clip(cols, 0, g - 1) * g
        y_lo = jnp.maximum(rows_y - 1, 0)
        runs_lo = start[base + y_lo]
        runs_len = jnp.where(inside, start[base + jnp.minimum(rows_y + 1, g - 1) + 1] - runs_lo, 0)
    overflow = (side < params.radius) | (jnp.max(runs_len) > capacity)
    return CellList(order, runs_lo, jnp.minimum(runs_len, capacity), ext_src, overflow)


def _windows(ext, lo):
    """ext [X], lo [...] -> [..., GRID_SLOTS]: the contiguous slices ext[lo : lo + GRID_SLOTS]."""
    take = lambda start: jax.lax.dynamic_slice_in_dim(ext, start, GRID_SLOTS)
    for _ in range(lo.ndim):
        take = jax.vmap(take)
    return take(lo)


def _unsort(cl: CellList, values):
    """values [N, ...] in sorted order -> agent order."""
    return jnp.zeros_like(values).at[cl.order].set(values, unique_indices=True)


def grid_sums(pos, values, params: EnvParams, boundary: str, cells: int, capacity: int):
    """(sums [N, F], overflow []): like `dense_sums`, with the cell list.

    Each agent's three runs are read as one list of candidates, GRID_SLOTS at a time. Work is
    split into blocks of GRID_BLOCK consecutive sorted agents (neighbours in space, so of similar
    density); a block needs as many passes as its longest list. The (block, pass) items are
    enumerated and processed n_blocks at a time, so the work follows the swarm's real occupancy
    rather than its densest cell.
    """
    n, f = values.shape
    cl = build_cells(pos, params, boundary, cells, capacity)
    r2 = params.radius * params.radius
    ext_x, ext_y = cl.layout(pos[:, 0]), cl.layout(pos[:, 1])
    ext_v = [cl.layout(v) for v in values.T]
    top = ext_x.shape[0] - 1
    n_blocks = -(-n // GRID_BLOCK)
    pad = n_blocks * GRID_BLOCK - n
    srt = lambda a: jnp.pad(a[cl.order], ((0, pad),) + ((0, 0),) * (a.ndim - 1))
    own_x, own_y = srt(pos[:, 0]), srt(pos[:, 1])  # [Np]
    lo = jnp.pad(cl.runs_lo, ((0, pad), (0, 0)))
    length = jnp.pad(cl.runs_len, ((0, pad), (0, 0)))  # padding agents have empty runs
    end0, end1 = length[:, 0], length[:, 0] + length[:, 1]
    total_i = end1 + length[:, 2]  # [Np] candidates of each agent
    # slot q of agent i is ext[shift_r + q] in run r: shift_0 = lo_0, shift_1 = lo_1 - end0, ...
    shift = jnp.stack([lo[:, 0], lo[:, 1] - end0, lo[:, 2] - end1], -1)
    agent_ints = jnp.stack([end0, end1, total_i, shift[:, 0], shift[:, 1], shift[:, 2]], -1)  # [Np, 6]
    own_xy = jnp.stack([own_x, own_y], -1)  # [Np, 2]
    need = -(-jnp.max(total_i.reshape(n_blocks, -1), axis=1) // GRID_SLOTS)  # [n_blocks] passes
    item_end = jnp.cumsum(need)
    total = item_end[-1]
    lane = jnp.arange(GRID_BLOCK, dtype=jnp.int32)
    slots = jnp.arange(GRID_SLOTS, dtype=jnp.int32)
    chunk = -(-n_blocks // GRID_CHUNKS)  # work items per iteration
    search = "compare_all" if n_blocks <= 1024 else "scan"  # one vectorised compare beats a loop

    def body(c):
        t, acc = c
        w = t * chunk + jnp.arange(chunk, dtype=jnp.int32)  # [C] work items
        b = jnp.searchsorted(item_end, w, side="right", method=search).astype(jnp.int32)
        live = b < n_blocks
        b = jnp.minimum(b, n_blocks - 1)
        rows = b[:, None] * GRID_BLOCK + lane[None, :]  # [C, B] sorted agents
        q = ((w - (item_end[b] - need[b])) * GRID_SLOTS)[:, None, None] + slots  # [C, 1, S]
        # per-agent data gathered once per item, not once per slot
        ints = materialise(agent_ints[rows])  # [C, B, 6]
        e0, e1, tot = ints[..., 0:1], ints[..., 1:2], ints[..., 2:3]
        src = q + jnp.where(q < e0, ints[..., 3:4], jnp.where(q < e1, ints[..., 4:5], ints[..., 5:6]))
        src = jnp.clip(src, 0, top)  # [C, B, S]
        own = materialise(own_xy[rows])  # [C, B, 2]
        xi, yi = own[..., 0:1], own[..., 1:2]
        _, _, d2 = _pair_disp(xi, yi, ext_x[src], ext_y[src], params.world_size, boundary)
        near = (q < tot) & (d2 <= r2) & live[:, None, None]
        parts = [jnp.where(near, e[src], 0.0) for e in ext_v]
        sums = jax.lax.reduce(parts, [jnp.zeros((), values.dtype)] * f,
                              lambda a, z: [u + v for u, v in zip(a, z, strict=True)], (2,))  # fmt: skip
        return t + 1, acc.at[rows].add(jnp.stack(sums, -1), mode="drop")

    init = (jnp.int32(0), jnp.zeros((n_blocks * GRID_BLOCK, f), values.dtype))
    _, acc = jax.lax.while_loop(lambda c: c[0] * chunk < total, body, init)
    return _unsort(cl, acc[:n]), cl.overflow


def grid_nearest(pos, params: EnvParams, boundary: str, cells: int, capacity: int, k: int):
    """(idx [N, k], overflow []): like `dense_nearest`, with the cell list (ties: scan order).

    Every agent scans its three runs GRID_SLOTS candidates per pass, keeping its k best so far,
    until the longest run is done.
    """
    n = pos.shape[0]
    cl = build_cells(pos, params, boundary, cells, capacity)
    r2 = params.radius * params.radius
    ext_x, ext_y = cl.layout(pos[:, 0]), cl.layout(pos[:, 1])
    ext_idx = cl.layout(jnp.arange(n, dtype=jnp.int32), fill=n)
    own = materialise(pos[cl.order])  # [N, 2] sorted, stored once, not per slot
    xi, yi = own[:, 0, None, None], own[:, 1, None, None]
    me = cl.order[:, None, None]
    span = cl.runs_len[..., None]
    slots = jnp.arange(GRID_SLOTS, dtype=jnp.int32)

    def body(c):
        t, best_d2, best_idx = c
        offset = t * GRID_SLOTS
        lo = cl.runs_lo + offset
        j = _windows(ext_idx, lo)
        _, _, d2 = _pair_disp(xi, yi, _windows(ext_x, lo), _windows(ext_y, lo), params.world_size, boundary)
        d2 = jnp.where((offset + slots < span) & (d2 <= r2) & (j != me), d2, jnp.inf).reshape(n, -1)
        all_d2 = jnp.concatenate([best_d2, d2], axis=-1)
        all_idx = jnp.concatenate([best_idx, j.reshape(n, -1)], axis=-1)
        neg, slot = jax.lax.top_k(-all_d2, k)
        return t + 1, -neg, jnp.take_along_axis(all_idx, slot, axis=-1)

    init = (jnp.int32(0), jnp.full((n, k), jnp.inf, pos.dtype), jnp.full((n, k), n, jnp.int32))
    limit = jnp.max(cl.runs_len)
    _, best_d2, best_idx = jax.lax.while_loop(lambda c: c[0] * GRID_SLOTS < limit, body, init)
    return _unsort(cl, jnp.where(jnp.isfinite(best_d2), best_idx, n)), cl.overflow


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
    # per-agent (cos, sin, speed) stored once: else every element reading it recomputes sin/cos
    table = materialise(jnp.stack([jnp.cos(heading), jnp.sin(heading), speed], axis=-1))
    some = dist > 0
    inv = jnp.where(some & valid, 1.0 / jnp.where(some, dist, 1.0), 0.0)
    ux = jnp.where(some, disp[..., 0] * inv, 1.0)
    uy = disp[..., 1] * inv
    d = jnp.where(valid, dist, 0.0) / params.radius
    # per neighbour inputs stored once, so the final (interleaving) fusion does not recompute them
    theirs = materialise(jnp.concatenate([table[j], jnp.stack([ux, uy, d], -1)], axis=-1))
    mine = table[:, None, :]  # [N, 1, 3]
    ci, si, cj, sj = mine[..., 0], mine[..., 1], theirs[..., 0], theirs[..., 1]
    ux, uy, d = theirs[..., 3], theirs[..., 4], theirs[..., 5]
    vi, vj = mine[..., 2], theirs[..., 2]
    scale = 1.0 / (2.0 * params.v_max)
    feats = [
        d,
        ux * ci + uy * si,  # cos(phi_ij)
        uy * ci - ux * si,  # sin(phi_ij)
        -(ux * cj + uy * sj),  # cos(theta_ij): the direction -u relative to phi_j
        ux * sj - uy * cj,  # sin(theta_ij)
        (vi * ci - vj * cj) * scale,
        (vi * si - vj * sj) * scale,
        jnp.ones_like(dist),
    ]
    return jnp.where(valid[..., None], jnp.stack(feats, axis=-1), 0.0)
