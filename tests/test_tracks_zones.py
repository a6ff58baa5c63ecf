"""The learned reward read as zones (tracks.zones): one-neighbour observations from the arena, and the
radii where a hand-made reward's preference changes sign."""

from __future__ import annotations

import math

import numpy as np
import pytest

from psairl_jax.tracks.zones import (
    compare_radii,
    one_neighbour_observations,
    plot_reward_zones,
    reward_grid,
    sign_changes,
    zone_profile,
)


@pytest.fixture(scope="module")
def arena():
    from psairl_jax.envs.arena import make_arena

    a = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    border = 25.5 * np.stack([np.cos(a), np.sin(a)], -1)
    starts = np.zeros((1, 3, 5))
    starts[0, :, 0] = [0.0, 5.0, -5.0]
    return make_arena(border, starts, dt=0.1, v_max=4.0, omega_max=6.0, n_neighbours=2, expert_speed=2.0)


def test_sign_changes_are_interpolated_and_filtered_by_direction():
    x = np.arange(6.0)
    y = np.array([-2.0, -1.0, 1.0, 0.0, 0.0, -3.0])
    assert sign_changes(x, y) == [1.5, 3.0]
    assert sign_changes(x, y, +1) == [1.5] and sign_changes(x, y, -1) == [3.0]
    assert sign_changes(x, np.ones(6)) == []


def test_one_neighbour_observations_put_one_neighbour_at_the_distance_and_bearing(arena):
    env, params = arena
    obs = one_neighbour_observations(env, params, [1.0, 3.0], [0.0, math.pi / 2])
    assert obs.shape == (2, 2, 2, 8 * 2 + 5)
    r = float(params.radius)
    assert obs[0, 1, 1, :8] == pytest.approx([3.0 / r, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 1.0], abs=1e-5)
    # antiparallel, straight ahead: it faces the focal (theta = 0), velocity difference 2 v / (2 v_max)
    assert obs[1, 0, 0, :8] == pytest.approx([1.0 / r, 1.0, 0.0, 1.0, 0.0, 0.5, 0.0, 1.0], abs=1e-5)
    assert np.all(obs[..., 8:16] == 0.0)  # the third animal is out of view: a padded row
    assert obs[0, 0, 0, 16] == pytest.approx(2.0 / 4.0) and obs[0, 0, 0, 17] == 0.0  # median speed, no turn


def _hand_reward(radius):
    """g = d^3 / 3 - 4 d^2 + 12 d + (3 - d) cos(relative heading): dg/dd = (d - 2)(d - 6) on average
    over the headings, so repulsion below 2, attraction from 2 to 6; alignment preferred below 3."""

    def g(obs, u):
        d = obs[:, 0] * radius
        cos_rel = -(obs[:, 1] * obs[:, 3] + obs[:, 2] * obs[:, 4])  # psi_j - phi_i = b + pi - theta
        return d**3 / 3 - 4 * d**2 + 12 * d + (3 - d) * cos_rel + 0.0 * u[:, 0]

    return g


def test_a_hand_made_reward_changes_sign_at_its_known_radii(arena, tmp_path):
    env, params = arena
    d = np.linspace(0.25, 10.0, 40)
    b = np.linspace(-np.pi, np.pi, 12, endpoint=False)
    obs = one_neighbour_observations(env, params, d, b)
    values = reward_grid(_hand_reward(float(params.radius)), obs, [0.0, 0.0])
    z = zone_profile(values, d, b)
    assert z["radii"]["repulsion"] == pytest.approx(2.0, abs=0.03)
    assert z["radii"]["attraction"] == pytest.approx(6.0, abs=0.03)
    assert z["radii"]["alignment"] == pytest.approx(3.0, abs=1e-3)
    c = compare_radii(z, {"repulsion": 2.5, "alignment": 3.0, "attraction": 6.0})
    assert c["repulsion"]["relative_error"] == pytest.approx(0.2, abs=0.015) and c["alignment"]["true"] == 3.0
    plot_reward_zones(str(tmp_path / "reward_zones.png"), values, z, {"repulsion": 2.0})
    assert (tmp_path / "reward_zones.png").stat().st_size > 10_000


def test_a_reward_without_structure_has_no_radii():
    d, b = np.linspace(0.5, 5, 10), np.zeros(3)
    z = zone_profile(np.zeros((2, 10, 3)), d, b)
    assert z["radii"] == {"repulsion": None, "attraction": None, "alignment": None}
    assert compare_radii(z, {"repulsion": 1.0})["repulsion"]["relative_error"] is None
