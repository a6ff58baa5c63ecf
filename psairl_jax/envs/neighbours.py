"""Neighbour search and the observation features of appendix A (eq. 14).

Two searches return the same candidate structure, so everything downstream is shared:
- dense: every agent is a candidate of every agent, O(N^2) memory; fastest for small N;
- grid (cell list): agents are binned into G x G cells of side >= R; an agent's candidates are
  the members of its 3 x 3 block of cells, at most `capacity` per cell. A cell holding more
  agents than `capacity` sets the `overflow` flag (never dropped silently), as does a cell side
  smaller than R (possible when the world size is vmapped away from the value the grid was
  built for).

Axes: N agents, M candidates per agent, K neighbours.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from psairl_jax.envs.swarm import TORUS, EnvParams, min_image

DENSE = "dense"
GRID = "grid"
AUTO = "auto"
METHODS = (AUTO, DENSE, GRID)
DENSE_MAX_AGENTS = 256  # above this, auto picks the cell list (when the world is wide enough)

NEIGHBOUR_FEATURES = 8  # [d/R, cos phi_ij, sin phi_ij, cos theta_ij, sin theta_ij, dvx, dvy, valid]


class Candidates(NamedTuple):
    """Candidate neighbours of every agent.

    idx [N, M] int32 agent indices (N marks an empty slot); disp [N, M, 2] displacement
    p_j - p_i (minimum image); dist [N, M]; real [N, M] bool: a real, non-empty slot
    (self included); overflow [] bool.
    """

    idx: jax.Array
    disp: jax.Array
    dist: jax.Array
    real: jax.Array
    overflow: jax.Array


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


def dense_candidates(pos: jax.Array, params: EnvParams, boundary: str) -> Candidates:
    """All agents as candidates of all agents. pos [N, 2]."""
    n = pos.shape[0]
    disp = min_image(pos[None, :, :] - pos[:, None, :], params.world_size, boundary)
    dist = jnp.linalg.norm(disp, axis=-1)
    idx = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (n, n))
    return Candidates(idx, disp, dist, jnp.ones((n, n), bool), jnp.zeros((), bool))


def grid_candidates(pos, params: EnvParams, boundary: str, cells: int, capacity: int) -> Candidates:
    """Cell-list candidates: the members of the 3 x 3 cells around each agent. pos [N, 2]."""
    n = pos.shape[0]
    side = params.world_size / cells
    cell_xy = jnp.clip(jnp.floor(pos / side).astype(jnp.int32), 0, cells - 1)  # [N, 2]
    cell_id = cell_xy[:, 0] * cells + cell_xy[:, 1]
    order = jnp.argsort(cell_id)
    sorted_ids = cell_id[order]
    all_cells = jnp.arange(cells * cells, dtype=jnp.int32)
    start = jnp.searchsorted(sorted_ids, all_cells, side="left")
    count = jnp.searchsorted(sorted_ids, all_cells, side="right") - start
    slot = jnp.arange(capacity)
    table = jnp.where(
        slot[None, :] < count[:, None],
        order[jnp.clip(start[:, None] + slot[None, :], 0, n - 1)],
        n,
    ).astype(jnp.int32)  # [G*G, C], N marks empty
    overflow = jnp.any(count > capacity) | (side < params.radius)

    offsets = jnp.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], jnp.int32)  # [9, 2]
    nb = cell_xy[:, None, :] + offsets[None, :, :]  # [N, 9, 2]
    if boundary == TORUS:
        inside = jnp.ones(nb.shape[:2], bool)
        nb = jnp.mod(nb, cells)
    else:
        inside = jnp.all((nb >= 0) & (nb < cells), axis=-1)
        nb = jnp.clip(nb, 0, cells - 1)
    members = table[nb[..., 0] * cells + nb[..., 1]]  # [N, 9, C]
    members = jnp.where(inside[..., None], members, n).reshape(n, 9 * capacity)
    real = members < n
    other = pos[jnp.clip(members, 0, n - 1)]
    disp = min_image(other - pos[:, None, :], params.world_size, boundary)
    dist = jnp.where(real, jnp.linalg.norm(disp, axis=-1), jnp.inf)
    return Candidates(members, disp, dist, real, overflow)


def find_candidates(pos, params, boundary: str, method: str, cells: int, capacity: int) -> Candidates:
    """Dispatch on the (already resolved, static) search method."""
    if method == GRID:
        return grid_candidates(pos, params, boundary, cells, capacity)
    return dense_candidates(pos, params, boundary)


def within_radius(c: Candidates, radius) -> jax.Array:
    """[N, M] bool: real candidates (self included) within the radius."""
    return c.real & (c.dist <= radius)


def nearest(c: Candidates, radius, k: int):
    """The K nearest other agents within R, nearest first.

    Returns (idx [N, K] int32, disp [N, K, 2], dist [N, K], valid [N, K] bool); rows beyond the
    number of visible agents (including K > N - 1) are padding with valid = False.
    """
    n, m = c.idx.shape
    is_self = c.idx == jnp.arange(n, dtype=jnp.int32)[:, None]
    key = jnp.where(c.real & ~is_self, c.dist, jnp.inf)
    k_eff = min(k, m)
    neg, slot = jax.lax.top_k(-key, k_eff)
    dist = -neg
    idx = jnp.take_along_axis(c.idx, slot, axis=1)
    disp = jnp.take_along_axis(c.disp, slot[..., None], axis=1)
    valid = jnp.isfinite(dist) & (dist <= radius)
    if k_eff < k:
        pad = k - k_eff
        idx = jnp.pad(idx, ((0, 0), (0, pad)), constant_values=n)
        disp = jnp.pad(disp, ((0, 0), (0, pad), (0, 0)))
        dist = jnp.pad(dist, ((0, 0), (0, pad)), constant_values=jnp.inf)
        valid = jnp.pad(valid, ((0, 0), (0, pad)))
    return idx, disp, dist, valid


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
    Angles enter as (cos, sin) so the features are continuous.
    """
    n = heading.shape[0]
    j = jnp.clip(idx, 0, n - 1)
    phi_i = heading[:, None]
    phi_j = heading[j]
    bearing = jnp.arctan2(disp[..., 1], disp[..., 0]) - phi_i
    back = jnp.arctan2(-disp[..., 1], -disp[..., 0]) - phi_j
    vel = speed[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)  # [N, 2]
    dv = (vel[:, None, :] - vel[j]) / (2.0 * params.v_max)
    d = jnp.where(valid, dist, 0.0) / params.radius
    feats = jnp.concatenate(
        [
            d[..., None],
            jnp.cos(bearing)[..., None],
            jnp.sin(bearing)[..., None],
            jnp.cos(back)[..., None],
            jnp.sin(back)[..., None],
            dv,
            jnp.ones_like(d)[..., None],
        ],
        axis=-1,
    )
    return jnp.where(valid[..., None], feats, 0.0)
