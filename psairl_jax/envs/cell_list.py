"""The cell list: agents binned into G x G cells of side >= R and sorted by cell (column-major), so
the three cells (x + dx, y - 1 .. y + 1) of each column of an agent's 3 x 3 block are one
contiguous run of the sorted agents (on the torus each column is followed by a copy of its first
two cells, so runs never break at the y seam). Candidates are scanned `GRID_SLOTS` at a time in a
`while_loop` that stops when every run is done, so the work follows the real occupancy: clustered
swarms cost more but are never truncated. The sums (Vicsek rule) balance the work over blocks of
`GRID_BLOCK` sorted agents (see `grid_sums`). `capacity` bounds a run: a longer one sets
`overflow` (and only its first `capacity` members are seen), as does a cell side smaller than R.

Axes: N agents, K neighbours, F values per agent, X slots of the extended layout.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from psairl_jax.envs.dense_search import pair_disp
from psairl_jax.envs.swarm import TORUS, EnvParams, materialise

GRID_SLOTS = 16  # candidates of each run looked at per pass of the cell-list search
GRID_BLOCK = 32  # consecutive (sorted) agents that share a pass count in the cell-list sums
GRID_CHUNKS = 4  # the (block, pass) work items of the cell-list sums are run in chunks of n_blocks / 4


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


def sort_by_cell(cell_id, n_cells: int):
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
    m = sum(
        jnp.concatenate([jnp.zeros((d,), jnp.int32), (packed[d:] == packed[:-d]).astype(jnp.int32)])
        for d in range(1, t)
    )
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
    order, sorted_id = sort_by_cell(cxy[:, 0] * g + cxy[:, 1], g * g)
    counts = jnp.zeros((g * g,), jnp.int32).at[sorted_id].add(1, indices_are_sorted=True)
    start = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(counts, dtype=jnp.int32)])
    cx, cy = sorted_id // g, sorted_id % g  # [N] cell of each sorted agent
    cols = cx[:, None] + jnp.arange(-1, 2, dtype=jnp.int32)[None, :]  # [N, 3] neighbouring columns
    rows_y = cy[:, None]
    if boundary == TORUS:
        grid_counts = counts.reshape(g, g)
        extra = grid_counts[:, 0] + grid_counts[:, 1]
        col_base = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(extra, dtype=jnp.int32)[:-1]])
        col_len = start[g::g] - start[: g * g : g]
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


def unsort_rows(order, values):
    """values [N, ...] in sorted order (row p is agent order[p]) -> agent order."""
    return jnp.zeros_like(values).at[order].set(values, unique_indices=True)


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
        _, _, d2 = pair_disp(xi, yi, ext_x[src], ext_y[src], params.world_size, boundary)
        near = (q < tot) & (d2 <= r2) & live[:, None, None]
        parts = [jnp.where(near, e[src], 0.0) for e in ext_v]
        sums = jax.lax.reduce(
            parts, [jnp.zeros((), values.dtype)] * f, lambda a, z: [u + v for u, v in zip(a, z, strict=True)], (2,)
        )
        return t + 1, acc.at[rows].add(jnp.stack(sums, -1), mode="drop")

    init = (jnp.int32(0), jnp.zeros((n_blocks * GRID_BLOCK, f), values.dtype))
    _, acc = jax.lax.while_loop(lambda c: c[0] * chunk < total, body, init)
    return unsort_rows(cl.order, acc[:n]), cl.overflow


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
        _, _, d2 = pair_disp(xi, yi, _windows(ext_x, lo), _windows(ext_y, lo), params.world_size, boundary)
        d2 = jnp.where((offset + slots < span) & (d2 <= r2) & (j != me), d2, jnp.inf).reshape(n, -1)
        all_d2 = jnp.concatenate([best_d2, d2], axis=-1)
        all_idx = jnp.concatenate([best_idx, j.reshape(n, -1)], axis=-1)
        neg, slot = jax.lax.top_k(-all_d2, k)
        return t + 1, -neg, jnp.take_along_axis(all_idx, slot, axis=-1)

    init = (jnp.int32(0), jnp.full((n, k), jnp.inf, pos.dtype), jnp.full((n, k), n, jnp.int32))
    limit = jnp.max(cl.runs_len)
    _, best_d2, best_idx = jax.lax.while_loop(lambda c: c[0] * GRID_SLOTS < limit, body, init)
    return unsort_rows(cl.order, jnp.where(jnp.isfinite(best_d2), best_idx, n)), cl.overflow
