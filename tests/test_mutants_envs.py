"""Environment rules stated with hand-computed values: the ones mutation testing (mutmut, issue 15
item 6) found unpinned by tests/test_envs.py. Each test names the mutants it kills."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.envs import EnvState, make
from psairl_jax.envs.neighbours import neighbour_features
from psairl_jax.envs.rendezvous import mean_pair_distance
from psairl_jax.envs.swarm import WALLS, EnvParams, integrate, order_parameter, wall_features


def state_of(pos, heading, speed=None, omega=None, t=0):
    pos = jnp.asarray(pos, jnp.float32)
    n = pos.shape[0]
    speed = jnp.zeros(n) if speed is None else jnp.asarray(speed, jnp.float32)
    omega = jnp.zeros(n) if omega is None else jnp.asarray(omega, jnp.float32)
    return EnvState(pos, jnp.asarray(heading, jnp.float32), speed, omega, jnp.asarray(t, jnp.int32))


def test_default_parameters_are_the_papers():
    # kills mutants of the constants in Vicsek/Rendezvous.default_params (e.g. radius 0.3 -> 1.3,
    # v_max 0.03 -> 1.03, omega_max pi -> None, action_cost 0.001 -> 1.001, init_margin 5 -> 6)
    _, v = make("vicsek", n_agents=3)
    want = dict(
        world_size=1.0,
        radius=0.3,
        v_max=0.03,
        omega_max=math.pi,
        dt=1.0,
        noise=0.3,
        action_cost=0.0,
        init_margin=0.0,
        init_speed=0.03,
    )
    for k, x in want.items():
        assert float(getattr(v, k)) == pytest.approx(x, rel=1e-6), k
    _, r = make("rendezvous", n_agents=3)
    want = dict(
        world_size=100.0,
        radius=70.0,
        v_max=10.0,
        omega_max=math.pi,
        dt=0.1,
        noise=0.0,
        action_cost=0.001,
        init_margin=5.0,
        init_speed=0.0,
    )
    for k, x in want.items():
        assert float(getattr(r, k)) == pytest.approx(x, rel=1e-6, abs=1e-12), k


# --- Vicsek ------------------------------------------------------------------------------------
def _vicsek_three():
    # agent 0 at the centre heading east and agent 1 0.1 east of it heading north see each other
    # (R = 0.3); agent 2 is 0.45 from both (across the seam too) and heads west, alone
    env, p = make("vicsek", n_agents=3, n_neighbours=2)
    s = state_of([[0.5, 0.5], [0.6, 0.5], [0.05, 0.5]], [0.0, math.pi / 2, math.pi])
    return env, p, s


def test_vicsek_mean_neighbour_heading_includes_self_and_the_neighbours_within_r():
    # kills: atan2 arguments swapped (sums[:, 0] / sums[:, 1]), cos/sin swapped in the unit vectors
    env, p, s = _vicsek_three()
    mean = np.asarray(env.mean_neighbour_heading(s, p))
    np.testing.assert_allclose(mean[:2], [math.pi / 4, math.pi / 4], atol=1e-6)
    assert abs(abs(mean[2]) - math.pi) < 1e-6  # alone: its own heading (+-pi)


def test_vicsek_rule_without_noise_turns_onto_the_mean_heading_within_one_step_of_dt():
    # kills: "/ params.dt" -> "* params.dt", "mean + xi - heading" sign mutants, v != v_max
    env, p, s = _vicsek_three()
    p = p.replace(noise=0.0, dt=0.5)
    a = np.asarray(env.expert_action(jax.random.key(0), s, p))
    np.testing.assert_allclose(a[:, 1], [math.pi / 2, -math.pi / 2, 0.0], atol=1e-5)  # wrap(mean - phi) / dt
    np.testing.assert_allclose(a[:, 0], [0.03, 0.03, 0.03], rtol=1e-6)


def test_vicsek_reward_is_the_order_parameter_for_every_agent():
    # kills: reward of the previous state/heading or a wrong constant; headings 0, pi/2, pi: |(0, 1)/3|
    env, p, s = _vicsek_three()
    np.testing.assert_allclose(env.reward(s, jnp.zeros((3, 2)), p), [1 / 3] * 3, rtol=1e-5)
    np.testing.assert_allclose(float(order_parameter(s.heading)), 1 / 3, rtol=1e-5)


# --- rendezvous ----------------------------------------------------------------------------------
def test_rendezvous_centroid_controller_by_hand():
    # kills mutants of Rendezvous.expert_action: the mean over visible neighbours (count, max(count, 1)),
    # err = wrap(bearing - phi), w = clip(err / dt, +-omega_max), arrive = clip(dist / (v_max dt), 0, 1),
    # v = v_max arrive max(cos err, 0), and the no-neighbour case (v_max, 0).
    env, p = make("rendezvous", n_agents=8, n_neighbours=3)
    p = p.replace(radius=5.0)
    h1 = math.atan2(-0.4, -0.3) + 0.05  # agent 1: agent 0 lies 0.05 rad clockwise of its heading
    s = state_of(
        [
            [50.0, 50.0],
            [50.3, 50.4],
            [20.0, 20.0],
            [80.0, 80.0],
            [78.0, 80.0],
            [20.0, 80.0],
            [20.6, 80.0],
            [20.0, 80.8],
        ],
        [0.0, h1, 1.0, -0.3, 0.0, 0.0, 0.0, 0.0],
    )
    a = np.asarray(env.expert_action(jax.random.key(0), s, p))
    want = [
        (3.0, math.pi),  # 0: centroid (0.3, 0.4), 0.5 away at 53 deg: w clipped to +pi, v = 10 * 0.5 * 0.6
        (10 * 0.5 * math.cos(0.05), -0.5),  # 1: err -0.05 -> w = -0.05 / 0.1, v = 10 * 0.5 * cos(0.05)
        (10.0, 0.0),  # 2: nobody within R: straight on at full speed
        (0.0, -math.pi),  # 3: centroid behind (err = -(pi - 0.3)): no speed, w clipped to -pi
        (10.0, 0.0),  # 4: centroid 2 dead ahead: arrive = min(2 / 1, 1) = 1
        (3.0, math.pi),  # 5: two neighbours, centroid of (0.6, 0) and (0, 0.8) = (0.3, 0.4)
    ]
    np.testing.assert_allclose(a[:6], want, rtol=1e-4, atol=1e-4)


def test_rendezvous_agent_reward_split_is_each_agents_share_by_hand():
    # kills mutants of pair_distance_shares (/(n - 1), / radius, min with R) and of the "agent" branch of
    # Rendezvous.reward (mean over the action dims of one agent, the sign of each term)
    env, p = make("rendezvous", n_agents=3, reward_split="agent")
    s = state_of([[0.0, 0.0], [30.0, 40.0], [90.0, 0.0]], [0.0, 0.0, 0.0])
    # d01 = 50, d02 = 90 -> 70 (R), d12 = 72.1 -> 70
    a = jnp.array([[10.0, math.pi], [0.0, 0.0], [5.0, -math.pi / 2]])
    share = np.array([(50 + 70) / 2, (50 + 70) / 2, (70 + 70) / 2]) / 70
    cost = 0.001 * np.array([1.0, 0.0, 0.25])
    np.testing.assert_allclose(env.reward(s, a, p), -share - cost, rtol=1e-6)
    # their mean is the team reward
    team, _ = make("rendezvous", n_agents=3)
    np.testing.assert_allclose(np.mean(-share - cost), np.asarray(team.reward(s, a, p))[0], rtol=1e-6)


def test_rendezvous_action_cost_normalises_v_by_v_max_and_omega_by_omega_max():
    # kills "action[:, 1] / params.omega_max" -> "/ v_max" and similar: v = 5 of 10, omega = pi/4 of pi
    env, p = make("rendezvous", n_agents=2)
    s = state_of([[10.0, 10.0], [10.0, 10.0]], [0.0, 0.0])  # coincident: no distance term
    a = jnp.array([[5.0, math.pi / 4], [5.0, math.pi / 4]])
    np.testing.assert_allclose(env.reward(s, a, p), [-0.001 * (0.25 + 0.0625) / 2] * 2, rtol=1e-5)


def test_step_env_rewards_the_clipped_action_and_reports_the_order_of_the_new_headings():
    # kills mutants of SwarmEnv.step_env that pass the raw action (or the old state) to the reward and
    # of info["order"] computed from the old headings
    env, p = make("rendezvous", n_agents=3, n_neighbours=2)
    s = state_of([[10.0, 10.0], [90.0, 10.0], [50.0, 90.0]], [0.0, 0.0, 0.0])
    raw = jnp.array([[25.0, 9.0], [-3.0, -9.0], [5.0, 1.0]])  # clipped: (10, pi), (0, -pi), (5, 1)
    _, new, reward, info = env.step_env(jax.random.key(0), s, raw, p)
    a_n = np.array([[1.0, 1.0], [0.0, -1.0], [0.5, 1 / math.pi]])
    dist = float(mean_pair_distance(new.pos, 70.0, 100.0, "walls"))
    np.testing.assert_allclose(reward, [-dist - 0.001 * np.mean(a_n**2)] * 3, rtol=1e-5)
    np.testing.assert_allclose(new.heading, [math.pi * 0.1, -math.pi * 0.1, 0.1], atol=1e-5)
    want_order = abs(np.mean(np.exp(1j * np.array([math.pi * 0.1, -math.pi * 0.1, 0.1]))))
    np.testing.assert_allclose(float(info["order"]), want_order, rtol=1e-5)


# --- shared pieces ---------------------------------------------------------------------------------
def test_wall_features_for_each_of_the_four_walls():
    # kills mutants of wall_features' gap list and wall normals (left pi, right 0, bottom -pi/2, top pi/2),
    # of rel = normal - heading (sign) and of the distance scale 1 / (L / 2); L = 20 here
    pos = jnp.array([[1.0, 10.0], [18.0, 9.0], [9.0, 0.5], [11.0, 16.0]])
    heading = jnp.array([math.pi / 2, math.pi / 2, 0.0, 0.25])
    f = np.asarray(wall_features(pos, heading, 20.0))
    want = [
        [1 / 10, math.cos(math.pi / 2), math.sin(math.pi / 2)],  # left, normal pi: rel = pi/2
        [2 / 10, math.cos(-math.pi / 2), math.sin(-math.pi / 2)],  # right, normal 0: rel = -pi/2
        [0.5 / 10, math.cos(-math.pi / 2), math.sin(-math.pi / 2)],  # bottom, normal -pi/2: rel = -pi/2
        [4 / 10, math.cos(math.pi / 2 - 0.25), math.sin(math.pi / 2 - 0.25)],  # top, normal pi/2
    ]
    np.testing.assert_allclose(f, want, atol=1e-6)


def test_random_actions_fill_the_action_box_uniformly_and_independently():
    # kills mutants of SwarmEnv.random_action: (2u - 1) omega_max, u v_max, the column used for each
    env, p = make("rendezvous", n_agents=4000, neighbour_method="dense")
    a = np.asarray(env.random_action(jax.random.key(0), p))
    v, w = a[:, 0], a[:, 1]
    assert v.min() >= 0.0 and v.max() <= 10.0 and v.min() < 0.05 and v.max() > 9.95
    assert w.min() >= -math.pi and w.max() <= math.pi and w.min() < -3.1 and w.max() > 3.1
    assert abs(v.mean() - 5.0) < 0.2 and abs(w.mean()) < 0.1  # sd of the means: 0.046 and 0.029
    assert abs(np.corrcoef(v, w)[0, 1]) < 0.1


def test_reset_draws_positions_over_the_start_box_and_headings_over_the_circle():
    # kills mutants of SwarmEnv.init_state: the margin on either side, the heading range, speed, omega, t
    env, p = make("rendezvous", n_agents=4000, neighbour_method="dense")
    s = env.init_state(jax.random.key(0), p)
    pos, h = np.asarray(s.pos), np.asarray(s.heading)
    assert pos.min() >= 5.0 and pos.max() <= 95.0 and pos.min() < 5.2 and pos.max() > 94.8
    assert abs(pos[:, 0].mean() - 50.0) < 1.5 and abs(pos[:, 1].mean() - 50.0) < 1.5
    assert abs(np.corrcoef(pos[:, 0], pos[:, 1])[0, 1]) < 0.1
    assert h.min() >= -math.pi and h.max() <= math.pi and h.min() < -3.1 and h.max() > 3.1 and abs(h.mean()) < 0.1
    np.testing.assert_array_equal(s.speed, 0.0)
    np.testing.assert_array_equal(s.omega, 0.0)
    assert int(s.t) == 0
    env, p = make("vicsek", n_agents=5)
    np.testing.assert_allclose(env.init_state(jax.random.key(0), p).speed, 0.03, rtol=1e-6)


def test_eq14_features_of_coincident_agents_use_the_unit_vector_1_0():
    # kills mutants of neighbour_features' d = 0 case: u = (1, 0) (not (2, 0) or (0, 0)), inv = 0
    n = 2
    heading = jnp.array([math.pi / 2, 0.0])
    speed = jnp.array([0.5, 1.0])
    idx = jnp.array([[1], [0]])
    disp = jnp.zeros((n, 1, 2))
    dist = jnp.zeros((n, 1))
    valid = jnp.array([[True], [True]])
    _, p = make("vicsek", n_agents=3)
    p = p.replace(v_max=1.0, radius=2.0)
    f = np.asarray(neighbour_features(heading, speed, idx, disp, dist, valid, p))[:, 0]
    # agent 0 heads north: u = (1, 0) lies at -90 deg; agent 1 heads east: -u lies at 180 deg from it
    np.testing.assert_allclose(f[0], [0.0, 0.0, -1.0, -1.0, 0.0, (0 - 1.0) / 2, (0.5 - 0) / 2, 1.0], atol=1e-6)
    # agent 1 heads east: u = (1, 0) dead ahead; agent 0 heads north: -u lies at +90 deg from it
    np.testing.assert_allclose(f[1], [0.0, 1.0, 0.0, 0.0, 1.0, (1.0 - 0) / 2, (0 - 0.5) / 2, 1.0], atol=1e-6)


def test_a_wall_stops_an_agent_at_every_sub_step_not_only_at_the_end():
    """Kills swarm.integrate mutmut_46 (no upper clip of y inside the sub-steps). Three sub-steps of
    h = 1/3, v = 0.09 (ds = 0.03), a quarter turn per sub-step (omega = 3 pi / 2) from heading 0: up
    from y = 0.98 to the top wall (1.01 clipped to 1.0), left (x 0.5 -> 0.47), then down to 0.97. Left
    above the wall the agent would come down to 0.98 instead."""
    params = EnvParams(world_size=1.0)
    pos, heading = integrate(
        jnp.array([[0.5, 0.98]]), jnp.array([0.0]), jnp.array([[0.09, 1.5 * jnp.pi]]), params, 3, WALLS
    )
    np.testing.assert_allclose(np.asarray(pos), [[0.47, 0.97]], atol=1e-6)
    np.testing.assert_allclose(float(heading[0]), -0.5 * math.pi, atol=1e-6)  # 3 pi / 2, wrapped
