"""A bounded arena matched to tracked data: a convex polygonal tank, reset from real frames.

Geometry. The arena is a convex polygon, counter-clockwise, built by `arena_polygon`:
- with idtracker.ai ``setup_points['border']`` (a hand-clicked outline of the tank), the convex hull
  of those points (a tank outline is convex in practice; taking the hull makes the inside test and
  the projection exact and cheap, and removes any clicking order or small dents);
- otherwise the bounding box of the data, widened by `margin` (default 5 % of its larger side).
Agents are kept inside: after every kinematic sub-step a position outside the polygon is moved to
the nearest border point, then `EDGE_MARGIN` toward the centroid (so it is strictly inside).

Kinematics and observations are those of the simulated swarms (envs/swarm.py, neighbours.py): the
unicycle turns first, then moves (semi-implicit Euler, `n_substeps` sub-steps, default 1 so that a
data action from tracks.tracks_to_kinematics reproduces the next frame exactly); K neighbour rows
of eq. 14 features (padding when N - 1 < K), then own features
    (v / v_max, omega / omega_max, d_wall / wall_scale, cos beta, sin beta)
where d_wall is the distance to the nearest border point and beta its bearing relative to the
agent's heading (the square arena's wall features, with the nearest border point in place of the
nearest wall). The observation radius R defaults to the polygon's diameter, so every agent is
visible and the K neighbours are the K nearest (topological neighbourhood).

Reset draws one of the start frames carried in the parameters (``starts`` [F, N, 5] =
(x, y, phi, v, omega) of real frames: positions, headings, speeds and turning rates from the
kinematics), so rollouts begin in real configurations; swap ``starts`` (e.g. training frames for
training, held-out frames for evaluation) without rebuilding the env.

The expert is a Vicsek-style rule with fitted parameters (tracks_pipeline.fit_vicsek): speed
``expert_speed``; the desired direction is the mean heading of the agents within ``align_radius``
(self included), reflected off the border when the agent is closer to it than ``wall_range`` and
heading outward; each step the heading turns ``align_rate`` of the way to it (1: the classic Vicsek
update, eq. 12) plus noise xi ~ U[-noise/2, noise/2] (omega then clipped to omega_max).
There is no true reward: `reward` gives every agent the order parameter (eq. 13), for diagnostics.

Units are those of the data (body lengths and seconds after tracks.clean_tracks); dt is the time
between the (subsampled) frames. Axes: N agents, P polygon vertices, F start frames, T time.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from psairl_jax.envs import neighbours as nb
from psairl_jax.envs.base import SwarmEnv
from psairl_jax.envs.swarm import WALLS, EnvParams, EnvState, clip_action, order_parameter, wrap_angle

EDGE_MARGIN = 1e-3  # how far inside the border a projected agent is put (data units)
START_FEATURES = 5  # (x, y, phi, v, omega) per agent in a start frame


@struct.dataclass
class ArenaParams(EnvParams):
    """EnvParams plus the arena's data (all traced leaves, so params can be swapped or vmapped).

    border [P, 2]: convex polygon, counter-clockwise, P >= 3. starts [F, N, 5]: start frames
    (x, y, phi, v, omega). wall_scale: divides the wall distance (the centroid's distance to the
    border, about the tank's radius). align_radius, align_rate, wall_range, expert_speed (and
    EnvParams.noise): the fitted Vicsek rule. Of the inherited fields: radius = observation radius
    R, v_max and omega_max the action box, dt the step; world_size holds the polygon's diameter.
    """

    border: jax.Array | None = None
    starts: jax.Array | None = None
    wall_scale: jax.Array | float = 1.0
    align_radius: jax.Array | float = 1.0
    align_rate: jax.Array | float = 1.0
    wall_range: jax.Array | float = 0.0
    expert_speed: jax.Array | float = 1.0


ARENA_SCALARS = ("wall_scale", "align_radius", "align_rate", "wall_range", "expert_speed")


# --------------------------------------------------------------------------------------------------
# Polygon geometry (numpy, built once on the host)
# --------------------------------------------------------------------------------------------------


def convex_hull(points) -> np.ndarray:
    """Convex hull of points [M, 2] (Andrew's monotone chain): vertices [H, 2], counter-clockwise.

    Collinear points are dropped. Raises ValueError when the points do not span an area.
    """
    p = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 2), axis=0)  # sorted by x, then y
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 3:
        raise ValueError(f"a polygon needs at least 3 distinct points, got {len(p)}")

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def chain(pts):
        out: list = []
        for q in pts:
            while len(out) >= 2 and cross(out[-2], out[-1], q) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = chain(p), chain(p[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    if len(hull) < 3:
        raise ValueError("the points are collinear and enclose no area")
    return hull


def polygon_area(poly) -> float:
    """Signed area of polygon [P, 2] (> 0 when counter-clockwise)."""
    x, y = np.asarray(poly, dtype=np.float64).T
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def arena_polygon(setup_points, positions, margin: float | None = None) -> tuple[np.ndarray, str]:
    """The arena polygon [P, 2] (convex, counter-clockwise) and how it was made.

    setup_points: {name: [P, 2]} or None; positions [..., 2] data positions (NaN ignored) for the
    fallback: their bounding box widened by `margin` on every side (default 5 % of its larger side).
    Returns (polygon, "border" | "bounding_box").
    """
    if setup_points and "border" in setup_points:
        try:
            return convex_hull(setup_points["border"]), "border"
        except ValueError:
            pass  # a degenerate border: fall back to the data's extent
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        raise ValueError("no finite positions to bound the arena")
    lo, hi = p.min(axis=0), p.max(axis=0)
    extent = float(np.max(hi - lo))
    m = 0.05 * max(extent, 1e-6) if margin is None else float(margin)
    lo, hi = lo - m, hi + m
    hi = np.maximum(hi, lo + 1e-6)  # a swarm that never moved still gets a (tiny) box
    box = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return box, "bounding_box"


# --------------------------------------------------------------------------------------------------
# Polygon geometry (jnp, inside the step)
# --------------------------------------------------------------------------------------------------


def nearest_border_point(pos: jax.Array, border: jax.Array):
    """Nearest point of the polygon's boundary to each position.

    pos [N, 2], border [P, 2]. Returns (q [N, 2] nearest boundary points, dist [N], edge [N] int32
    index of the edge (border[e] -> border[e + 1]) they lie on).
    """
    a = border
    b = jnp.roll(border, -1, axis=0)
    e = b - a  # [P, 2]
    len2 = jnp.maximum(jnp.sum(e * e, axis=-1), 1e-30)
    rel = pos[:, None, :] - a[None]  # [N, P, 2]
    t = jnp.clip(jnp.sum(rel * e[None], axis=-1) / len2[None], 0.0, 1.0)  # [N, P]
    q = a[None] + t[..., None] * e[None]  # [N, P, 2]
    d2 = jnp.sum((pos[:, None, :] - q) ** 2, axis=-1)
    edge = jnp.argmin(d2, axis=-1).astype(jnp.int32)
    qn = jnp.take_along_axis(q, edge[:, None, None], axis=1)[:, 0]
    return qn, jnp.sqrt(jnp.take_along_axis(d2, edge[:, None], axis=1)[:, 0]), edge


def inside(pos: jax.Array, border: jax.Array) -> jax.Array:
    """[N] bool: pos [N, 2] lies in the closed convex counter-clockwise polygon border [P, 2]."""
    a = border
    e = jnp.roll(border, -1, axis=0) - a
    rel = pos[:, None, :] - a[None]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]  # >= 0 left of (inside) each edge
    return jnp.all(cross >= 0.0, axis=-1)


def project_inside(pos: jax.Array, border: jax.Array, margin: float = EDGE_MARGIN) -> jax.Array:
    """Positions [N, 2] with every one outside the polygon moved just inside its nearest border point."""
    q, _, _ = nearest_border_point(pos, border)
    centre = jnp.mean(border, axis=0)
    to_c = centre[None] - q
    step = to_c * (margin / jnp.maximum(jnp.linalg.norm(to_c, axis=-1, keepdims=True), 1e-12))
    return jnp.where(inside(pos, border)[:, None], pos, q + step)


def border_features(pos: jax.Array, heading: jax.Array, border: jax.Array, scale) -> jax.Array:
    """Own wall features [N, 3]: distance to the nearest border point / scale, (cos, sin) of its bearing.

    The bearing is the direction from the agent to that point relative to its heading; on the
    border itself (distance 0) the nearest edge's outward normal stands in for it.
    """
    q, dist, edge = nearest_border_point(pos, border)
    e = jnp.roll(border, -1, axis=0) - border
    outward = jnp.stack([e[:, 1], -e[:, 0]], axis=-1)[edge]  # right of a CCW edge = outside
    d = q - pos
    d = jnp.where((dist > 1e-9)[:, None], d, outward)
    rel = jnp.arctan2(d[:, 1], d[:, 0]) - heading
    return jnp.stack([dist / scale, jnp.cos(rel), jnp.sin(rel)], axis=-1)


# --------------------------------------------------------------------------------------------------
# The environment
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Arena(SwarmEnv):
    """The tracked-data arena (see the module docstring). Static: N, K, sub-steps, episode length.

    Only the dense neighbour search is used (tracked groups are small); obs_size = 8 K + 5.
    """

    n_substeps: int = 1
    max_steps: int = 40
    boundary: str = WALLS
    neighbour_method: str = nb.DENSE
    name: str = "arena"

    def default_params(self) -> ArenaParams:
        raise NotImplementedError("the arena's parameters come from data: use make_arena(border, starts, ...)")

    # --- state ---------------------------------------------------------------------------------
    @staticmethod
    def state_from_array(s: jax.Array, t=0) -> EnvState:
        """EnvState from one frame s [N, 5] = (x, y, phi, v, omega)."""
        return EnvState(s[:, :2], s[:, 2], s[:, 3], s[:, 4], jnp.asarray(t, jnp.int32))

    def init_state(self, key, params: ArenaParams) -> EnvState:
        """A uniformly drawn start frame of params.starts [F, N, 5]."""
        i = jax.random.randint(key, (), 0, params.starts.shape[0])
        return self.state_from_array(params.starts[i])

    # --- physics -------------------------------------------------------------------------------
    def dynamics(self, state: EnvState, action: jax.Array, params: ArenaParams) -> EnvState:
        """Clip the action [N, 2]; `n_substeps` turn-then-move sub-steps, each projected back inside."""
        a = clip_action(action, params)
        h = params.dt / self.n_substeps
        ds, turn = a[:, 0] * h, a[:, 1] * h

        def sub(carry, _):
            pos, phi = carry
            phi = phi + turn
            pos = pos + ds[:, None] * jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)
            return (project_inside(pos, params.border), phi), None

        (pos, phi), _ = jax.lax.scan(sub, (state.pos, state.heading), None, length=self.n_substeps)
        return EnvState(pos, wrap_angle(phi), a[:, 0], a[:, 1], state.t + 1)

    # --- observations --------------------------------------------------------------------------
    def observe_with_overflow(self, state: EnvState, params: ArenaParams):
        idx, disp, dist, valid, overflow = self.nearest(state, params)
        feats = nb.neighbour_features(state.heading, state.speed, idx, disp, dist, valid, params)
        own = jnp.stack([state.speed / params.v_max, state.omega / params.omega_max], axis=-1)
        walls = border_features(state.pos, state.heading, params.border, params.wall_scale)
        obs = jnp.concatenate([feats.reshape(self.n_agents, -1), own, walls], axis=-1)
        return obs, overflow

    def observe_frames(self, frames: jax.Array, params: ArenaParams) -> jax.Array:
        """Observations [T, N, D] of data frames [T, N, 5] = (x, y, phi, v, omega).

        v and omega are clipped to the action box first, as they would be in the env.
        """
        v = jnp.clip(frames[..., 3], 0.0, params.v_max)
        w = jnp.clip(frames[..., 4], -params.omega_max, params.omega_max)
        f = jnp.concatenate([frames[..., :3], v[..., None], w[..., None]], axis=-1)
        return jax.vmap(lambda s: self.observe(self.state_from_array(s), params))(f)

    # --- scenario hooks ------------------------------------------------------------------------
    def reward(self, state: EnvState, action: jax.Array, params: ArenaParams) -> jax.Array:
        """No true reward: the order parameter (eq. 13) for every agent, as a diagnostic."""
        del action, params
        return jnp.full((self.n_agents,), order_parameter(state.heading))

    def expert_action(self, key, state: EnvState, params: ArenaParams) -> jax.Array:
        """Fitted Vicsek rule [N, 2] (module docstring): align within align_radius, reflect off near walls."""
        unit = jnp.stack([jnp.cos(state.heading), jnp.sin(state.heading)], axis=-1)
        d = state.pos[:, None, :] - state.pos[None, :, :]
        near = jnp.sum(d * d, axis=-1) <= params.align_radius**2  # [N, N], self included
        sums = near.astype(unit.dtype) @ unit
        u = sums / jnp.maximum(jnp.linalg.norm(sums, axis=-1, keepdims=True), 1e-12)
        q, dist, _ = nearest_border_point(state.pos, params.border)
        out = (q - state.pos) / jnp.maximum(dist, 1e-12)[:, None]  # toward the nearest border point
        toward = jnp.sum(u * out, axis=-1)
        reflect = (dist < params.wall_range) & (toward > 0)
        u = jnp.where(reflect[:, None], u - 2.0 * toward[:, None] * out, u)
        turn = wrap_angle(jnp.arctan2(u[:, 1], u[:, 0]) - state.heading)
        xi = jax.random.uniform(key, (self.n_agents,), minval=-0.5, maxval=0.5) * params.noise
        w = (params.align_rate * turn + xi) / params.dt
        v = jnp.full((self.n_agents,), params.expert_speed)
        return jnp.stack([v, w], axis=-1)


@jax.jit
def _prepare_starts(pos, border):
    """(start positions [F, N, 2] moved inside, the centroid's distance to the border)."""
    centre = jnp.mean(border, axis=0, keepdims=True)
    return jax.vmap(project_inside, (0, None))(pos, border), nearest_border_point(centre, border)[1][0]


def make_arena(
    border,
    starts,
    *,
    dt: float,
    v_max: float,
    omega_max: float,
    n_neighbours: int = 10,
    max_steps: int = 40,
    n_substeps: int = 1,
    radius: float | None = None,
    align_radius: float | None = None,
    align_rate: float = 1.0,
    wall_range: float = 0.0,
    noise: float = 0.5,
    expert_speed: float | None = None,
) -> tuple[Arena, ArenaParams]:
    """Build the arena env and its parameters.

    border [P, 2]: polygon vertices (made convex and counter-clockwise here); starts [F, N, 5]
    (x, y, phi, v, omega) start frames, positions moved inside the polygon. radius (observation R)
    defaults to the polygon's diameter, align_radius to R, expert_speed to v_max / 2.
    Raises ValueError (one sentence) for values out of range.
    """
    poly = convex_hull(border)
    s = np.asarray(starts, dtype=np.float32)
    if s.ndim != 3 or s.shape[-1] != START_FEATURES or s.shape[0] < 1 or s.shape[1] < 2:
        raise ValueError(f"starts must have shape [F >= 1, N >= 2, 5], got {s.shape}")
    if not np.isfinite(s).all():
        raise ValueError("start frames must be finite")
    for name, value in (("dt", dt), ("v_max", v_max), ("omega_max", omega_max)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value}")
    for name, value in (("n_neighbours", n_neighbours), ("max_steps", max_steps), ("n_substeps", n_substeps)):
        if int(value) < 1:
            raise ValueError(f"{name} must be at least 1, got {value}")
    diameter = float(np.max(np.linalg.norm(poly[:, None] - poly[None], axis=-1)))
    border_j = jnp.asarray(poly, jnp.float32)
    pos, wall_scale = _prepare_starts(jnp.asarray(s[..., :2]), border_j)
    s = np.concatenate([np.asarray(pos), s[..., 2:]], axis=-1).astype(np.float32)
    wall_scale = float(wall_scale)
    r = diameter if radius is None else float(radius)
    env = Arena(
        n_agents=int(s.shape[1]),
        n_neighbours=int(n_neighbours),
        max_steps=int(max_steps),
        n_substeps=int(n_substeps),
        cell_capacity=int(s.shape[1]),
    )
    params = ArenaParams(
        world_size=diameter,
        radius=r,
        v_max=float(v_max),
        omega_max=float(omega_max),
        dt=float(dt),
        noise=float(noise),
        action_cost=0.0,
        init_margin=0.0,
        init_speed=0.0,
        border=border_j,
        starts=jnp.asarray(s),
        wall_scale=max(wall_scale, 1e-6),
        align_radius=r if align_radius is None else float(align_radius),
        align_rate=float(align_rate),
        wall_range=float(wall_range),
        expert_speed=0.5 * float(v_max) if expert_speed is None else float(expert_speed),
    )
    return env, params


def scalar_params(params: ArenaParams) -> dict:
    """The scalar parameters of an arena as plain floats (for JSON and demonstration metadata)."""
    names = [f.name for f in dataclasses.fields(EnvParams)] + list(ARENA_SCALARS)
    return {k: float(getattr(params, k)) for k in names}
