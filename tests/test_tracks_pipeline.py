"""Tracks -> demonstrations -> learners -> comparison: the pieces and a tiny end-to-end run on real data."""

from __future__ import annotations

import importlib.util
import json
import os

import numpy as np
import pytest

from psairl_jax.tracks import TracksError, tracks_to_kinematics
from psairl_jax.tracks_pipeline import (
    METRIC,
    TracksOptions,
    build_arena,
    episode_windows,
    prepare_tracks,
    run_tracks,
    segment_frames,
    tracks_demos,
)

HAS_DATA = importlib.util.find_spec("trajectorytools") is not None
needs_data = pytest.mark.skipif(not HAS_DATA, reason="trajectorytools (the tracked example data) is not installed")
# a tiny budget: one PS-AIRL iteration of 2 envs x 20 steps, a 2 x 2 Vicsek grid, 4 rollouts per method
TINY = TracksOptions(
    vicsek_radius_factors=(1.0, float("inf")),
    vicsek_noises=(0.5,),
    vicsek_align_rates=(1.0,),
    vicsek_wall_factors=(0.0, 1.0),
    vicsek_fit_episodes=2,
    seeds=1,
    turn_pairs=400,
)


def _data_file(name: str) -> str:
    spec = importlib.util.find_spec("trajectorytools")
    return os.path.join(os.path.dirname(spec.origin), "data", name)


def _tiny_job(**kw):
    from psairl_jax.pipeline import JobConfig

    over = (("disc_batch", 256), ("disc_steps", 2), ("n_envs", 2), ("n_epochs", 1), ("n_steps", 20))
    return JobConfig(budget=1, eval_seeds=1, eval_episodes=4, airl_overrides=over, **kw)


def test_segment_frames_complete_the_kinematics_with_the_last_frame():
    rng = np.random.default_rng(0)
    pos = np.cumsum(rng.normal(size=(12, 3, 2)), axis=0)
    frames, actions = segment_frames(pos, 0.5)
    st, ac = tracks_to_kinematics(pos, 0.5)
    assert frames.shape == (12, 3, 5) and actions.shape == (11, 3, 2)
    np.testing.assert_allclose(frames[:-1, :, :4], st)
    np.testing.assert_allclose(frames[:, :, :2], pos)
    np.testing.assert_allclose(frames[1:, :, 4], ac[:, :, 1])  # omega of the move that reached frame t
    np.testing.assert_allclose(frames[1:, :, 3], ac[:, :, 0])  # and its speed
    step = pos[-1] - pos[-2]
    np.testing.assert_allclose(np.cos(frames[-1, :, 2] - np.arctan2(step[:, 1], step[:, 0])), 1.0)


def test_episode_windows_cover_a_segment_with_the_fewest_windows():
    assert episode_windows(39, 40) == []
    assert episode_windows(40, 40) == [0]
    assert episode_windows(100, 40) == [0, 30, 60]  # ceil(100 / 40) = 3 windows, last ends at 100
    for n in range(40, 200, 7):
        starts = episode_windows(n, 40)
        covered = np.zeros(n, bool)
        for s in starts:
            covered[s : s + 40] = True
        assert covered.all() and starts[-1] + 40 == n


def test_a_bad_data_file_raises_tracks_error(tmp_path):
    bad = tmp_path / "bad.npy"
    bad.write_bytes(b"not a numpy file at all")
    with pytest.raises(TracksError):
        prepare_tracks(str(bad))
    with pytest.raises(TracksError):
        run_tracks(str(bad), str(tmp_path / "out"), _tiny_job(), progress=False, log=lambda *a: None)
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_the_command_reports_a_bad_data_file_with_exit_status_2(tmp_path, capsys):
    from psairl_jax.run import main

    bad = tmp_path / "bad.csv"
    bad.write_text("frame,id,x\n1,a,2\n")
    code = main(["--scenario", "tracks", "--data", str(bad), "--out", str(tmp_path / "o"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: Cannot load tracks from") and "Traceback" not in err


def test_a_fresh_normaliser_is_the_identity_so_bc_can_share_the_policy_rollout():
    from psairl_jax import normalizer

    obs = np.random.default_rng(0).uniform(-2, 2, size=(5, 13)).astype(np.float32)
    np.testing.assert_allclose(normalizer.normalize(normalizer.init(13), obs), obs, rtol=1e-6, atol=1e-6)


@needs_data
def test_tracks_become_demonstrations_in_the_simulated_schema():
    data = prepare_tracks(_data_file("test_trajectories_idtrackerai.npy"))
    env, params, _ = build_arena(data, 10, 40)
    demos = tracks_demos(data, env, params, episode_steps=40, seed=0)
    m = demos.n_episodes
    # one column per track: fish 7, 3 and 1 are lost for more than --max-gap 5 frames in the training
    # part (raw frames 224-232, 246-254, 239-261) and re-found at rows 117, 128, 131 (every 2nd frame)
    np.testing.assert_array_equal(np.argwhere(data.train.breaks), [[117, 7], [128, 3], [131, 1]])
    assert demos.obs.shape == (m, 40, 11, env.obs_size) and m >= 2
    assert demos.meta["source"] == "tracks" and demos.meta["scenario"] == "arena"
    assert demos.meta["n_agents"] == 11 and demos.meta["obs_size"] == env.obs_size
    np.testing.assert_array_equal(demos.truncated[:, -1], True)
    assert not demos.truncated[:, :-1].any()
    np.testing.assert_array_equal(demos.next_obs[:, :-1], demos.obs[:, 1:])  # obs of t + 1
    v, w = demos.actions[..., 0], demos.actions[..., 1]
    assert v.min() >= 0 and v.max() <= data.v_max + 1e-5 and np.abs(w).max() <= data.omega_max + 1e-5
    # the action box is the 99th percentile of the training speeds and |omega|
    speeds = data.train.actions[data.train.valid][:, 0]  # measured transitions only
    assert data.v_max == pytest.approx(np.percentile(speeds, 99))
    assert data.arena_source == "bounding_box"  # this file has no setup points
    assert 0.65 < len(data.train_starts) / (len(data.train_starts) + len(data.test_starts)) < 0.75


@needs_data
def test_the_border_polygon_bounds_the_arena_when_present():
    data = prepare_tracks(_data_file("trajectories_with_points.npy"))
    assert data.arena_source == "border" and data.polygon.shape == (16, 2) and data.n_agents == 15


@needs_data
def test_a_tiny_end_to_end_run_writes_the_comparison(tmp_path, strict_json):
    out = tmp_path / "fish8"
    data = _data_file("test_trajectories_idtrackerai.npy")
    res = run_tracks(data, str(out), _tiny_job(), progress=False, log=lambda *a: None, options=TINY)
    methods = {"ps_airl", "bc", "vicsek", "random"}
    for k in (
        "scenario",
        "data",
        "agents",
        "seed",
        "metric",
        "distances",
        "normalised_distances",
        "mean_normalised_distance",
        "timings_s",
        "config",
    ):
        assert k in res
    assert res["scenario"] == "tracks" and res["metric"] == METRIC and res["agents"] == 8
    assert set(res["distances"]) == methods and set(res["mean_normalised_distance"]) == methods
    assert set(res["distances"]["random"]) == {"speed", "turning_rate", "nn_distance", "polarisation", "milling"}
    assert res["mean_normalised_distance"]["random"] == 1.0
    assert all(np.isfinite(v) for v in res["mean_normalised_distance"].values())
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["mean_normalised_distance"] == res["mean_normalised_distance"]
    summary = (out / "summary.md").read_text()
    for label in ("PS-AIRL", "Behavioral cloning", "Vicsek (fitted)", "Random", "| **mean** |"):
        assert label in summary
    for name in ("trajectories.png", "histograms.png", "reward_map_g.png", "vicsek_grid.json", "demos.npz"):
        assert (out / name).stat().st_size > 0
    assert len(json.loads((out / "vicsek_grid.json").read_text())) == 4  # the 2 x 1 x 1 x 2 grid
    assert {"results.json", "config.json", "vicsek_grid.json"} <= set(strict_json(out))
    # the field's turning-side scores at 0.5 s and 1 s, and the learned reward read as zones (issue 24)
    by_h = res["turning_side"]["by_horizon"]
    assert set(by_h) == {"0.5", "1"} and by_h["1"]["horizon_steps"] == 2 * by_h["0.5"]["horizon_steps"]
    for h in by_h.values():
        assert set(h["auc"]) == {"ps_airl", "bc", "vicsek"} and all(0.0 <= v <= 1.0 for v in h["auc"].values())
        assert h["gain"]["bc"] == pytest.approx(h["accuracy"]["bc"] - h["majority"])
    assert by_h["0.5"]["accuracy"] == res["turning_side"]["accuracy"]  # --turn-horizon 0.5: the same pairs
    assert set(res["reward_zones"]["radii"]) == {"repulsion", "attraction", "alignment"}
    assert (out / "reward_zones.png").stat().st_size > 0
    assert "Turning side as the field scores it" in summary and "reward_zones.png" in summary


def test_the_tracks_job_trains_ps_airl_with_its_own_defaults_and_the_config_wins():
    from psairl_jax.config import JobConfig, default_airl_config
    from psairl_jax.tracks_pipeline import TRACKS_AIRL_DEFAULTS, airl_config_for

    base = default_airl_config("arena", 8, 10, 1)
    cfg = airl_config_for(JobConfig(scenario="tracks"), 8, 10)
    assert TRACKS_AIRL_DEFAULTS == {"lr": 1e-3, "bc_warm_start": 500}
    assert (
        (float(cfg.hparams.lr), cfg.airl.bc_warm_start)
        == (1e-3, 500)
        != (float(base.hparams.lr), base.airl.bc_warm_start)
    )
    assert cfg.n_iterations == 160 and cfg.hparams.disc_lr == base.hparams.disc_lr  # the rest as the pipeline's
    mine = airl_config_for(JobConfig(scenario="tracks", airl_overrides=(("lr", 3e-3), ("bc_warm_start", 2000))), 8, 10)
    assert (float(mine.hparams.lr), mine.airl.bc_warm_start) == (3e-3, 2000)  # --config overrides win
