"""A reward a biologist can read: the learned reward against one neighbour's distance and bearing.

    obs = one_neighbour_observations(env, params, distances, bearings)     # [2, D, B, obs_size]
    values = reward_grid(reward, obs, u)                                   # [2, D, B]
    zones = zone_profile(values, distances, bearings)                      # profiles and sign changes
    compare_radii(zones, {"repulsion": 1, "alignment": 4, "attraction": 10})

The focal animal sits at the centre of the tank heading along +x at the group's median speed, not
turning, with exactly one neighbour in view at distance d and bearing b (others out of reach), the
neighbour swimming parallel to it (same heading and speed) or antiparallel. The reward (a callable
of observations and the focal's normalised action) is evaluated on that grid. Three profiles
against distance, each averaged over the bearings, say what the reward prefers:
- attraction(d) = -d g / d d of the reward averaged over the two headings: > 0 where the reward
  grows as the neighbour comes closer (attraction), < 0 where it grows as it moves away (repulsion);
- alignment(d) = g(parallel) - g(antiparallel): > 0 where swimming the same way is preferred;
- preference(d) = g(d) - g at the largest distance (both headings): > 0 where the neighbour is wanted.
Each profile's sign changes (zero crossings, linearly interpolated) are the radii where the
preference changes: the repulsion radius is attraction's first - -> + crossing, the attraction
radius its next + -> - crossing, the alignment radius alignment's first + -> - crossing.
Axes: D distances, B bearings; H = 2 neighbour headings (parallel, antiparallel).
"""

from __future__ import annotations

import numpy as np

PARK = 100.0  # out-of-view agents wait this many arena diameters away (as tracks.data.park_absent)


def one_neighbour_observations(env, params, distances, bearings, speed: float | None = None) -> np.ndarray:
    """Arena observations [2, D, B, obs_size] of the focal animal (agent 0) with one neighbour (agent 1)
    at each distance [D] and bearing [B] (radians, + = to the left), parallel then antiparallel."""
    import jax
    import jax.numpy as jnp

    n = env.n_agents
    centre = np.asarray(params.border, np.float64).mean(axis=0)
    v = float(params.expert_speed if speed is None else speed)
    far = centre + PARK * float(params.world_size)

    def observe(d, b, psi):
        pos = jnp.broadcast_to(jnp.asarray(far, jnp.float32), (n, 2))
        pos = pos.at[0].set(jnp.asarray(centre, jnp.float32))
        pos = pos.at[1].set(jnp.asarray(centre, jnp.float32) + d * jnp.stack([jnp.cos(b), jnp.sin(b)]))
        heading = jnp.zeros(n).at[1].set(psi)
        frame = jnp.concatenate([pos, heading[:, None], jnp.full((n, 1), v), jnp.zeros((n, 1))], -1)
        return env.observe(env.state_from_array(frame), params)[0]

    grid = jax.vmap(jax.vmap(jax.vmap(observe, (None, 0, None)), (0, None, None)), (None, None, 0))
    d = jnp.asarray(distances, jnp.float32)
    b = jnp.asarray(bearings, jnp.float32)
    return np.asarray(jax.jit(grid)(d, b, jnp.array([0.0, np.pi], jnp.float32)))


def reward_grid(reward, obs, u) -> np.ndarray:
    """reward(obs [M, D_obs], u [M, 2]) -> [M] on obs [..., D_obs] with the focal's action u [2]."""
    o = np.asarray(obs, np.float32)
    flat = o.reshape(-1, o.shape[-1])
    vals = np.asarray(reward(flat, np.broadcast_to(np.asarray(u, np.float32), (flat.shape[0], 2))))
    return vals.reshape(o.shape[:-1])


def sign_changes(x, y, direction: int = 0) -> list[float]:
    """x where y [len(x)] changes sign, linearly interpolated (exact zeros count once); direction +1
    keeps the - -> + crossings only, -1 the + -> - ones, 0 both."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    out = []
    s = np.sign(y)
    last = None  # index of the last nonzero value
    for i in np.flatnonzero(s):
        if last is not None and s[i] != s[last] and direction in (0, int(s[i])):
            if i - last > 1:  # exact zeros in between: the first of them
                out.append(float(x[last + 1]))
            else:
                out.append(float(x[last] - y[last] * (x[i] - x[last]) / (y[i] - y[last])))
        last = i
    return out


def zone_profile(values, distances, bearings) -> dict:
    """Profiles over distance (see the module docstring) of values [2, D, B] and their sign changes."""
    v = np.asarray(values, np.float64)
    d = np.asarray(distances, np.float64)
    both = v.mean(axis=(0, 2))  # over headings too: the distance preference, whichever way it swims
    attraction = -np.gradient(both, d)
    alignment = (v[0] - v[1]).mean(axis=1)
    preference = both - both[-1]
    up, down = sign_changes(d, attraction, +1), sign_changes(d, attraction, -1)
    repulsion = up[0] if up else None
    later = [r for r in down if repulsion is None or r > repulsion]
    aligned = sign_changes(d, alignment, -1)
    return {
        "distances": d.tolist(),
        "bearings": np.asarray(bearings, np.float64).tolist(),
        "attraction": attraction.tolist(),
        "alignment": alignment.tolist(),
        "preference": preference.tolist(),
        "sign_changes": {
            "attraction": sign_changes(d, attraction),
            "alignment": sign_changes(d, alignment),
            "preference": sign_changes(d, preference),
        },
        "radii": {
            "repulsion": repulsion,
            "attraction": later[0] if later else None,
            "alignment": aligned[0] if aligned else None,
        },
    }


def compare_radii(zones: dict, true: dict) -> dict:
    """{zone: {"true", "learned", "relative_error"}} for each true radius (None where none was found)."""
    out = {}
    for name, r in true.items():
        got = zones["radii"].get(name)
        err = None if got is None or not r else abs(got - r) / r
        out[name] = {"true": float(r), "learned": got, "relative_error": err}
    return out


def plot_reward_zones(path: str, values, zones: dict, true: dict | None = None, units: str = "body lengths") -> None:
    """reward_zones.png: the reward (parallel neighbour) over the neighbour's position in the focal's
    frame (ahead = up), and the attraction and alignment profiles with their sign changes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d, b = np.asarray(zones["distances"]), np.asarray(zones["bearings"])
    g = np.asarray(values, np.float64)[0]  # [D, B]
    bb = np.concatenate([b, b[:1] + 2 * np.pi])
    gg = np.concatenate([g, g[:, :1]], axis=1)
    dd, bg = np.meshgrid(d, bb, indexing="ij")
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.6))
    m = a0.pcolormesh(-dd * np.sin(bg), dd * np.cos(bg), gg, shading="gouraud", cmap="viridis")
    a0.plot([0], [0], marker="^", color="w", markersize=9)
    a0.set_aspect("equal")
    a0.set_title("learned reward g, one neighbour (parallel)")
    a0.set_xlabel(f"neighbour to the right (+) / left (-), {units}")
    a0.set_ylabel(f"neighbour ahead (+) / behind (-), {units}")
    fig.colorbar(m, ax=a0, shrink=0.85)
    a1.axhline(0.0, color="0.6", lw=0.8)
    a1.plot(d, zones["attraction"], label="attraction: -dg/dd (> 0: prefers closer)")
    a1.plot(d, zones["alignment"], label="alignment: g(parallel) - g(antiparallel)")
    for name, r in zones["radii"].items():
        if r is not None:
            a1.axvline(r, ls="--", lw=1, color={"repulsion": "C3", "attraction": "C2", "alignment": "C1"}[name])
            a1.text(r, a1.get_ylim()[1], f" {name} {r:.2g}", rotation=90, va="top", fontsize=8)
    for name, r in (true or {}).items():
        a1.axvline(r, ls=":", lw=1.5, color="k")
        a1.text(r, a1.get_ylim()[0], f" true {name} {r:g}", rotation=90, va="bottom", fontsize=8)
    a1.set_xlabel(f"neighbour distance, {units}")
    a1.set_title("what the reward prefers, averaged over bearings")
    a1.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


REACH = 0.6  # the grid's largest distance, as a fraction of the tank's radius (the centre-to-border distance)


def learned_reward_zones(
    env,
    params,
    reward,
    path: str | None = None,
    units: str = "body lengths",
    n_distances: int = 48,
    n_bearings: int = 24,
) -> dict:
    """zone_profile of reward(obs [M, D], u [M, 2]) with the focal at the expert (median) speed, not
    turning, over n_distances distances up to REACH x the tank's radius and n_bearings bearings; writes
    plot_reward_zones to path when given."""
    reach = REACH * float(params.wall_scale)
    d = np.linspace(reach / n_distances, reach, n_distances)
    b = np.linspace(-np.pi, np.pi, n_bearings, endpoint=False)
    u = np.array([2.0 * float(params.expert_speed) / float(params.v_max) - 1.0, 0.0])
    values = reward_grid(reward, one_neighbour_observations(env, params, d, b), u)
    zones = zone_profile(values, d, b)
    if path is not None:
        plot_reward_zones(path, values, zones, units=units)
    return zones
