"""Neighbour search and the observation features of appendix A (eq. 14).

Three searches give the same answers (dense and knn: identical, ties included; grid: up to the order
of exact distance ties), each in a module of its own; this one picks one (`choose_method`), runs
it (`nearest_neighbours`, `neighbour_sums`) and computes the features (`neighbour_features`):
- dense (`dense_search`): every agent is a candidate of every agent, O(N^2) work; fastest for
  small N. Above `DENSE_BLOCK` agents the rows are processed in blocks so memory stays
  O(N * DENSE_BLOCK). With few candidates the K nearest are picked by ranks, else by top_k.
- grid (`cell_list`): agents binned into cells of side >= R and sorted by cell, each agent's
  3 x 3 block read as three contiguous runs; the work follows the real occupancy and is never
  truncated at the default capacity, N (a smaller one, or a cell side below R, possible when the
  world size is vmapped away from the value the grid was built for, sets `overflow`).
- knn (`knn_grid`): K nearest from nearby cells outward on a grid sized for K neighbours at the
  swarm's density, exactly the dense answer at a cost independent of R. It finds neighbours
  only; sums over R use the cell list (or dense when it does not fit).

Every name of those modules that was defined here before the split is still importable from here.
Distances are compared as squared distances: agent j is visible to i when |p_j - p_i|^2 <= R^2.
Axes: N agents, M candidates per agent, K neighbours, F values per agent.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from psairl_jax.envs.cell_list import (  # noqa: F401  (re-exported: every name keeps its import path)
    GRID_BLOCK,
    GRID_CHUNKS,
    GRID_SLOTS,
    CellList,
    build_cells,
    grid_nearest,
    grid_sums,
    sort_by_cell,
    unsort_rows,
)
from psairl_jax.envs.dense_search import (  # noqa: F401  (re-exported)
    DENSE_BLOCK,
    RANK_MAX_CANDIDATES,
    dense_nearest,
    dense_neighbour_rows,
    dense_sums,
    over_row_blocks,
    pair_disp,
    select_by_rank,
    select_rows,
    wrap_once,
)
from psairl_jax.envs.knn_grid import (  # noqa: F401  (re-exported)
    KNN_BLOCK,
    KNN_CHUNK,
    KNN_DENSE_CHUNK,
    KNN_EPS,
    KNN_FAR_REACH,
    KNN_REACH,
    KNN_SPREAD,
    KnnGrid,
    block_runs,
    block_search,
    build_knn_grid,
    knn_grid_side,
    knn_nearest,
    knn_slots,
)
from psairl_jax.envs.swarm import EnvParams, materialise

DENSE = "dense"
GRID = "grid"
KNN = "knn"
AUTO = "auto"
METHODS = (AUTO, DENSE, GRID, KNN)
DENSE_MAX_AGENTS = 256  # above this, auto picks the cell list (when the world is wide enough)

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
        raise ValueError(f"the grid search needs at least 3 cells per side of width >= R, but the world fits {cells}")
    return method


# --- dispatch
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
    dx, dy, d2 = pair_disp(pos[:, None, 0], pos[:, None, 1], other[..., 0], other[..., 1], params.world_size, boundary)
    disp = jnp.where(valid[..., None], jnp.stack([dx, dy], -1), 0.0)
    dist = jnp.where(valid, jnp.sqrt(d2), jnp.inf)
    return idx, disp, dist, valid, overflow


def neighbour_sums(pos, values, params: EnvParams, boundary: str, method: str, cells: int, capacity: int):
    """(sums [N, F], overflow []): values [N, F] summed over each agent's radius, itself included."""
    pos, values = materialise(pos), materialise(values)
    if method == GRID or (method == KNN and cells >= 3):  # sums over R: the K-nearest grid does not apply
        return grid_sums(pos, values, params, boundary, cells, capacity)
    return dense_sums(pos, values, params, boundary), jnp.zeros((), bool)


# --- eq. 14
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
