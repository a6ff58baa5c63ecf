"""The tracked-data arena: polygon geometry, confinement, observations of data frames, resets from data."""

from __future__ import annotations

import importlib.util
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.envs.arena import (
    Arena,
    ArenaParams,
    arena_polygon,
    border_features,
    convex_hull,
    inside,
    make_arena,
    nearest_border_point,
    polygon_area,
    project_inside,
)
from psairl_jax.envs.neighbours import NEIGHBOUR_FEATURES

HAS_DATA = importlib.util.find_spec("trajectorytools") is not None


def _data_file(name: str) -> str:
    spec = importlib.util.find_spec("trajectorytools")
    return os.path.join(os.path.dirname(spec.origin), "data", name)


def _hexagon(radius=10.0, centre=(20.0, 5.0)):
    a = np.linspace(0, 2 * np.pi, 7)[:-1] + 0.3
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], -1)


def _starts(rng, poly, f=16, n=6):
    c = poly.mean(0)
    pos = c + rng.uniform(-3, 3, size=(f, n, 2))
    rest = np.stack([rng.uniform(-np.pi, np.pi, (f, n)), rng.uniform(0, 1, (f, n)), np.zeros((f, n))], -1)
    return np.concatenate([pos, rest], -1)


def _point_in_polygon(p, poly):
    """Plain even-odd ray casting, independent of arena.inside."""
    x, y = p
    hit = False
    for (x1, y1), (x2, y2) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            hit = not hit
    return hit


# --------------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------------


def test_convex_hull_drops_interior_points_and_turns_counter_clockwise():
    square = np.array([[0, 0], [0, 2], [2, 2], [2, 0]], float)  # clockwise
    pts = np.concatenate([square, [[1, 1], [0.5, 1.5], [1, 0]]])  # interior point and an edge point
    hull = convex_hull(pts)
    assert hull.shape == (4, 2)
    assert polygon_area(hull) == pytest.approx(4.0)  # positive: counter-clockwise
    assert {tuple(v) for v in hull} == {tuple(v) for v in square}


def test_convex_hull_refuses_collinear_points():
    with pytest.raises(ValueError):
        convex_hull([[0, 0], [1, 1], [2, 2]])


def test_arena_polygon_falls_back_to_the_bounding_box_with_a_margin():
    pos = np.array([[[0.0, 0.0], [10.0, 4.0]], [[np.nan, np.nan], [5.0, 2.0]]])
    poly, source = arena_polygon(None, pos)
    assert source == "bounding_box"
    np.testing.assert_allclose(poly.min(0), [-0.5, -0.5])  # 5 % of the larger side (10)
    np.testing.assert_allclose(poly.max(0), [10.5, 4.5])
    poly, source = arena_polygon({"border": _hexagon()}, pos)
    assert source == "border" and poly.shape == (6, 2)


def test_nearest_border_point_and_wall_features_by_hand_in_a_square():
    square = jnp.array([[0, 0], [10, 0], [10, 10], [0, 10]], jnp.float32)
    pos = jnp.array([[1.0, 2.0], [5.0, 9.5], [12.0, 5.0]])
    q, dist, edge = jax.jit(nearest_border_point)(pos, square)
    np.testing.assert_allclose(q, [[0, 2], [5, 10], [10, 5]], atol=1e-6)
    np.testing.assert_allclose(dist, [1.0, 0.5, 2.0], atol=1e-6)
    np.testing.assert_array_equal(edge, [3, 2, 1])
    # heading east: the left wall is behind (bearing pi), the top wall to the left (bearing +pi/2)
    f = jax.jit(border_features)(pos[:2], jnp.zeros(2), square, 5.0)
    np.testing.assert_allclose(f, [[0.2, -1.0, 0.0], [0.1, 0.0, 1.0]], atol=1e-6)


def test_project_inside_moves_only_outside_points_just_inside():
    poly = jnp.asarray(convex_hull(_hexagon()), jnp.float32)
    pos = jnp.array([[20.0, 5.0], [45.0, 5.0], [20.0, -30.0], [22.0, 7.0]])
    out, ok, (_, dist, _) = jax.jit(
        lambda p: (
            project_inside(p, poly),
            inside(project_inside(p, poly), poly),
            nearest_border_point(project_inside(p, poly), poly),
        )
    )(pos)
    out, pos = np.asarray(out), np.asarray(pos)
    np.testing.assert_array_equal(out[[0, 3]], pos[[0, 3]])
    assert bool(jnp.all(ok))
    assert float(jnp.max(dist[1:3])) < 2e-3  # on the border, pulled EDGE_MARGIN inward


# --------------------------------------------------------------------------------------------------
# Environment contract
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hex_arena():
    rng = np.random.default_rng(0)
    poly = _hexagon()
    env, params = make_arena(poly, _starts(rng, poly), dt=0.1, v_max=4.0, omega_max=3.0, max_steps=30)
    return env, params


def test_make_arena_sizes_and_params(hex_arena):
    env, params = hex_arena
    assert isinstance(env, Arena) and isinstance(params, ArenaParams)
    assert (env.n_agents, env.n_neighbours, env.name) == (6, 10, "arena")
    assert env.obs_size == 10 * NEIGHBOUR_FEATURES + 5
    assert float(params.radius) == pytest.approx(20.0, rel=1e-3)  # the hexagon's diameter
    assert params.border.shape == (6, 2) and params.starts.shape == (16, 6, 5)


def test_reset_starts_from_one_of_the_given_frames(hex_arena):
    env, params = hex_arena
    obs, state = jax.jit(env.reset)(jax.random.key(3), params)
    assert obs.shape == (6, env.obs_size) and bool(jnp.all(jnp.isfinite(obs)))
    frame = jnp.concatenate([state.pos, state.heading[:, None], state.speed[:, None], state.omega[:, None]], -1)
    match = jnp.all(jnp.abs(params.starts - frame[None]) < 1e-6, axis=(1, 2))
    assert int(jnp.sum(match)) == 1 and int(state.t) == 0


@pytest.mark.parametrize("n_substeps", [1, 3])
def test_random_actions_never_leave_the_arena_in_a_long_rollout(n_substeps):
    rng = np.random.default_rng(1)
    poly = _hexagon(radius=4.0)
    # fast agents (v_max dt = 1.5, a third of the radius) hit the border every few steps
    env, params = make_arena(
        poly, _starts(rng, poly), dt=0.5, v_max=3.0, omega_max=2.0, max_steps=200, n_substeps=n_substeps
    )

    def rollout(key):
        obs, state = env.reset(key, params)

        def body(carry, k):
            obs, state = carry
            k1, k2 = jax.random.split(k)
            obs, state, _, _, _, _ = env.step(k2, state, env.random_action(k1, params), params)
            return (obs, state), (state.pos, obs)

        return jax.lax.scan(body, (obs, state), jax.random.split(key, 1500))[1]

    pos, obs = jax.jit(rollout)(jax.random.key(0))
    assert bool(jnp.all(jax.vmap(lambda p: inside(p, params.border))(pos)))
    assert bool(jnp.all(jnp.isfinite(obs)))
    border = np.asarray(params.border, np.float64)
    sample = np.asarray(pos, np.float64).reshape(-1, 2)[::37]
    assert all(_point_in_polygon(p, border) for p in sample)
    # the agents did reach the border (the test is not vacuous)
    _, dist, _ = jax.vmap(lambda p: nearest_border_point(p, params.border))(pos)
    assert float(jnp.min(dist)) < 0.01


def test_step_env_observe_and_dynamics_agree(hex_arena):
    env, params = hex_arena

    @jax.jit
    def run(p):
        _, state = env.reset(jax.random.key(0), p)
        a = env.random_action(jax.random.key(1), p)
        ref = env.dynamics(state, a, p)
        return env.step_env(jax.random.key(2), state, a, p), ref, env.observe(ref, p)

    (obs, new, reward, info), ref, ref_obs = run(params)
    np.testing.assert_allclose(new.pos, ref.pos)
    np.testing.assert_allclose(obs, ref_obs, atol=1e-6)
    assert reward.shape == (6,) and 0.0 <= float(info["order"]) <= 1.0 + 1e-6


def test_expert_action_is_the_vicsek_update_with_full_alignment_and_no_noise(hex_arena):
    env, params = hex_arena
    p = params.replace(align_radius=1e3, noise=0.0, align_rate=1.0, wall_range=0.0, expert_speed=0.7)
    wide = p.replace(omega_max=1e3)  # no clipping: every agent turns onto the mean heading in one step

    @jax.jit
    def run(p, wide):
        _, state = env.reset(jax.random.key(5), p)
        a = env.expert_action(jax.random.key(0), state, p)
        return state, a, env.dynamics(state, a, wide)

    state, a, new = run(p, wide)
    np.testing.assert_allclose(a[:, 0], 0.7)
    mean = math.atan2(float(jnp.sum(jnp.sin(state.heading))), float(jnp.sum(jnp.cos(state.heading))))
    np.testing.assert_allclose(np.cos(new.heading - mean), 1.0, atol=1e-5)


def test_expert_and_step_vmap_over_traced_parameters(hex_arena):
    env, params = hex_arena
    noises = jnp.array([0.0, 1.0, 3.0])

    def one(eta):
        p = params.replace(noise=eta)
        _, state = env.reset(jax.random.key(0), p)
        a = env.expert_action(jax.random.key(1), state, p)
        return env.step_env(jax.random.key(2), state, a, p)[0]

    obs = jax.jit(jax.vmap(one))(noises)
    assert obs.shape == (3, 6, env.obs_size) and bool(jnp.all(jnp.isfinite(obs)))


# --------------------------------------------------------------------------------------------------
# Real data frames
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fish8():
    if not HAS_DATA:
        pytest.skip("trajectorytools (the tracked example data) is not installed")
    from psairl_jax.tracks_pipeline import TracksOptions, build_arena, prepare_tracks

    data = prepare_tracks(_data_file("test_trajectories_idtrackerai.npy"), TracksOptions())
    env, params, test_params = build_arena(data, 10, 40)
    return data, env, params, test_params


def test_observations_of_data_frames_have_the_right_shape_and_padding(fish8):
    data, env, params, _ = fish8
    full = data.train.present.all(axis=1)  # frames where every fish is tracked
    frames = jnp.asarray(data.train.frames[full], jnp.float32)  # [L, 8, 5]
    obs = jax.jit(env.observe_frames)(frames, params)
    assert obs.shape == (frames.shape[0], 8, 10 * NEIGHBOUR_FEATURES + 5)
    assert bool(jnp.all(jnp.isfinite(obs)))
    rows = obs[..., : 10 * NEIGHBOUR_FEATURES].reshape(frames.shape[0], 8, 10, NEIGHBOUR_FEATURES)
    np.testing.assert_array_equal(rows[..., :7, -1], 1.0)  # 7 real neighbours (all visible) ...
    np.testing.assert_array_equal(rows[..., 7:, :], 0.0)  # ... and 3 padded rows, K = 10 > N - 1 = 7
    own = obs[..., -5:]
    assert float(jnp.max(own[..., 0])) <= 1.0 and float(jnp.max(jnp.abs(own[..., 1]))) <= 1.0  # clipped v, omega


def test_data_actions_reproduce_the_next_frame_in_the_arena(fish8):
    data, env, params, _ = fish8
    kin = data.train
    wide = params.replace(v_max=1e3, omega_max=1e3)  # no clipping
    step = jax.jit(lambda f, a: env.dynamics(env.state_from_array(f), a, wide))
    every = np.flatnonzero(kin.valid.all(axis=1))  # transitions measured for every fish
    for t in (every[0], every[len(every) // 2], every[-1]):
        new = step(jnp.asarray(kin.frames[t], jnp.float32), jnp.asarray(kin.actions[t], jnp.float32))
        np.testing.assert_allclose(new.pos, kin.frames[t + 1, :, :2], atol=1e-4)
        np.testing.assert_allclose(np.cos(new.heading - kin.frames[t + 1, :, 2]), 1.0, atol=1e-5)


def test_reset_from_held_out_frames_uses_real_configurations(fish8):
    data, env, _, test_params = fish8
    obs, state = jax.jit(jax.vmap(env.reset, (0, None)))(jax.random.split(jax.random.key(0), 8), test_params)
    assert obs.shape == (8, 8, env.obs_size)
    test_pos = data.test_starts[..., :2]  # held-out frames (an undetected fish where it was last seen)
    for p in np.asarray(state.pos):
        assert np.min(np.abs(test_pos - p[None]).max(axis=(1, 2))) < 1e-3  # a held-out frame
