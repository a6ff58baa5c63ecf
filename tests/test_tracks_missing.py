"""Missing detections as data: kinematics around gaps, masked demonstrations, absent animals in observations,
masked statistics, the demonstrations mask on disk, and the turning-side score. The recordings with missing
detections are built here (knock-outs from the shipped 15-fish recording, synthetic schools)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax import demos as demos_io
from psairl_jax import swarm_stats
from psairl_jax.envs.arena import make_arena
from psairl_jax.tracks import fill_absent, load_tracks, part_kinematics, segment_frames
from psairl_jax.tracks.data import build_arena, observe_part, part_tracks, prepare_tracks, tracks_demos
from psairl_jax.tracks.identity import split_columns
from psairl_jax.tracks.options import TracksOptions
from psairl_jax.tracks.stats import masked_statistics
from psairl_jax.tracks.synthetic import knock_out, synthetic_school
from psairl_jax.tracks.turning import accuracy, simulate_turns, turning_pairs

HAS_DATA = importlib.util.find_spec("trajectorytools") is not None
needs_data = pytest.mark.skipif(not HAS_DATA, reason="trajectorytools (the tracked example data) is not installed")


def _data_file(name: str) -> str:
    return os.path.join(os.path.dirname(importlib.util.find_spec("trajectorytools").origin), "data", name)


def _paths(t: int = 60, n: int = 3, dt: float = 0.1) -> np.ndarray:
    s = np.arange(t)[:, None] * dt
    i = np.arange(n)[None]
    heading = 0.6 * np.sin(0.8 * s + i)
    vel = (1.0 + 0.3 * np.cos(s + i))[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    return np.cumsum(vel * dt, axis=0) + 4.0 * i[..., None]


@pytest.fixture(scope="module")
def knocked15(tmp_path_factory):
    """The shipped 15-fish recording with detections knocked out at random (2 %) and in long runs:
    fish 3 lost for frames 300-399, fish 7 for 650-689, fish 11 for frames 100-102 (a short gap)."""
    if not HAS_DATA:
        pytest.skip("trajectorytools (the tracked example data) is not installed")
    src = load_tracks(_data_file("trajectories_with_points.npy"))
    pos = knock_out(src.positions, np.random.default_rng(0), fraction=0.02, run_share=0.0)
    pos[95:108, 11] = src.positions[95:108, 11]  # around the short gap, every detection is kept
    pos[300:400, 3] = np.nan
    pos[650:690, 7] = np.nan
    pos[100:103, 11] = np.nan
    path = tmp_path_factory.mktemp("knocked") / "fish15_knocked.npy"
    np.save(
        path,
        {
            "trajectories": pos,
            "frames_per_second": src.fps,
            "body_length": src.body_length,
            "setup_points": src.setup_points,
        },
        allow_pickle=True,
    )
    return str(path), src, pos


# --------------------------------------------------------------------------------------------------
# Kinematics around gaps
# --------------------------------------------------------------------------------------------------


def test_part_kinematics_difference_each_run_of_detections_on_its_own():
    pos = _paths()
    pos[20:25, 1] = np.nan  # a gap: runs 0-19 and 25-59
    pos[40, 2] = np.nan
    pos[42, 2] = np.nan  # a lone detection at 41
    kin = part_kinematics(pos, 0.1, skip_first=2)
    assert kin.frames.shape == (60, 3, 5) and kin.valid.shape == (59, 3)
    np.testing.assert_array_equal(kin.valid[:, 0], np.arange(59) >= 2)  # fully tracked: all but the first 2
    want1 = np.zeros(59, bool)
    want1[2:19] = True  # run 0..19: transitions 2..18 (19 -> 20 is missing)
    want1[27:59] = True  # run 25..59: from 25 + 2
    np.testing.assert_array_equal(kin.valid[:, 1], want1)
    assert not kin.present[41, 2] and not kin.valid[39:45, 2].any()  # the lone detection counts as absent
    f, a = segment_frames(pos[25:, 1:2], 0.1)
    np.testing.assert_allclose(kin.frames[25:, 1], f[:, 0])
    np.testing.assert_allclose(kin.actions[25:59, 1], a[:, 0])
    assert np.isnan(kin.positions[20:25, 1]).all() and (kin.frames[20:25, 1] == 0).all()


def test_fill_absent_takes_the_nearest_detection_in_time():
    frames = np.arange(10.0)[:, None, None] * np.ones((10, 2, 5))
    present = np.ones((10, 2), bool)
    present[3:7, 1] = False  # nearest: 2, 2, 7, 7 (ties go to the earlier one)
    present[:4, 0] = False  # before the first detection: the first one
    out = fill_absent(frames, present)
    np.testing.assert_array_equal(out[:, 1, 0], [0, 1, 2, 2, 2, 7, 7, 7, 8, 9])
    np.testing.assert_array_equal(out[:, 0, 0], [4, 4, 4, 4, 4, 5, 6, 7, 8, 9])


# --------------------------------------------------------------------------------------------------
# Statistics of what was observed
# --------------------------------------------------------------------------------------------------


def test_masked_statistics_equal_swarm_stats_with_nothing_missing_and_skip_absent_animals():
    pos = _paths(40, 4)
    full = masked_statistics(pos, 0.1)
    for k, v in swarm_stats.all_statistics(pos, 0.1).items():
        np.testing.assert_allclose(full[k], v)
    with_ghost = np.concatenate([pos, np.full((40, 1, 2), np.nan)], axis=1)  # a fifth animal never seen
    ghost = masked_statistics(with_ghost, 0.1)
    for k, v in swarm_stats.all_statistics(pos, 0.1).items():
        np.testing.assert_allclose(ghost[k], v, err_msg=k)
    gap = pos.copy()
    gap[10:15, 0] = np.nan
    st = masked_statistics(gap, 0.1)
    assert st["speed"].size == 39 * 4 - 6  # steps 9 -> 10 ... 14 -> 15 of animal 0 are unobserved
    assert all(np.isfinite(v).all() for v in st.values())


# --------------------------------------------------------------------------------------------------
# Absent animals in the observations; masked demonstrations
# --------------------------------------------------------------------------------------------------


@needs_data
def test_an_absent_animal_is_no_ones_neighbour_and_its_row_is_zero():
    data = prepare_tracks(_data_file("test_trajectories_idtrackerai.npy"))
    env, params, _ = build_arena(data, 10, 40)
    kin = data.train
    t = int(np.flatnonzero(kin.present.all(axis=1))[5])
    present = kin.present[t : t + 1].copy()
    present[0, 2] = False  # fish 2 undetected at frame t
    frames = np.where(present[..., None], kin.frames[t : t + 1], 0.0)
    gone = dataclasses.replace(
        kin,
        positions=kin.positions[t : t + 1],
        frames=frames,
        present=present,
        actions=kin.actions[t : t + 1],
        valid=kin.valid[t : t + 1],
    )
    obs = observe_part(env, params, gone)[0]  # [8, D]
    np.testing.assert_array_equal(obs[2], 0.0)
    rows = obs[:, : 10 * 8].reshape(8, 10, 8)
    np.testing.assert_array_equal(rows[np.arange(8) != 2, :6, -1], 1.0)  # 6 neighbours left ...
    np.testing.assert_array_equal(rows[np.arange(8) != 2, 6:], 0.0)  # ... the rest are zero rows, valid 0
    # the same as an arena without that animal
    keep = np.arange(8) != 2
    env7, p7 = make_arena(
        data.polygon,
        data.train_starts[:, keep],
        dt=data.clean.dt,
        v_max=data.v_max,
        omega_max=data.omega_max,
        n_neighbours=10,
        radius=float(params.radius),
    )
    obs7 = np.asarray(env7.observe_frames(jnp.asarray(kin.frames[t : t + 1, keep], jnp.float32), p7))[0]
    np.testing.assert_allclose(obs[keep], obs7, atol=1e-5)


@needs_data
def test_knocked_out_detections_become_masked_transitions(knocked15):
    path, src, pos = knocked15
    options = TracksOptions(max_gap=5)
    data = prepare_tracks(path, options)
    assert data.n_agents == 15 and data.missing["raw"] > 0.02
    # the 3-frame gap of fish 11 (frames 100-102) is filled linearly: present after cleaning (every 2nd frame)
    clean = data.clean
    assert clean.present[50:52, 11].all()
    np.testing.assert_allclose(
        clean.positions[51, 11], (pos[99, 11] + 3 * (pos[103, 11] - pos[99, 11]) / 4) / src.body_length, rtol=1e-9
    )
    assert not clean.present[150:200, 3].any()  # the long gap stays: fish 3 is absent there
    env, params, _ = build_arena(data, 10, 40)
    demos = tracks_demos(data, env, params, episode_steps=40, seed=0)
    m = demos.mask
    assert m.shape == demos.obs.shape[:3] and 0.0 < 1.0 - m.mean() < 0.5
    # re-found after more than --max-gap frames, each a new track (its own column): fish 3 at raw frame
    # 400 (row 200), fish 6 at 536 (the file's own 8-frame gap, row 268), fish 7 at 690 (row 345)
    kin, starts = data.train, tracks_demos_starts(data, 40)
    np.testing.assert_array_equal(np.argwhere(kin.breaks), [[200, 3], [268, 6], [345, 7]])
    assert m.shape[2] == 15 + 3
    present = split_columns(kin.present, part_tracks(kin), False)  # [T, J]: each track inside its stretch
    # every transition learned from has the animal at t and t + 1; every absent one is masked, with zero rows
    for e, w in enumerate(starts):
        pres_t, pres_t1 = present[w : w + 40], present[w + 1 : w + 41]
        assert not (m[e] & ~(pres_t & pres_t1)).any()
        np.testing.assert_array_equal(demos.obs[e][~pres_t], 0.0)
    obs, acts, next_obs = demos.flat()
    assert obs.shape[0] == m.sum() and not (np.abs(obs).sum(axis=1) == 0).any()
    from psairl_jax.train import expert_from_demos

    assert int(expert_from_demos(demos, params).rows()) == int(m.sum())


def tracks_demos_starts(data, steps: int) -> list[int]:
    from psairl_jax.tracks.data import episode_windows

    return [w for w in episode_windows(data.train.n_frames - 1, steps) if data.train.valid[w : w + steps].any()]


def test_a_synthetic_school_with_missing_detections_needs_no_fully_tracked_stretch(tmp_path):
    rec = synthetic_school(n_animals=60, n_frames=240, fps=30.0, seed=3, missing=0.08)
    assert np.isnan(rec["trajectories"][..., 0]).mean() >= 0.07
    assert not np.isfinite(rec["trajectories"]).all(axis=(1, 2)).any()  # no frame has all 60 tracked
    path = tmp_path / "school.npy"
    np.save(path, rec, allow_pickle=True)
    data = prepare_tracks(str(path))
    longest = max([e - s for s, e in data.clean.segments(1)] or [0])
    assert data.n_agents + len(data.clean.dropped) == 60 and data.n_agents >= 50  # some lost too long: dropped
    assert longest < 40  # the old fully tracked episodes of 40 steps were impossible
    env, params, _ = build_arena(data, 10, 40)
    demos = tracks_demos(data, env, params, episode_steps=40, seed=0)
    assert demos.n_episodes >= 2 and 0.99 > demos.mask.mean() > 0.5


# --------------------------------------------------------------------------------------------------
# The mask on disk
# --------------------------------------------------------------------------------------------------


def _small_demos(mask=True):
    rng = np.random.default_rng(0)
    m, t, n, d = 2, 3, 4, 13
    arr = lambda *s: rng.normal(size=s).astype(np.float32)  # noqa: E731
    meta = demos_io.make_meta("arena", n, 1, d, {"dt": 0.1}, 0, None, "tracks")
    mk = rng.uniform(size=(m, t, n)) > 0.3 if mask else None
    return demos_io.Demonstrations(
        arr(m, t, n, d), arr(m, t, n, 2), arr(m, t, n, d), arr(m, t, n, 4), np.zeros((m, t), bool), meta, mask=mk
    )


def test_the_mask_round_trips_and_flat_leaves_masked_rows_out(tmp_path):
    demos = _small_demos()
    demos_io.save_demos(tmp_path / "d.npz", demos)
    back = demos_io.load_demos(tmp_path / "d.npz")
    assert back == demos and back.meta["format_version"] == demos_io.FORMAT_VERSION == 3
    obs, acts, nxt = back.flat()
    keep = demos.mask.reshape(-1)
    np.testing.assert_array_equal(obs, demos.obs.reshape(-1, 13)[keep])
    np.testing.assert_array_equal(acts, demos.actions.reshape(-1, 2)[keep])
    assert back.subset(1).mask.shape == (1, 3, 4)
    assert demos != _small_demos(mask=False)
    with pytest.raises(demos_io.DemosError, match="'mask'"):
        demos_io.Demonstrations(
            demos.obs,
            demos.actions,
            demos.next_obs,
            demos.states,
            demos.truncated,
            demos.meta,
            mask=np.ones((2, 3), bool),
        )


def test_a_version_1_file_without_a_mask_still_loads(tmp_path):
    demos = _small_demos(mask=False)
    path = tmp_path / "v1.npz"
    meta = json.dumps({**demos.meta, "format_version": 1})
    np.savez(path, **{k: getattr(demos, k) for k in demos_io.ARRAY_NAMES}, meta=np.array(meta))
    with zipfile.ZipFile(path) as zf:
        assert "mask.npy" not in zf.namelist()
    back = demos_io.load_demos(path)
    assert back.mask is None and back.meta["format_version"] == 1
    assert back.flat()[0].shape == (2 * 3 * 4, 13)


# --------------------------------------------------------------------------------------------------
# Turning side
# --------------------------------------------------------------------------------------------------


def test_turning_side_of_animals_circling_left_and_of_policies_turning_each_way():
    dt, t, n = 0.1, 40, 3
    ang = np.arange(t)[:, None] * 0.2 + np.arange(n)[None] * 2.0  # every animal circles counter-clockwise
    pos = 3.0 * np.stack([np.cos(ang), np.sin(ang)], -1) + 10.0
    pos[10:14, 1] = np.nan  # unscored while missing
    kin = part_kinematics(pos, dt)
    pairs = turning_pairs(kin, dt, 0.5, 10_000)
    assert pairs.horizon == 5 and pairs.n_pairs > 0 and (pairs.side[pairs.ok] == 1).all() and pairs.majority == 1.0
    assert not pairs.ok[np.isin(pairs.frames, np.arange(6, 14)), 1].any()
    box = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]])
    env, params = make_arena(box, kin.frames[2:3], dt=dt, v_max=5.0, omega_max=5.0, n_neighbours=2)
    replay = kin.frames.astype(np.float32)

    def const(w):
        return lambda key, obs, state: jnp.stack([jnp.full((n,), 1.0), jnp.full((n,), w)], -1)

    for w, want in ((1.0, 1.0), (-1.0, 0.0), (0.0, 0.5)):
        turns = jax.jit(lambda w=w: simulate_turns(env, params, replay, pairs.frames, pairs.horizon, const(w)))()
        assert turns.shape == pairs.ok.shape
        assert accuracy(turns, pairs) == pytest.approx(want)


def test_nearest_neighbour_distances_count_only_the_columns_present_in_each_frame():
    from psairl_jax.tracks.stats import _nn_distances

    nan = np.nan
    # 3 frames x 5 columns (tracks): most columns absent in most frames, as after splitting at breaks
    p = np.array(
        [
            [[0, 0], [3, 4], [nan, nan], [nan, nan], [0, 1]],  # 3 present: 1, 5, 1
            [[nan, nan], [nan, nan], [2, 0], [nan, nan], [nan, nan]],  # 1 present: no distance
            [[nan, nan], [1, 1], [nan, nan], [1, 3], [nan, nan]],  # 2 present: 2, 2
        ],
        dtype=np.float64,
    )
    ok = np.isfinite(p[..., 0])
    # in (frame, column) order; frame 0: column 1 is 5 from column 0 and sqrt(9 + 9) from column 4
    np.testing.assert_allclose(_nn_distances(p, ok), [1.0, min(5.0, np.sqrt(18.0)), 1.0, 2.0, 2.0])
    assert _nn_distances(p[1:2], ok[1:2]).size == 0
