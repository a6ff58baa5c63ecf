"""Neighbour search and the observation features of appendix A (eq. 14).

Three searches give the same answers (dense and knn: identical, ties included; grid: up to the order
of exact distance ties):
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
- knn (K nearest from nearby cells outward): a grid sized for K neighbours at the swarm's density,
  not for R (between walls it spans the agents' bounding square). Each agent takes the K nearest
  of the 5 x 5 cells around its own and keeps them when that is provably the whole swarm's answer
  (every agent outside the block is farther than the K-th found, or than R; no distance ties);
  the few others look further out, then get the dense search's rows. So the work per agent is a
  block's occupancy whatever R, and the answer is the dense one exactly (see `knn_nearest`). It
  finds neighbours only; sums over R use the cell list (or dense when it does not fit).

Distances are compared as squared distances: agent j is visible to i when |p_j - p_i|^2 <= R^2.
Axes: N agents, M candidates per agent, K neighbours, F values per agent.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from psairl_jax.envs.swarm import TORUS, EnvParams, materialise

DENSE = "dense"
GRID = "grid"
KNN = "knn"
AUTO = "auto"
METHODS = (AUTO, DENSE, GRID, KNN)
DENSE_MAX_AGENTS = 256  # above this, auto picks the cell list (when the world is wide enough)
DENSE_BLOCK = 1024  # rows per block of the dense search for larger swarms
RANK_MAX_CANDIDATES = 32  # up to this many candidates, K-nearest selection by ranks instead of top_k
GRID_SLOTS = 16  # candidates of each run looked at per pass of the cell-list search
GRID_BLOCK = 32  # consecutive (sorted) agents that share a pass count in the cell-list sums
GRID_CHUNKS = 4  # the (block, pass) work items of the cell-list sums are run in chunks of n_blocks / 4
KNN_REACH = 2  # the K-nearest search first reads the (2 * 2 + 1)^2 cells around each agent's cell,
KNN_SPREAD = 1.5  # ... cells of side min(R, 1.5 r_K) / KNN_REACH (r_K: radius of K agents at mean density)
KNN_FAR_REACH = 5  # agents without a certain answer then read (2 * 5 + 1)^2 cells,
KNN_CHUNK = 256  # ... this many at a time
KNN_DENSE_CHUNK = 32  # agents still without one get the dense search, this many rows at a time
KNN_BLOCK = 2048  # sorted agents per block of the first search (so a block's candidates stay in cache)
KNN_EPS = 2.0**-18  # relative rounding margin on the distance to a block's edge

NEIGHBOUR_FEATURES = 8  # [d/R, cos phi_ij, sin phi_ij, cos theta_ij, sin theta_ij, dvx, dvy, valid]


def grid_side(world_size: float, radius: float) -> int:
    """Number of cells per side so that the cell side is at least R."""
    return max(1, int(world_size // radius))


def knn_preferred(world_size: float, radius: float, n_agents: int, k: int) -> bool:
    """Whether R is wide for the density (R > KNN_SPREAD r_K): a cell of side R then holds many
    more agents than the K nearest need, and the K-nearest grid beats the cell list."""
    return radius > KNN_SPREAD * math.sqrt(k / (math.pi * n_agents)) * world_size


def choose_method(method: str, n_agents: int, cells: int, wide: bool = False) -> str:
    """Resolve `auto`: dense for small swarms; above DENSE_MAX_AGENTS the K-nearest grid when the
    radius is `wide` (see `knn_preferred`) or a grid of side R would not have 3 x 3 distinct
    cells, else the cell list."""
    if method not in METHODS:
        raise ValueError(f"unknown neighbour method {method!r}; choose one of {', '.join(METHODS)}")
    if method == AUTO:
        if n_agents <= DENSE_MAX_AGENTS:
            return DENSE
        return KNN if (wide or cells < 3) else GRID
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
def _dense_rows(pos, params: EnvParams, boundary: str, k: int):
    """fn(rows [B] int32) -> idx [B, min(k, N)]: the dense search for the given agents. pos [N, 2]."""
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

    return rows_fn


def dense_nearest(pos, params: EnvParams, boundary: str, k: int):
    """idx [N, k] of each agent's k nearest other visible agents (N on empty rows). pos [N, 2]."""
    return _over_row_blocks(_dense_rows(pos, params, boundary, k), pos.shape[0])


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
    """(order [N], sorted cell ids [N]): agents sorted by cell id.

    One single-key sort of packed (cell, index) int32 keys: several times faster on CPU than an
    argsort or a key-value sort. When cell and index do not both fit in 31 bits (large swarms on
    fine grids), the key keeps only the index's low bits: each sorted key then names the few agents
    whose index has those bits, and the one in the key's cell is taken (the m-th of them for the
    m-th of equal keys). Within a cell agents come by index, or by (low bits, index) then.
    """
    n = cell_id.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    bits = max(1, (n - 1).bit_length())
    if n_cells << bits < 2**31:
        packed = jnp.sort((cell_id << bits) | idx)
        return packed & ((1 << bits) - 1), packed >> bits
    low = 31 - max(1, (n_cells - 1).bit_length())  # index bits that fit beside the cell
    if low < 4:
        order = jnp.argsort(cell_id, stable=True).astype(jnp.int32)
        return order, cell_id[order]
    packed = jnp.sort((cell_id << low) | (idx & ((1 << low) - 1)))
    cell, rest = packed >> low, packed & ((1 << low) - 1)
    t = -(-n // (1 << low))  # agents per low-bit pattern, at most
    cand = rest[:, None] + (jnp.arange(t, dtype=jnp.int32) << low)  # [N, T] the agents with those bits
    match = (cand < n) & (cell_id[jnp.minimum(cand, n - 1)] == cell[:, None])
    # equal keys are adjacent and at most T: m counts those before (cheaper than a cumulative max)
    m = sum(jnp.concatenate([jnp.zeros((d,), jnp.int32), (packed[d:] == packed[:-d]).astype(jnp.int32)])
            for d in range(1, t))  # fmt: skip
    pick = match & (jnp.cumsum(match, axis=1, dtype=jnp.int32) == m[:, None] + 1)
    return jnp.sum(jnp.where(pick, cand, 0), axis=1), cell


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


# --- K nearest from nearby cells outward (cost independent of R) -----------------------------
_J_BITS = 0x3F800000  # agent index j stored as the float with bits _J_BITS | j: normal, never flushed


class KnnGrid(NamedTuple):
    """Agents sorted by cell on a G x G grid sized for K neighbours rather than for R.

    Per-agent arrays are in sorted order (row p is agent order[p]): own [N, 2] positions, cell
    [N, 2] int32 (x, y) cell. Cell (a, b) covers origin [2] + side [] * ([a, a + 1) x [b, b + 1)).
    start [G*G + 1]: first sorted row of each cell (column-major ids, id = a * G + b); col_base [G]:
    shift of each column in the extended layout ext [X, 3] of (x, y, j as float bits), where the
    columns come in order and, on the torus, each is followed by a copy of its first
    2 * KNN_FAR_REACH cells, so that a run of cells across the y seam is contiguous.
    """

    order: jax.Array
    own: jax.Array
    cell: jax.Array
    origin: jax.Array
    side: jax.Array
    start: jax.Array
    col_base: jax.Array
    ext: jax.Array


def knn_grid_side(world_size: float, radius: float, n_agents: int, k: int) -> int:
    """Cells per side G of the K-nearest grid: cell side about min(R, KNN_SPREAD r_K) / KNN_REACH.

    r_K = sqrt(K / (pi rho)) is the radius holding K agents at the mean density rho = N / L^2, so
    the first block reaches past the K-th neighbour (or past R) of almost every agent of a
    uniform swarm, with about (2 KNN_REACH + 1)^2 N / G^2 candidates each, whatever R.
    """
    r_k = math.sqrt(k / (math.pi * n_agents)) * world_size
    side = min(radius, KNN_SPREAD * r_k) / KNN_REACH
    return max(1, min(int(world_size // side), 4 * math.isqrt(n_agents) + 4))


def knn_slots(reach: int, n_agents: int, cells: int, k: int) -> int:
    """Candidates read per agent for a block of (2 reach + 1)^2 cells: mean + 4 sigma + 8.

    An agent with more candidates than this is not certain and is searched again.
    """
    mean = (2 * reach + 1) ** 2 * n_agents / cells**2
    return min(n_agents, max(k + 1, 8 * math.ceil((mean + 4 * math.sqrt(mean) + 8) / 8)))


def build_knn_grid(pos, params: EnvParams, boundary: str, cells: int) -> KnnGrid:
    """Bin pos [N, 2] into the K-nearest grid: on the torus the world, between walls the agents'
    bounding square (so a swarm that gathers, as in rendezvous, keeps its agents per cell)."""
    n, g = pos.shape[0], cells
    if boundary == TORUS:
        origin = jnp.zeros((2,), pos.dtype)
        side = params.world_size / g
    else:
        origin = jnp.min(pos, axis=0)
        side = jnp.maximum(jnp.max(jnp.max(pos, axis=0) - origin) / g, jnp.finfo(pos.dtype).tiny)
    cxy = jnp.clip(jnp.floor((pos - origin) / side).astype(jnp.int32), 0, g - 1)
    order, sorted_id = _sort_by_cell(cxy[:, 0] * g + cxy[:, 1], g * g)
    counts = jnp.zeros((g * g,), jnp.int32).at[sorted_id].add(1, indices_are_sorted=True)
    start = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(counts, dtype=jnp.int32)])
    cx, cy = sorted_id // g, sorted_id % g
    own = pos[order]
    j_float = jax.lax.bitcast_convert_type(order | _J_BITS, pos.dtype)
    rec = jnp.concatenate([own, j_float[:, None]], axis=-1)  # [N, 3]
    if boundary == TORUS:
        copied = min(2 * KNN_FAR_REACH, g)
        col_first = start[: g * g : g]
        extra = start[jnp.arange(g) * g + copied] - col_first  # agents in each column's copied cells
        col_base = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(extra, dtype=jnp.int32)[:-1]])
        at = jnp.arange(n, dtype=jnp.int32) + col_base[cx]
        copy_at = jnp.where(cy < copied, at + (start[g::g] - col_first)[cx], 2 * n)
        ext = jnp.zeros((2 * n, 3), pos.dtype).at[at].set(rec, unique_indices=True)
        ext = ext.at[copy_at].set(rec, mode="drop")
    else:
        col_base, ext = jnp.zeros((g,), jnp.int32), rec
    return KnnGrid(order, own, jnp.stack([cx, cy], -1), origin, side, start, col_base, ext)


def _block_runs(gr: KnnGrid, cell, boundary: str, cells: int, reach: int):
    """(lo, length) [B, 2 reach + 1]: where in gr.ext the cells y - reach .. y + reach of each of
    the columns x - reach .. x + reach around cell [B, 2] start, and how many agents they hold."""
    g = cells
    cols = cell[:, 0:1] + jnp.arange(-reach, reach + 1, dtype=jnp.int32)
    cy = cell[:, 1:2]
    if boundary == TORUS:  # needs 2 reach + 1 <= G: every cell of the block is distinct
        cols = jnp.mod(cols, g)
        base = cols * g
        y_lo = jnp.mod(cy - reach, g)
        y_end = y_lo + 2 * reach + 1  # past G: the column's copied cells follow it
        wrapped = gr.start[base + g] - gr.start[base + y_lo] + gr.start[base + y_end - g] - gr.start[base]
        length = jnp.where(y_end <= g, gr.start[base + jnp.minimum(y_end, g)] - gr.start[base + y_lo], wrapped)
        return gr.start[base + y_lo] + gr.col_base[cols], length
    base = jnp.clip(cols, 0, g - 1) * g
    lo = gr.start[base + jnp.maximum(cy - reach, 0)]
    length = gr.start[base + jnp.minimum(cy + reach, g - 1) + 1] - lo
    return lo, jnp.where((cols >= 0) & (cols < g), length, 0)


def _block_search(gr: KnnGrid, rows, params: EnvParams, boundary: str, cells: int, reach: int, k: int):
    """K nearest of the sorted agents `rows` [B] among the (2 reach + 1)^2 cells around their cell.

    Returns (j [B, k] agent indices, nearest first, N padding; sure [B] bool). The candidates of
    the block's column runs are read as one list of `knn_slots` entries. sure is True when the
    answer is the whole swarm's: the list held every candidate; no two of the k + 1 nearest are at
    exactly the same distance (ties are left to the dense search, which orders them by index); and
    every agent outside the block (at least `bound` away) is farther than the k-th found, or than
    R when fewer than k are within R. A rounding margin keeps `sure` on the safe side.
    """
    n, g = gr.order.shape[0], cells
    if boundary == TORUS:
        reach = min(reach, (g - 1) // 2)
    slots = knn_slots(reach, n, g, k)
    r2 = params.radius * params.radius
    own, cell = gr.own[rows], gr.cell[rows]  # [B, 2]
    lo, length = _block_runs(gr, cell, boundary, g, reach)
    ends = jnp.cumsum(length, axis=-1)
    shift = lo - (ends - length)  # slot q of run r is ext[q + shift_r]
    q = jnp.arange(slots, dtype=jnp.int32)
    src = q + shift[:, :1]
    for r in range(1, 2 * reach + 1):
        src = jnp.where(q >= ends[:, r - 1 : r], q + shift[:, r : r + 1], src)
    cand = gr.ext[jnp.clip(src, 0, gr.ext.shape[0] - 1)]  # [B, S, 3]
    j = jax.lax.bitcast_convert_type(cand[..., 2], jnp.int32) & ~_J_BITS
    _, _, d2 = _pair_disp(own[:, 0:1], own[:, 1:2], cand[..., 0], cand[..., 1], params.world_size, boundary)
    ok = (q < ends[:, -1:]) & (d2 <= r2) & (j != gr.order[rows][:, None])
    neg, slot = jax.lax.top_k(jnp.where(ok, -d2, -jnp.inf), k + 1)
    best_d2 = -neg  # [B, k + 1] ascending
    best_j = jnp.where(jnp.isfinite(best_d2), jnp.take_along_axis(j, slot, axis=-1), n)
    tie = jnp.any((best_d2[:, 1:] == best_d2[:, :-1]) & jnp.isfinite(best_d2[:, 1:]), axis=-1)
    # distance from the agent to the nearest point outside the block, per side
    lo_edge = gr.origin + (cell - reach).astype(own.dtype) * gr.side
    hi_edge = gr.origin + (cell + reach + 1).astype(own.dtype) * gr.side
    if boundary == TORUS:
        open_lo = open_hi = jnp.full(cell.shape, 2 * reach + 1 >= g)  # the block is every cell
    else:  # no agent lies beyond the grid's outer cells
        open_lo, open_hi = cell - reach <= 0, cell + reach >= g - 1
    gap = jnp.minimum(jnp.where(open_lo, jnp.inf, own - lo_edge), jnp.where(open_hi, jnp.inf, hi_edge - own))
    bound = jnp.min(gap, axis=-1) - KNN_EPS * (params.world_size + jnp.max(jnp.abs(gr.origin)))
    bound2 = jnp.where(bound > 0, bound * bound * (1.0 - KNN_EPS), 0.0)
    target = jnp.minimum(best_d2[:, k - 1], r2)  # the k-th distance, or R^2 when fewer are in sight
    sure = (ends[:, -1] <= slots) & ~tie & (target < bound2)
    return best_j[:, :k], sure


def knn_nearest(pos, params: EnvParams, boundary: str, cells: int, k: int):
    """(idx [N, k], overflow [] False): exactly `dense_nearest`, found from nearby cells outward.

    1. Every agent reads the (2 KNN_REACH + 1)^2 cells around its own (`_block_search`), in
       blocks of KNN_BLOCK sorted agents; the grid (`knn_grid_side`) makes this certain for
       almost every agent of a uniform swarm.
    2. The agents left uncertain (sparse spots, the swarm's edge, crowded cells, exact distance
       ties) read (2 KNN_FAR_REACH + 1)^2 cells, KNN_CHUNK at a time, as long as some are left.
    3. Those still uncertain get the dense search's own rows, KNN_DENSE_CHUNK at a time.
    The work is N times the first block's occupancy, plus the stragglers', whatever R. Needs
    N > k. pos [N, 2].
    """
    n = pos.shape[0]
    gr = build_knn_grid(pos, params, boundary, cells)
    first = lambda rows: _block_search(gr, rows, params, boundary, cells, KNN_REACH, k)
    best, sure = _over_row_blocks(first, n, KNN_BLOCK)

    def again(best, todo, fn, chunk: int):
        """Redo the sorted rows where todo [N] with fn(rows [C]) -> (j [C, k], sure [C]), C at a time;
        returns (best, still uncertain [N])."""
        count = jnp.sum(todo)
        queue = jnp.nonzero(todo, size=n + chunk, fill_value=n)[0].astype(jnp.int32)

        def body(c):
            t, best, left = c
            rows = jax.lax.dynamic_slice_in_dim(queue, t * chunk, chunk)
            j, ok = fn(jnp.minimum(rows, n - 1))
            return t + 1, best.at[rows].set(j, mode="drop"), left.at[rows].set(~ok, mode="drop")

        init = (jnp.int32(0), best, jnp.zeros((n,), bool))
        return jax.lax.while_loop(lambda c: c[0] * chunk < count, body, init)[1:]

    far = lambda rows: _block_search(gr, rows, params, boundary, cells, KNN_FAR_REACH, k)
    best, left = again(best, ~sure, far, KNN_CHUNK)
    dense_rows = _dense_rows(pos, params, boundary, k)
    exact = lambda rows: (dense_rows(gr.order[rows]), jnp.ones(rows.shape, bool))
    best, _ = again(best, left, exact, KNN_DENSE_CHUNK)
    return _unsort_rows(gr.order, best), jnp.zeros((), bool)


def _unsort_rows(order, values):
    """values [N, ...] in sorted order -> agent order."""
    return jnp.zeros_like(values).at[order].set(values, unique_indices=True)


# --- dispatch -------------------------------------------------------------------------------
def nearest_neighbours(
    pos, params: EnvParams, boundary: str, method: str, cells: int, capacity: int, k: int, knn_cells: int = 1
):
    """The K nearest other agents within R, nearest first (knn_cells: the K-nearest grid's side).

    Returns (idx [N, K] int32, disp [N, K, 2] p_j - p_i (minimum image), dist [N, K],
    valid [N, K] bool, overflow [] bool). Rows beyond the number of visible agents (including
    K > N - 1) are padding: idx = N, disp = 0, dist = inf, valid = False.
    """
    n = pos.shape[0]
    pos = materialise(pos)
    if method == GRID:
        idx, overflow = grid_nearest(pos, params, boundary, cells, capacity, k)
    elif method == KNN and n > max(k, RANK_MAX_CANDIDATES):
        idx, overflow = knn_nearest(pos, params, boundary, knn_cells, k)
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
    if method == GRID or (method == KNN and cells >= 3):  # sums over R: the K-nearest grid does not apply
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
