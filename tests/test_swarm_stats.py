"""Hand-computed checks of the swarm statistics in psairl_jax.swarm_stats."""

import numpy as np
import pytest

from psairl_jax import swarm_stats as ss


def straight_line(t=5, dt=0.5):
    """Agent 0 moves +x at 2 units/s, agent 1 moves +y at 4 units/s; pos [T, 2, 2]."""
    time = np.arange(t) * dt
    a = np.stack([2.0 * time, np.zeros(t)], -1)
    b = np.stack([np.full(t, 10.0), 4.0 * time], -1)
    return np.stack([a, b], axis=1)


def circle(t=50, dt=0.1, omega=0.8, radius=3.0):
    ang = omega * np.arange(t) * dt
    return np.stack([radius * np.cos(ang), radius * np.sin(ang)], -1)[:, None, :]


def test_speeds_of_two_agents_moving_in_straight_lines():
    pos = straight_line(t=5, dt=0.5)
    s = ss.speeds(pos, 0.5)
    assert s.shape == (4 * 2,)
    np.testing.assert_allclose(s.reshape(4, 2), [[2.0, 4.0]] * 4)


def test_turning_rate_of_a_circle_at_constant_angular_velocity():
    for omega in (0.8, -1.5):
        r = ss.turning_rates(circle(omega=omega), 0.1)
        assert r.shape == (48,)
        np.testing.assert_allclose(r, omega, atol=1e-9)


def test_turning_rate_is_zero_on_straight_lines_and_skips_stationary_agents():
    pos = straight_line()
    np.testing.assert_allclose(ss.turning_rates(pos, 0.5), 0.0, atol=1e-12)
    still = np.concatenate([pos, np.repeat(pos[-1:], 3, axis=0)], axis=0)  # both stop for 3 steps
    r = ss.turning_rates(still, 0.5)
    assert r.shape == (3 * 2,)  # only the pairs of moving steps remain


def test_turning_rate_wraps_across_pi():
    # heading goes from just below +pi to just above -pi: a small counter-clockwise turn
    a, b = np.pi - 0.05, -np.pi + 0.05
    pts = np.array([[0.0, 0.0], [np.cos(a), np.sin(a)]])
    pts = np.vstack([pts, pts[-1] + [np.cos(b), np.sin(b)]])[:, None, :]
    np.testing.assert_allclose(ss.turning_rates(pts, 1.0), [0.1], atol=1e-9)


def test_nearest_neighbour_distances_on_a_three_point_layout():
    frame = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    pos = np.stack([frame, frame + 7.0])  # translation does not matter
    np.testing.assert_allclose(ss.nearest_neighbour_distances(pos), [3.0, 3.0, 4.0] * 2)


def test_periodic_box_uses_the_minimum_image():
    pos = np.array([[[0.1, 0.5], [0.9, 0.5]], [[0.9, 0.5], [0.1, 0.5]]])  # [T=2, N=2, 2]
    np.testing.assert_allclose(ss.nearest_neighbour_distances(pos, box=1.0), 0.2)
    np.testing.assert_allclose(ss.speeds(pos, 1.0, box=1.0), 0.2)
    np.testing.assert_allclose(ss.headings_from_positions(pos, box=1.0), [[np.pi, 0.0]])


def test_polarisation_is_one_when_aligned_and_zero_for_opposite_headings():
    np.testing.assert_allclose(ss.polarisation(np.full((3, 7), 1.2)), 1.0)
    np.testing.assert_allclose(ss.polarisation(np.array([[0.3, 0.3 + np.pi]])), 0.0, atol=1e-12)
    np.testing.assert_allclose(ss.polarisation(np.array([[0.0, np.pi / 2]])), np.sqrt(0.5))


def ring(n=8, radius=2.0, centre=(1.0, -3.0)):
    ang = 2 * np.pi * np.arange(n) / n
    return np.stack([centre[0] + radius * np.cos(ang), centre[1] + radius * np.sin(ang)], -1), ang


def test_milling_is_one_for_tangential_motion_and_zero_for_radial_motion():
    pts, ang = ring()
    pos = pts[None]
    np.testing.assert_allclose(ss.milling(pos, (ang + np.pi / 2)[None]), [1.0])
    np.testing.assert_allclose(ss.milling(pos, (ang - np.pi / 2)[None]), [1.0])  # clockwise
    np.testing.assert_allclose(ss.milling(pos, ang[None]), [0.0], atol=1e-12)
    np.testing.assert_allclose(ss.milling(pos, np.zeros((1, 8))), [0.0], atol=1e-12)  # aligned


def test_headings_from_positions():
    h = ss.headings_from_positions(straight_line())
    assert h.shape == (4, 2)
    np.testing.assert_allclose(h, [[0.0, np.pi / 2]] * 4)


def test_wasserstein_hand_values():
    assert ss.wasserstein_1d([0.0], [1.0]) == pytest.approx(1.0)
    assert ss.wasserstein_1d([0.0, 1.0], [0.0, 1.0]) == pytest.approx(0.0)
    assert ss.wasserstein_1d([0.0, 2.0], [1.0]) == pytest.approx(1.0)
    # half the mass moves from 0 to 1: W1 = 0.5
    assert ss.wasserstein_1d([0.0, 0.0], [0.0, 1.0]) == pytest.approx(0.5)
    x = np.random.default_rng(0).normal(size=40)
    assert ss.wasserstein_1d(x, x + 2.5) == pytest.approx(2.5)
    assert ss.wasserstein_1d(x + 2.5, x) == pytest.approx(2.5)


def test_wasserstein_agrees_with_scipy_on_unequal_sizes():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(1)
    for n, m in [(1, 9), (17, 5), (200, 333)]:
        a, b = rng.normal(size=n), rng.exponential(size=m) - 0.5
        assert ss.wasserstein_1d(a, b) == pytest.approx(scipy_stats.wasserstein_distance(a, b))


def test_wasserstein_rejects_empty_or_non_finite_samples():
    with pytest.raises(ValueError):
        ss.wasserstein_1d([], [1.0])
    with pytest.raises(ValueError):
        ss.wasserstein_1d([np.nan], [1.0])
    with pytest.raises(ValueError):
        ss.wasserstein_1d(np.zeros((2, 2)), [1.0])


def test_compare_normalises_the_baseline_to_exactly_one():
    rng = np.random.default_rng(2)
    real = {"speed": rng.normal(1.0, 0.1, 300), "milling": rng.uniform(0.5, 1.0, 100)}
    sims = {
        "random": {"speed": rng.normal(3.0, 1.0, 200), "milling": rng.uniform(0, 1, 80)},
        "ps_airl": {"speed": rng.normal(1.1, 0.1, 200), "milling": rng.uniform(0.45, 1.0, 80)},
    }
    dist, norm, mean = ss.compare(real, sims)
    assert norm["random"] == {"speed": 1.0, "milling": 1.0}
    assert mean["random"] == 1.0
    for s in real:
        assert dist["ps_airl"][s] == pytest.approx(ss.wasserstein_1d(sims["ps_airl"][s], real[s]))
        assert norm["ps_airl"][s] == pytest.approx(dist["ps_airl"][s] / dist["random"][s])
    assert mean["ps_airl"] == pytest.approx(np.mean(list(norm["ps_airl"].values())))
    assert mean["ps_airl"] < 1.0


def test_compare_guards_a_zero_baseline_distance():
    real = {"x": np.array([1.0, 2.0])}
    sims = {
        "random": {"x": np.array([2.0, 1.0])},
        "same": {"x": np.array([1.0, 2.0])},
        "off": {"x": np.array([5.0])},
    }
    _, norm, _ = ss.compare(real, sims)
    assert norm["random"]["x"] == 1.0 and norm["same"]["x"] == 1.0
    assert norm["off"]["x"] == float("inf")


def test_compare_rejects_a_missing_baseline_or_statistic():
    real = {"x": np.ones(3)}
    with pytest.raises(ValueError):
        ss.compare(real, {"bc": {"x": np.ones(3)}})
    with pytest.raises(ValueError):
        ss.compare(real, {"random": {"y": np.ones(3)}})


def test_all_statistics_keys_and_shapes():
    t, n = 6, 4
    rng = np.random.default_rng(3)
    pos = np.cumsum(rng.normal(size=(t, n, 2)), axis=0)
    stats = ss.all_statistics(pos, 0.2)
    assert tuple(stats) == ss.STATISTICS
    assert stats["speed"].shape == ((t - 1) * n,)
    assert stats["turning_rate"].shape == ((t - 2) * n,)
    assert stats["nn_distance"].shape == (t * n,)
    assert stats["polarisation"].shape == (t - 1,)
    assert stats["milling"].shape == (t - 1,)
    assert all(v.ndim == 1 and np.all(np.isfinite(v)) for v in stats.values())
    assert np.all((stats["milling"] >= 0) & (stats["milling"] <= 1 + 1e-12))


def test_all_statistics_of_a_rotating_ring_mills():
    pts, ang = ring(n=10, centre=(0.0, 0.0))
    omega, dt = 0.3, 0.1
    frames = [np.stack([2 * np.cos(ang + omega * k * dt), 2 * np.sin(ang + omega * k * dt)], -1) for k in range(20)]
    stats = ss.all_statistics(np.stack(frames), dt)
    np.testing.assert_allclose(stats["milling"], 1.0, atol=1e-6)
    np.testing.assert_allclose(stats["turning_rate"], omega, atol=1e-9)
    np.testing.assert_allclose(stats["polarisation"], 0.0, atol=1e-9)


def test_bad_shapes_raise_value_error():
    with pytest.raises(ValueError):
        ss.speeds(np.zeros((4, 3)), 0.1)
    with pytest.raises(ValueError):
        ss.speeds(np.zeros((1, 3, 2)), 0.1)
    with pytest.raises(ValueError):
        ss.speeds(np.zeros((4, 3, 2)), 0.0)
    with pytest.raises(ValueError):
        ss.nearest_neighbour_distances(np.zeros((4, 1, 2)))
    with pytest.raises(ValueError):
        ss.milling(np.zeros((4, 3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError):
        ss.polarisation(np.zeros(5))
