"""Shared swarm physics: state and parameter pytrees, unicycle kinematics (eq. 10), boundaries.

Axes: N agents. Angles are radians wrapped to [-pi, pi).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

WALLS = "walls"
TORUS = "torus"
BOUNDARIES = (WALLS, TORUS)


@struct.dataclass
class EnvState:
    """Physical state of one swarm.

    pos [N, 2] positions; heading [N] phi; speed [N] last applied v; omega [N] last applied
    angular velocity; t [] int32 steps since the last reset.
    """

    pos: jax.Array
    heading: jax.Array
    speed: jax.Array
    omega: jax.Array
    t: jax.Array


@struct.dataclass
class EnvParams:
    """Traced physical parameters: every leaf may be batched with vmap.

    world_size: side L of the square world [0, L]^2.
    radius: observation radius R (Vicsek: the interaction radius).
    v_max, omega_max: action box [0, v_max] x [-omega_max, omega_max].
    dt: duration of one environment step (split into the env's static number of sub-steps).
    noise: Vicsek angular noise eta (uniform in [-eta/2, eta/2]); unused by rendezvous.
    action_cost: weight of the action penalty in the rendezvous reward.
    init_margin: start positions are uniform in [margin, L - margin]^2.
    init_speed: speed an agent has at reset (shown in observations before its first action).
    """

    world_size: jax.Array | float = 1.0
    radius: jax.Array | float = 0.3
    v_max: jax.Array | float = 0.03
    omega_max: jax.Array | float = jnp.pi
    dt: jax.Array | float = 1.0
    noise: jax.Array | float = 0.3
    action_cost: jax.Array | float = 0.0
    init_margin: jax.Array | float = 0.0
    init_speed: jax.Array | float = 0.0


def materialise(x: jax.Array) -> jax.Array:
    """x itself, computed once into memory before the gathers and broadcasts that read it.

    XLA on CPU fuses cheap elementwise producers (sin, cos, the kinematics, distance keys) into
    every gather or broadcast that reads them, so each gathered element or agent pair would
    recompute them (optimization_barrier is dropped before fusion on CPU). A dynamic slice at a
    run-time offset that is always 0 (max(min(0, v), 0) of x's first element v, which XLA does
    not fold) out of a concatenation makes XLA store x once. (An offset that is not batched under
    vmap measured slower: XLA then fuses the slice and the store away.) x [N, ...], N >= 1.
    """
    v = jax.lax.convert_element_type(x.reshape(-1)[0], jnp.int32)
    zero = jnp.maximum(jnp.minimum(jnp.int32(0), v), 0)
    return jax.lax.dynamic_slice_in_dim(jnp.concatenate([x, x[:1]], axis=0), zero, x.shape[0], axis=0)


def _floor_mod(x: jax.Array, period) -> jax.Array:
    """x mod period in [0, period), via floor (cheaper than fmod on CPU), rounding-safe."""
    r = x - period * jnp.floor(x / period)
    r = jnp.where(r >= period, r - period, r)
    return jnp.where(r < 0, r + period, r)


def wrap_angle(a: jax.Array) -> jax.Array:
    """Wrap angles to [-pi, pi)."""
    return _floor_mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def min_image(d: jax.Array, world_size, boundary: str) -> jax.Array:
    """Displacements [..., 2] under the boundary's geometry (minimum image on the torus)."""
    if boundary == TORUS:
        return d - world_size * jnp.round(d / world_size)
    return d


def clip_action(action: jax.Array, params: EnvParams) -> jax.Array:
    """Clip actions [N, 2] = (v, omega) to [0, v_max] x [-omega_max, omega_max]."""
    v = jnp.clip(action[..., 0], 0.0, params.v_max)
    w = jnp.clip(action[..., 1], -params.omega_max, params.omega_max)
    return jnp.stack([v, w], axis=-1)


def confine(pos: jax.Array, world_size, boundary: str) -> jax.Array:
    """Apply the boundary to positions [N, 2]: clip to the walls or wrap around the torus."""
    if boundary == TORUS:
        return _floor_mod(pos, world_size)
    return jnp.clip(pos, 0.0, world_size)


def integrate(pos, heading, action, params: EnvParams, n_substeps: int, boundary: str):
    """Unicycle kinematics (eq. 10) with `n_substeps` semi-implicit Euler sub-steps.

    Each sub-step of length h = dt / n_substeps first turns, then moves along the new heading:
        phi <- phi + omega h;  x <- x + v cos(phi) h;  y <- y + v sin(phi) h
    so with one sub-step a Vicsek update (new heading, then move) is reproduced exactly.
    Walls clip the position after every sub-step; the torus wraps once at the end (the same
    point, as wrapping commutes with moving). The headings of the sub-steps are reached by
    rotating (cos phi, sin phi) by omega h, so one step costs two sin/cos pairs.

    pos [N, 2], heading [N], action [N, 2] already clipped. Returns (pos [N, 2], heading [N]).
    """
    h = params.dt / n_substeps
    ds, turn = action[:, 0] * h, action[:, 1] * h  # [N] distance and turn per sub-step
    first = heading + turn
    c, s = jnp.cos(first), jnp.sin(first)
    x, y = pos[:, 0], pos[:, 1]
    if n_substeps == 1:
        x, y = x + ds * c, y + ds * s
    else:
        cr, sr = jnp.cos(turn), jnp.sin(turn)

        def sub(carry, _):
            x, y, c, s = carry
            x, y = x + ds * c, y + ds * s
            if boundary != TORUS:
                x, y = jnp.clip(x, 0.0, params.world_size), jnp.clip(y, 0.0, params.world_size)
            return (x, y, c * cr - s * sr, s * cr + c * sr), None

        # a rolled loop: unrolled, XLA recomputes the whole rotation chain for x and again for y
        (x, y, _, _), _ = jax.lax.scan(sub, (x, y, c, s), None, length=n_substeps)
    pos = confine(jnp.stack([x, y], axis=-1), params.world_size, boundary)
    return pos, wrap_angle(heading + turn * n_substeps)


def order_parameter(heading: jax.Array) -> jax.Array:
    """Eq. 13: |mean unit heading| in [0, 1] for headings [N] (constant speeds)."""
    return jnp.linalg.norm(jnp.mean(jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1), axis=0))


def wall_features(pos, heading, world_size) -> jax.Array:
    """Own wall features [N, 3]: distance to the nearest wall / (L/2), and (cos, sin) of its bearing.

    The bearing is the direction of the nearest wall's outward normal relative to the heading.
    """
    gaps = jnp.stack([pos[:, 0], world_size - pos[:, 0], pos[:, 1], world_size - pos[:, 1]], -1)
    normals = jnp.array([jnp.pi, 0.0, -jnp.pi / 2, jnp.pi / 2])
    nearest = jnp.argmin(gaps, axis=-1)
    rel = normals[nearest] - heading
    dist = jnp.min(gaps, axis=-1) / (0.5 * world_size)
    return jnp.stack([dist, jnp.cos(rel), jnp.sin(rel)], axis=-1)
