"""Mirror symmetry (tracks.mirror): the reflection of observations, actions and demonstrations, checked
on hand-made observations and against the arena's own observation of the reflected school."""

from __future__ import annotations

import math

import numpy as np
import pytest

from psairl_jax.tracks.mirror import mirror_actions, mirror_demos, mirror_observations, mirror_states


def _row(d, bearing, theta, dv, valid=1.0):
    return [d, math.cos(bearing), math.sin(bearing), math.cos(theta), math.sin(theta), dv[0], dv[1], valid]


def test_a_neighbour_at_bearing_b_appears_at_minus_b_and_reflecting_twice_is_the_identity():
    k = 2
    own = [0.5, 0.25, 0.8, math.cos(1.0), math.sin(1.0)]  # v, omega, d_wall, wall bearing 1 rad
    obs = np.array([_row(0.3, 0.7, -2.0, (0.1, 0.2)) + [0.0] * 8 + own], np.float32)  # second row: padding
    m = mirror_observations(obs, k)
    assert m[0, :8] == pytest.approx(_row(0.3, -0.7, 2.0, (0.1, -0.2)), abs=1e-6)
    assert np.all(m[0, 8:16] == 0.0)  # padded rows stay zero
    assert m[0, 16:] == pytest.approx([0.5, -0.25, 0.8, math.cos(-1.0), math.sin(-1.0)], abs=1e-6)
    assert np.array_equal(mirror_observations(m, k), obs)
    a = np.array([[1.5, 0.4], [0.2, -3.0]])
    assert np.array_equal(mirror_actions(a), [[1.5, -0.4], [0.2, 3.0]])  # omega flips, speed does not
    assert np.array_equal(mirror_actions(mirror_actions(a)), a)
    assert np.array_equal(mirror_states([[1.0, 2.0, 0.5, 3.0]]), [[1.0, -2.0, -0.5, 3.0]])
    with pytest.raises(ValueError, match="features"):
        mirror_observations(obs, 3)


def test_the_reflection_is_the_arena_observation_of_the_reflected_school():
    import jax.numpy as jnp

    from psairl_jax.envs.arena import make_arena

    rng = np.random.default_rng(0)
    n, k = 6, 3
    frame = np.concatenate([rng.uniform(-4, 4, (n, 2)), rng.uniform(-3, 3, (n, 1)), rng.uniform(0.5, 2, (n, 2))], -1)
    border = np.array([[-5.0, -4.0], [6.0, -5.0], [7.0, 3.0], [-4.0, 6.0]])  # not symmetric under y -> -y
    flip = np.array([1.0, -1.0, -1.0, 1.0, -1.0])  # (x, y, phi, v, omega)
    kw = dict(dt=0.1, v_max=2.0, omega_max=3.0, n_neighbours=k)
    env, params = make_arena(border, frame[None], **kw)
    env_m, params_m = make_arena(border * [1.0, -1.0], (frame * flip)[None], **kw)
    obs = np.asarray(env.observe(env.state_from_array(jnp.asarray(frame, jnp.float32)), params))
    obs_m = np.asarray(env_m.observe(env_m.state_from_array(jnp.asarray(frame * flip, jnp.float32)), params_m))
    assert np.abs(obs).max() > 0.1 and np.abs(obs[:, [2, 4, 6]]).max() > 0.05  # the flipped features are nonzero
    assert obs_m == pytest.approx(mirror_observations(obs, k), abs=2e-5)


def test_mirror_demos_doubles_the_episodes_and_keeps_the_mask():
    from psairl_jax import demos as demos_io

    m, t, n, k = 2, 3, 4, 1
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(m, t, n, 8 * k + 5)).astype(np.float32)
    meta = demos_io.make_meta(
        scenario="arena",
        n_agents=n,
        n_neighbours=k,
        obs_size=8 * k + 5,
        env_params={},
        seed=0,
        expert_score=None,
        source="tracks",
    )
    mask = rng.uniform(size=(m, t, n)) < 0.7
    d = demos_io.Demonstrations(
        obs=obs,
        actions=rng.normal(size=(m, t, n, 2)).astype(np.float32),
        next_obs=obs,
        states=rng.normal(size=(m, t, n, 4)).astype(np.float32),
        truncated=np.zeros((m, t), bool),
        meta=meta,
        mask=mask,
    )
    dm = mirror_demos(d, k)
    assert dm.n_episodes == 4 and dm.meta["mirrored"] and np.array_equal(dm.mask, np.concatenate([mask, mask]))
    assert np.array_equal(dm.actions[2:, ..., 1], -d.actions[..., 1]) and np.array_equal(dm.obs[:2], d.obs)
    assert dm.flat()[0].shape[0] == 2 * int(mask.sum())


def test_the_mirror_flag_is_off_by_default_and_doubles_the_job_demonstrations(tmp_path):
    from psairl_jax.run import build_parser
    from psairl_jax.tracks.data import build_arena, prepare_tracks, tracks_demos
    from psairl_jax.tracks.options import TracksOptions, given_tracks_flags, tracks_options
    from psairl_jax.tracks.synthetic import synthetic_school

    parse = lambda *f: build_parser().parse_args(["--scenario", "tracks", "--data", "x.npy", *f])  # noqa: E731
    assert tracks_options(parse()).mirror is False and tracks_options(parse("--mirror")).mirror is True
    assert given_tracks_flags(parse("--mirror")) == ["--mirror"] and given_tracks_flags(parse()) == []
    with pytest.raises(ValueError, match="--mirror"):
        TracksOptions(mirror=1)
    path = tmp_path / "s.npy"
    np.save(path, synthetic_school(5, 200, seed=0, missing=0.05), allow_pickle=True)
    options = TracksOptions(episode_steps=10)
    data = prepare_tracks(path, options)
    env, params, _ = build_arena(data, 3, 10)
    plain = tracks_demos(data, env, params, episode_steps=10, seed=0)
    both = tracks_demos(data, env, params, episode_steps=10, seed=0, mirror=True)
    assert both.n_episodes == 2 * plain.n_episodes and both.flat()[0].shape[0] == 2 * plain.flat()[0].shape[0]
    assert np.array_equal(both.obs[plain.n_episodes :], mirror_observations(plain.obs, 3))


def test_the_mirror_flag_is_refused_for_the_simulated_scenarios(tmp_path, capsys):
    from psairl_jax.run import main

    assert main(["--scenario", "vicsek", "--mirror", "--out", str(tmp_path / "o")]) == 2
    assert "--mirror is read only by --scenario tracks" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
