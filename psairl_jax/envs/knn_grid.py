"""The K-nearest grid: K nearest neighbours from nearby cells outward, at a cost independent of R.

A grid sized for K neighbours at the swarm's density, not for R (between walls it spans the
agents' bounding square). Each agent takes the K nearest of the 5 x 5 cells around its own and
keeps them when that is provably the whole swarm's answer (every agent outside the block is
farther than the K-th found, or than R; no distance ties); the few others look further out, then
get the dense search's rows. So the work per agent is a block's occupancy whatever R, and the
answer is the dense one exactly (see `knn_nearest`). It finds neighbours only.

Axes: N agents, B agents of a block, S candidates per agent, K neighbours.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from psairl_jax.envs.cell_list import sort_by_cell, unsort_rows
from psairl_jax.envs.dense_search import dense_neighbour_rows, over_row_blocks, pair_disp
from psairl_jax.envs.swarm import TORUS, EnvParams

KNN_REACH = 2  # the K-nearest search first reads the (2 * 2 + 1)^2 cells around each agent's cell,
KNN_SPREAD = 1.5  # ... cells of side min(R, 1.5 r_K) / KNN_REACH (r_K: radius of K agents at mean density)
KNN_FAR_REACH = 5  # agents without a certain answer then read (2 * 5 + 1)^2 cells,
KNN_CHUNK = 256  # ... this many at a time
KNN_DENSE_CHUNK = 32  # agents still without one get the dense search, this many rows at a time
KNN_BLOCK = 2048  # sorted agents per block of the first search (so a block's candidates stay in cache)
KNN_EPS = 2.0**-18  # relative rounding margin on the distance to a block's edge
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
    order, sorted_id = sort_by_cell(cxy[:, 0] * g + cxy[:, 1], g * g)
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


def block_runs(gr: KnnGrid, cell, boundary: str, cells: int, reach: int):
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


def block_search(gr: KnnGrid, rows, params: EnvParams, boundary: str, cells: int, reach: int, k: int):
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
    lo, length = block_runs(gr, cell, boundary, g, reach)
    ends = jnp.cumsum(length, axis=-1)
    shift = lo - (ends - length)  # slot q of run r is ext[q + shift_r]
    q = jnp.arange(slots, dtype=jnp.int32)
    src = q + shift[:, :1]
    for r in range(1, 2 * reach + 1):
        src = jnp.where(q >= ends[:, r - 1 : r], q + shift[:, r : r + 1], src)
    cand = gr.ext[jnp.clip(src, 0, gr.ext.shape[0] - 1)]  # [B, S, 3]
    j = jax.lax.bitcast_convert_type(cand[..., 2], jnp.int32) & ~_J_BITS
    _, _, d2 = pair_disp(own[:, 0:1], own[:, 1:2], cand[..., 0], cand[..., 1], params.world_size, boundary)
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

    1. Every agent reads the (2 KNN_REACH + 1)^2 cells around its own (`block_search`), in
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
    first = lambda rows: block_search(gr, rows, params, boundary, cells, KNN_REACH, k)
    best, sure = over_row_blocks(first, n, KNN_BLOCK)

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

    far = lambda rows: block_search(gr, rows, params, boundary, cells, KNN_FAR_REACH, k)
    best, left = again(best, ~sure, far, KNN_CHUNK)
    dense_rows = dense_neighbour_rows(pos, params, boundary, k)
    exact = lambda rows: (dense_rows(gr.order[rows]), jnp.ones(rows.shape, bool))
    best, _ = again(best, left, exact, KNN_DENSE_CHUNK)
    return unsort_rows(gr.order, best), jnp.zeros((), bool)
