"""Swarm environments (psairl_jax.envs): hand-computed kinematics, boundaries, eq. 11/13/14 features,
dense vs cell-list neighbour search, scripted experts and the env API contract."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.envs import EnvState, make, order_parameter
from psairl_jax.envs import neighbours as nb
from psairl_jax.envs.rendezvous import mean_pair_distance
from psairl_jax.envs.swarm import confine, materialise, wrap_angle

SCENARIOS = ("vicsek", "rendezvous")


@functools.cache
def jitted(env, method: str):
    """jax.jit of an env method, shared by every test that uses an equal (static) env."""
    return jax.jit(getattr(env, method))


def state_of(pos, heading, speed=None, omega=None, t=0):
    pos = jnp.asarray(pos, jnp.float32)
    n = pos.shape[0]
    speed = jnp.zeros(n) if speed is None else jnp.asarray(speed, jnp.float32)
    omega = jnp.zeros(n) if omega is None else jnp.asarray(omega, jnp.float32)
    return EnvState(pos, jnp.asarray(heading, jnp.float32), speed, omega, jnp.asarray(t, jnp.int32))


def random_state(env, params, seed=0):
    return jitted(env, "reset")(jax.random.key(seed), params)[1]


def vicsek3():
    """The small torus env most hand-made checks share (so its functions compile once)."""
    return make("vicsek", n_agents=3, n_neighbours=2)


def rendezvous3():
    return make("rendezvous", n_agents=3, n_neighbours=2)


def permute(state, perm):
    return state.replace(
        pos=state.pos[perm], heading=state.heading[perm], speed=state.speed[perm], omega=state.omega[perm]
    )


# --- kinematics and boundaries ----------------------------------------------------------------
def test_one_vicsek_step_turns_first_then_moves_along_the_new_heading():
    env, p = vicsek3()
    p = p.replace(world_size=2.0)
    s = state_of([[0.5, 0.5], [1.0, 1.2], [1.5, 1.5]], [0.0, np.pi / 2, 3.0])
    new = jitted(env, "dynamics")(s, jnp.array([[0.03, np.pi / 2], [0.02, -np.pi / 4], [0.0, 0.5]]), p)
    np.testing.assert_allclose(new.heading, [np.pi / 2, np.pi / 4, 3.5 - 2 * np.pi], atol=1e-6)
    r = 0.02 / np.sqrt(2)
    np.testing.assert_allclose(new.pos, [[0.5, 0.53], [1.0 + r, 1.2 + r], [1.5, 1.5]], atol=1e-6)
    np.testing.assert_allclose(new.speed, [0.03, 0.02, 0.0])
    np.testing.assert_allclose(new.omega, [np.pi / 2, -np.pi / 4, 0.5])
    assert int(new.t) == 1


def test_ten_rendezvous_sub_steps_follow_the_semi_implicit_euler_sum():
    env, p = rendezvous3()
    x0, phi0 = np.array([[50.0, 50.0], [20.0, 70.0], [40.0, 30.0]]), np.array([0.3, -2.0, 3.0])
    v, w = np.array([7.0, 10.0, 2.0]), np.array([1.5, -np.pi, 2.0])
    new = jitted(env, "dynamics")(state_of(x0, phi0), jnp.asarray(np.stack([v, w], -1), jnp.float32), p)
    h = 0.1 / 10
    phi = phi0 + np.arange(1, 11)[:, None] * w * h  # heading after each sub-step's turn, [10, N]
    expect = x0 + np.stack([(v * h * np.cos(phi)).sum(0), (v * h * np.sin(phi)).sum(0)], -1)
    np.testing.assert_allclose(new.pos, expect, atol=2e-4)
    np.testing.assert_allclose(new.heading, np.mod(phi0 + w * 0.1 + np.pi, 2 * np.pi) - np.pi, atol=1e-5)


def test_actions_are_clipped_to_the_action_box():
    env, p = rendezvous3()
    s = state_of([[50.0, 50.0], [60.0, 50.0], [70.0, 50.0]], [0.0, 0.0, 0.0])
    new = jitted(env, "dynamics")(s, jnp.array([[25.0, 9.0], [-3.0, -9.0], [5.0, 1.0]]), p)
    np.testing.assert_allclose(new.speed, [10.0, 0.0, 5.0])
    np.testing.assert_allclose(new.omega, [np.pi, -np.pi, 1.0], rtol=1e-6)
    np.testing.assert_allclose(new.pos[1], [60.0, 50.0])  # v clipped to 0: it only turns


def test_walls_clip_positions_inside_the_square():
    env, p = rendezvous3()
    s = state_of([[99.5, 50.0], [0.3, 0.4], [50.0, 99.9]], [0.0, -3 * np.pi / 4, np.pi / 2])
    new = jitted(env, "dynamics")(s, jnp.array([[10.0, 0.0], [10.0, 0.0], [10.0, 0.0]]), p)
    np.testing.assert_allclose(new.pos, [[100.0, 50.0], [0.0, 0.0], [50.0, 100.0]], atol=1e-4)


def test_walls_clip_every_sub_step_so_an_agent_slides_along_the_wall():
    env, p = rendezvous3()
    # heading into the right wall at 45 degrees: x stops at the wall, y keeps going
    s = state_of([[99.9, 50.0], [10.0, 10.0], [20.0, 20.0]], [np.pi / 4, 0.0, 0.0])
    new = jitted(env, "dynamics")(s, jnp.array([[10.0, 0.0], [0.0, 0.0], [0.0, 0.0]]), p)
    np.testing.assert_allclose(new.pos[0], [100.0, 50.0 + np.sin(np.pi / 4)], atol=1e-4)


def test_the_torus_wraps_positions_across_both_seams():
    env, p = vicsek3()
    s = state_of([[0.99, 0.5], [0.01, 0.02], [0.5, 0.985]], [0.0, -3 * np.pi / 4, np.pi / 2])
    new = jitted(env, "dynamics")(s, jnp.array([[0.03, 0.0], [0.03, 0.0], [0.03, 0.0]]), p)
    d = 0.03 / np.sqrt(2)
    np.testing.assert_allclose(new.pos, [[0.02, 0.5], [1.01 - d, 1.02 - d], [0.5, 0.015]], atol=1e-5)
    assert bool(jnp.all((new.pos >= 0) & (new.pos < 1.0)))


def test_confine_and_wrap_angle_stay_in_their_half_open_ranges():
    x = jnp.array([-1e-9, 1.0, 2.5, -0.3, 0.99999994, -7.0], jnp.float32)
    c = confine(jnp.stack([x, x], -1), 1.0, "torus")
    assert bool(jnp.all((c >= 0) & (c < 1.0)))
    np.testing.assert_allclose(c[:, 0], [0.0, 0.0, 0.5, 0.7, 0.99999994, 0.0], atol=1e-6)
    a = jnp.array([-10.0, -np.pi, np.pi, 7.0, 3 * np.pi], jnp.float32)
    w = wrap_angle(a)
    assert bool(jnp.all((w >= -np.pi) & (w < np.pi)))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-5)
    for v in (a, -a, jnp.array([[-1.0, 2.0], [3.0, 4.0]])):  # any first element: still the identity
        np.testing.assert_array_equal(materialise(v), v)


def test_minimum_image_displacements_cross_the_seams_of_the_torus():
    env, p = vicsek3()
    nearest = jitted(env, "nearest")
    s = state_of([[0.02, 0.5], [0.98, 0.5], [0.97, 0.6]], [0.0, 0.0, 0.0])
    idx, disp, dist, valid, _ = nearest(s, p)
    np.testing.assert_array_equal(idx[0], [1, 2])
    np.testing.assert_allclose(disp[0], [[-0.04, 0.0], [-0.05, 0.1]], atol=1e-6)
    np.testing.assert_allclose(dist[1, 0], 0.04, atol=1e-6)
    # a corner: (0.01, 0.01) and (0.99, 0.99) are 0.02 * sqrt(2) apart
    s = state_of([[0.01, 0.01], [0.99, 0.99], [0.5, 0.5]], [0.0, 0.0, 0.0])
    idx, disp, dist, valid, _ = nearest(s, p)
    np.testing.assert_allclose(disp[0, 0], [-0.02, -0.02], atol=1e-6)
    np.testing.assert_array_equal(valid[0], [True, False])  # the centre is 0.69 > R = 0.3 away
    assert int(idx[0, 1]) == 3  # a padded row points at N


# --- eq. 14 observation features --------------------------------------------------------------
def test_eq14_features_of_hand_placed_agents_with_their_signs():
    # agent 0 at the centre heading east; agent 1 one unit north of it heading west; agent 2 two
    # units east of agent 0 heading north: within R = 2.1 of agent 0 only (2.24 from agent 1)
    env, p = make("vicsek", n_agents=3, n_neighbours=2)
    p = p.replace(world_size=10.0, radius=2.1, v_max=1.0)
    s = state_of(
        [[5.0, 5.0], [5.0, 6.0], [7.0, 5.0]],
        [0.0, np.pi, np.pi / 2],
        speed=[1.0, 0.5, 0.25],
        omega=[0.0, np.pi / 2, -np.pi],
    )
    obs = jitted(env, "observe")(s, p)
    assert obs.shape == (3, env.obs_size) and env.obs_size == 2 * 8 + 2
    f, g, h = (obs[i, :16].reshape(2, 8) for i in range(3))
    # agent 0: nearest first is agent 1 (d = 1) at bearing +90 deg (counter-clockwise: sin > 0);
    # theta_01: agent 0 seen from agent 1 lies south, agent 1 heads west: -90 - 180 = +90 deg;
    # dv = 1 (1, 0) - 0.5 (-1, 0), / (2 v_max)
    np.testing.assert_allclose(f[0], [1 / 2.1, 0.0, 1.0, 0.0, 1.0, 0.75, 0.0, 1.0], atol=1e-6)
    # agent 2 (d = 2) dead ahead; agent 0 seen from agent 2 (heading north) lies west: +90 deg
    np.testing.assert_allclose(f[1], [2 / 2.1, 1.0, 0.0, 0.0, 1.0, 0.5, -0.125, 1.0], atol=1e-6)
    # agent 1 (heading west) sees agent 0 south: +90 deg; from agent 0 (heading east) it lies north
    np.testing.assert_allclose(g[0], [1 / 2.1, 0.0, 1.0, 0.0, 1.0, -0.75, 0.0, 1.0], atol=1e-6)
    np.testing.assert_array_equal(g[1], 0.0)  # agent 2 is beyond R: a padded row
    # agent 2 (heading north) sees agent 0 west: +90 deg; agent 0 sees agent 2 dead ahead: 0 deg
    np.testing.assert_allclose(h[0], [2 / 2.1, 0.0, 1.0, 1.0, 0.0, -0.5, 0.125, 1.0], atol=1e-6)
    np.testing.assert_array_equal(h[1], 0.0)
    # own features: v / v_max and omega / omega_max
    np.testing.assert_allclose(obs[:, 16:], [[1.0, 0.0], [0.5, 0.5], [0.25, -1.0]], atol=1e-6)


def test_a_neighbour_on_the_right_has_negative_bearing_sine():
    env, p = vicsek3()
    p = p.replace(world_size=10.0, radius=2.0)
    s = state_of([[5.0, 5.0], [6.0, 5.0], [1.0, 1.0]], [np.pi / 2, np.pi / 2, 0.0])
    f = jitted(env, "observe")(s, p)[:, :8]
    # agent 0 heads north; agent 1 is east of it: bearing -90 deg; agent 0 is west of agent 1: +90 deg
    np.testing.assert_allclose(f[0, 1:5], [0.0, -1.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(f[1, 1:5], [0.0, 1.0, 0.0, -1.0], atol=1e-6)
    np.testing.assert_array_equal(f[2], 0.0)  # nobody within R: an all-zero (invalid) row


def test_rendezvous_observations_end_with_wall_features():
    env, p = rendezvous3()
    s = state_of([[10.0, 40.0], [60.0, 95.0], [70.0, 60.0]], [0.0, np.pi / 2, np.pi])
    own = jitted(env, "observe")(s, p)[:, 16:]
    assert env.obs_size == 2 * 8 + 5
    # nearest wall of agent 0: left (x = 10), normal pointing west, seen from an east heading: 180 deg
    np.testing.assert_allclose(own[0, 2:], [10 / 50, -1.0, 0.0], atol=1e-6)
    # agent 1: top wall 5 away, straight ahead; agent 2 (heading west): right wall 30 away, behind
    np.testing.assert_allclose(own[1, 2:], [5 / 50, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(own[2, 2:], [30 / 50, -1.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("name", SCENARIOS)
def test_permuting_agents_permutes_observation_rows_and_rewards(name):
    env, p = make(name, n_agents=12)
    s = random_state(env, p, 3)
    a = env.random_action(jax.random.key(4), p)
    perm = np.random.default_rng(0).permutation(12)
    step = jitted(env, "step")
    obs, _, reward, *_ = step(jax.random.key(5), s, a, p)
    obs_p, _, reward_p, *_ = step(jax.random.key(5), permute(s, perm), a[perm], p)
    np.testing.assert_allclose(obs_p, obs[perm], atol=1e-5)
    np.testing.assert_allclose(reward_p, reward[perm], atol=1e-6)


# --- dense vs cell-list search ----------------------------------------------------------------
def seam_swarm(n, world, seed):
    """Random positions with a third of the agents within 0.3 of an edge or corner."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, world, (n, 2))
    edge = rng.uniform(0, 0.3, (n // 3, 2)) * rng.choice([-1, 1], (n // 3, 2))
    pos[: n // 3] = np.mod(edge, world)
    return pos, rng.uniform(-np.pi, np.pi, n)


def search_results(env, state, params):
    """Everything the neighbour search feeds: (idx, disp, valid, overflow), obs, heading sums."""
    idx, disp, _, valid, overflow = env.nearest(state, params)
    unit = jnp.stack([jnp.cos(state.heading), jnp.sin(state.heading)], -1)
    sums, sums_overflow = env.neighbour_sums(state, unit, params)
    return (idx, disp, valid, overflow | sums_overflow), env.observe(state, params), sums


@pytest.mark.parametrize("name,extra", [("vicsek", {}), ("rendezvous", {"world_size": 30.0, "radius": 2.5})])
def test_dense_and_cell_list_searches_agree_on_random_swarms_across_seams_and_walls(name, extra):
    n = 400
    world = extra.get("world_size", math.sqrt(n / 10))
    kw = dict(n_agents=n, world_size=world, **{k: v for k, v in extra.items() if k != "world_size"})
    dense, p = make(name, neighbour_method="dense", **kw)
    grid, _ = make(name, neighbour_method="grid", **kw)
    assert grid.grid_cells >= 10
    pos, heading = seam_swarm(n, world, 1)
    s = state_of(pos, heading, speed=np.full(n, float(p.v_max)))
    (d, d_obs, d_sums), (g, g_obs, g_sums) = jax.jit(
        lambda st: (search_results(dense, st, p), search_results(grid, st, p))
    )(s)
    np.testing.assert_array_equal(g[0], d[0])
    np.testing.assert_allclose(g[1], d[1], atol=1e-6)
    np.testing.assert_array_equal(g[2], d[2])
    assert 3 < float(jnp.mean(jnp.sum(d[2], -1))) < 10  # most agents see several, not all, neighbours
    np.testing.assert_allclose(g_obs, d_obs, atol=1e-5)
    np.testing.assert_allclose(g_sums, d_sums, atol=1e-4)
    assert not bool(g[3]) and not bool(d[3])


def test_cell_list_handles_clustered_swarms_that_need_many_passes():
    n = 600
    dense, p = make("vicsek", n_agents=n, world_size=6.0, neighbour_method="dense")
    grid, _ = make("vicsek", n_agents=n, world_size=6.0, neighbour_method="grid")
    rng = np.random.default_rng(2)
    pos = np.concatenate([rng.normal(3.0, 0.25, (n // 2, 2)), rng.uniform(0, 6, (n - n // 2, 2))]) % 6.0
    s = state_of(pos, rng.uniform(-np.pi, np.pi, n))

    def both(st):
        cells = nb.build_cells(st.pos, p, grid.boundary, grid.grid_cells, n)
        g_near, d_near = grid.nearest(st, p)[0], dense.nearest(st, p)[0]
        k = jax.random.key(0)
        return cells.runs_len.max(), g_near, d_near, grid.expert_action(k, st, p), dense.expert_action(k, st, p)

    longest, g_near, d_near, g_act, d_act = jax.jit(both)(s)
    assert int(longest) > 4 * nb.GRID_SLOTS  # runs much longer than one pass of the cell-list search
    np.testing.assert_array_equal(g_near, d_near)
    np.testing.assert_allclose(g_act, d_act, atol=1e-4)


def test_overflow_is_flagged_for_a_tiny_cell_capacity_with_clustered_agents():
    n = 300
    kw = dict(n_agents=n, world_size=math.sqrt(n / 10), neighbour_method="grid")
    tiny, p = make("vicsek", cell_capacity=4, **kw)
    roomy, _ = make("vicsek", **kw)
    rng = np.random.default_rng(0)
    s = state_of(rng.normal(2.0, 0.1, (n, 2)), rng.uniform(-np.pi, np.pi, n), speed=np.full(n, 0.03))
    # a world vmapped smaller than the grid was built for gives cells narrower than R
    small = p.replace(world_size=p.world_size * 0.5)
    shrunk = s.replace(pos=s.pos * 0.5)

    def flags(st):
        a = tiny.random_action(jax.random.key(0), p)
        return (
            tiny.step_env(jax.random.key(1), st, a, p)[3]["overflow"],
            tiny.neighbour_sums(st, jnp.ones((n, 1)), p)[1],
            roomy.step_env(jax.random.key(1), st, a, p)[3]["overflow"],
            roomy.nearest(shrunk, small)[4],
        )

    tiny_step, tiny_sums, roomy_step, narrow = jax.jit(flags)(s)
    assert bool(tiny_step) and bool(tiny_sums) and bool(narrow)
    assert not bool(roomy_step)


def test_rank_selection_orders_neighbours_like_a_stable_sort():
    rng = np.random.default_rng(5)
    for n, k in [(7, 10), (32, 5)]:
        pos = rng.uniform(0, 1, (n, 2)).astype(np.float32)
        p = make("vicsek", n_agents=n)[1].replace(radius=0.45)
        idx = np.asarray(jax.jit(lambda q, p=p, k=k: nb.dense_nearest(q, p, "torus", k))(jnp.asarray(pos)))
        d = pos[None, :, :] - pos[:, None, :]
        d -= np.round(d)
        d2 = (d**2).sum(-1)
        np.fill_diagonal(d2, np.inf)
        d2[d2 > 0.45**2] = np.inf
        ref = np.argsort(d2, axis=1, kind="stable")[:, : min(k, n)]
        ref = np.where(np.take_along_axis(d2, ref, 1) < np.inf, ref, n)
        np.testing.assert_array_equal(idx, ref)


# --- eq. 11, eq. 13 and the scripted experts ---------------------------------------------------
def test_order_parameter_is_one_when_aligned_and_zero_for_opposite_pairs():
    assert float(order_parameter(jnp.full((7,), 1.3))) == pytest.approx(1.0, abs=1e-6)
    assert float(order_parameter(jnp.array([0.4, 0.4 + np.pi]))) == pytest.approx(0.0, abs=1e-6)
    assert float(order_parameter(jnp.array([0.0, np.pi / 2]))) == pytest.approx(np.sqrt(0.5), abs=1e-6)


def test_rendezvous_reward_is_eq11_mean_pair_distance_capped_at_the_radius():
    env, p = make("rendezvous", n_agents=3)
    s = state_of([[0.0, 0.0], [30.0, 40.0], [90.0, 0.0]], [0.0, 0.0, 0.0])
    # pair distances 50, 90 and sqrt(60^2 + 40^2) = 72.1, the last two capped at R = 70
    expect = (50 + 70 + 70) / 3 / 70
    assert float(mean_pair_distance(s.pos, 70.0, 100.0, "walls")) == pytest.approx(expect, rel=1e-6)
    a = jnp.array([[10.0, np.pi], [0.0, 0.0], [5.0, -np.pi / 2]])
    penalty = 0.001 * np.mean([1, 1, 0, 0, 0.25, 0.25])
    np.testing.assert_allclose(env.reward(s, a, p), np.full(3, -expect - penalty), rtol=1e-6)


def test_mean_pair_distance_blocks_large_swarms_exactly():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 100, (1500, 2)).astype(np.float32)
    d = np.sqrt(((pos[None] - pos[:, None]) ** 2).sum(-1))
    expect = np.minimum(d, 30).sum() / (1500 * 1499) / 30
    assert float(mean_pair_distance(jnp.asarray(pos), 30.0, 100.0, "walls")) == pytest.approx(expect, rel=1e-4)


def run_episode(env, p, policy, key, steps):
    """(first, scores [steps]) of one episode: Vicsek order or rendezvous mean pair distance."""
    k0, k1 = jax.random.split(key)
    _, s = env.reset(k0, p)

    def body(s, k):
        a = env.expert_action(k, s, p) if policy == "expert" else env.random_action(k, p)
        _, s, _, info = env.step_env(k, s, a, p)
        score = info["order"] if env.name == "vicsek" else mean_pair_distance(s.pos, 1e6, p.world_size, "walls")
        return s, score

    first = mean_pair_distance(s.pos, 1e6, p.world_size, "walls")
    return first, jax.lax.scan(body, s, jax.random.split(k1, steps))[1]


def test_vicsek_expert_orders_the_swarm_and_random_actions_do_not_and_noise_levels_vmap():
    env, p = make("vicsek", n_agents=20)
    keys = jax.random.split(jax.random.key(0), 4)
    # EnvParams vmapped over two noise levels (0.3 is the default, 6 is nearly uniform noise)
    both = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x, jnp.float32)] * 2), p).replace(noise=jnp.array([0.3, 6.0]))

    def orders(keys, both):
        expert = jax.vmap(lambda q: jax.vmap(lambda k: run_episode(env, q, "expert", k, 300)[1])(keys))(both)
        random = jax.vmap(lambda k: run_episode(env, p, "random", k, 300)[1])(keys)
        return expert, random

    expert, random = jax.jit(orders)(keys, both)
    assert float(jnp.mean(expert[0])) > 0.9
    assert float(jnp.mean(expert[1, :, 50:])) < 0.5
    assert 0.5 / np.sqrt(20) < float(jnp.mean(random)) < 1.6 / np.sqrt(20)


def test_scripted_rendezvous_controller_more_than_halves_the_mean_pair_distance():
    env, p = make("rendezvous", n_agents=10)
    first, dist = jax.jit(lambda k: run_episode(env, p, "expert", k, env.max_steps))(jax.random.key(1))
    assert float(dist[-1]) < 0.5 * float(first)
    assert float(dist[49]) < float(first)


# --- API contract -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
def test_jit_and_no_jit_give_the_same_step(name):
    env, p = (vicsek3 if name == "vicsek" else rendezvous3)()
    s = (
        state_of([[0.1, 0.2], [0.3, 0.25], [0.9, 0.95]], [0.0, 1.0, -2.0])
        if name == "vicsek"
        else state_of([[10.0, 20.0], [30.0, 25.0], [90.0, 95.0]], [0.0, 1.0, -2.0])
    )
    a = env.random_action(jax.random.key(2), p)
    eager = env.step(jax.random.key(3), s, a, p)
    compiled = jitted(env, "step")(jax.random.key(3), s, a, p)
    for x, y in zip(jax.tree.leaves(eager), jax.tree.leaves(compiled), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-5)


@pytest.mark.parametrize("name", SCENARIOS)
def test_vmap_over_environments_gives_batched_shapes_and_independent_swarms(name):
    env, p = make(name, n_agents=12)
    keys = jax.random.split(jax.random.key(0), 3)

    def batched(keys):
        obs, s = jax.vmap(env.reset, (0, None))(keys, p)
        a = jax.vmap(env.random_action, (0, None))(keys, p)
        return s, a, jax.vmap(env.step, (0, 0, 0, None))(keys, s, a, p)

    s, a, out = jax.jit(batched)(keys)
    assert out[0].shape == (3, 12, env.obs_size) and out[2].shape == (3, 12) and out[4].shape == (3,)
    assert not np.allclose(out[0][0], out[0][1])
    single = jitted(env, "step")(keys[1], jax.tree.map(lambda x: x[1], s), a[1], p)
    np.testing.assert_allclose(out[0][1], single[0], atol=1e-5)
    np.testing.assert_allclose(out[2][1], single[2], atol=1e-6)


@pytest.mark.parametrize("name", SCENARIOS)
def test_observation_size_does_not_depend_on_the_number_of_agents(name):
    sizes = set()
    for n in (5, 50):
        env, p = make(name, n_agents=n)
        obs, _ = jax.eval_shape(env.reset, jax.random.key(0), p)
        assert obs.shape == (n, env.obs_size)
        sizes.add(env.obs_size)
    assert len(sizes) == 1


@pytest.mark.parametrize("name", SCENARIOS)
def test_auto_reset_at_the_time_limit_keeps_the_final_observation(name):
    env, p = make(name, n_agents=5, max_steps=3)  # K = 10 > N - 1 = 4: padded rows

    def step_and_check(key, s, a):
        out = env.step(key, s, a, p)
        obs = env.step_env(key, s, a, p)[0]
        return out, obs, env.observe(out[1], p)

    step = jax.jit(step_and_check)
    _, s = jitted(env, "reset")(jax.random.key(0), p)
    for t in range(3):
        a = env.random_action(jax.random.key(10 + t), p)
        (obs, s, _, terminated, truncated, info), stepped_obs, obs_of_state = step(jax.random.key(t), s, a)
        assert not bool(terminated)
        assert bool(truncated) == (t == 2)
        np.testing.assert_allclose(info["final_obs"], stepped_obs, atol=1e-6)
    assert int(s.t) == 0
    np.testing.assert_allclose(obs, obs_of_state, atol=1e-5)  # the first observation of the new episode
    assert not np.allclose(obs, info["final_obs"])
    rows = np.asarray(info["final_obs"])[:, : 10 * 8].reshape(5, 10, 8)
    np.testing.assert_array_equal(rows[:, 4:], 0.0)


@pytest.mark.parametrize("name", SCENARIOS)
def test_reset_places_agents_inside_the_start_box(name):
    env, p = make(name, n_agents=12)
    obs, s = jitted(env, "reset")(jax.random.key(0), p)
    assert bool(jnp.all((s.pos >= p.init_margin) & (s.pos <= p.world_size - p.init_margin)))
    assert bool(jnp.all(jnp.isfinite(obs))) and int(s.t) == 0
    np.testing.assert_allclose(s.speed, p.init_speed)


@pytest.mark.parametrize(
    "name,kwargs,match",
    [
        ("boids", {}, "unknown scenario"),
        ("vicsek", {"n_agent": 5}, "unknown environment setting"),
        ("vicsek", {"n_agents": 1}, "n_agents"),
        ("rendezvous", {"n_neighbours": 0}, "n_neighbours"),
        ("vicsek", {"radius": -0.1}, "radius"),
        ("vicsek", {"noise": float("nan")}, "noise"),
        ("rendezvous", {"dt": 0.0}, "dt"),
        ("rendezvous", {"init_margin": 60.0}, "init_margin"),
        ("vicsek", {"neighbour_method": "octree"}, "neighbour method"),
        ("rendezvous", {"neighbour_method": "grid"}, "at least 3 cells"),
        ("vicsek", {"cell_capacity": 0}, "cell_capacity"),
    ],
)
def test_make_rejects_unknown_names_and_out_of_range_values(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(name, **kwargs)


def test_make_resolves_the_search_method_from_the_swarm_size():
    assert make("vicsek", n_agents=20)[0].neighbour_method == "dense"
    big, p = make("vicsek", n_agents=1000, world_size=10.0)
    assert big.neighbour_method == "grid" and big.grid_cells == 33 and big.cell_capacity == 1000
    assert make("rendezvous", n_agents=1000)[0].neighbour_method == "knn"  # R = 70: one cell of side R
