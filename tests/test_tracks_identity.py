"""Identities that are lost and re-found (tracks.identity): where a file says so (a CSV track column that
changes, idtracker.ai identity probabilities below a threshold, a gap longer than --max-gap), a new track
starts; no gap is filled, no velocity differenced and no transition valid across the break, and each track
is its own demonstration column. Every recording is built here."""

from __future__ import annotations

import numpy as np
import pytest

from psairl_jax.tracks import TracksError, clean_tracks, load_tracks, part_kinematics
from psairl_jax.tracks.identity import (
    gap_breaks,
    split_columns,
    subsample_breaks,
    track_ids,
    track_stretches,
)
from psairl_jax.tracks.stats import masked_statistics

T = 20


def _write_csv(path, rows, track=True) -> str:
    """rows: (frame, id, x, y, track); the track column is left out when track is False."""
    head = "frame,id,x,y" + (",track" if track else "")
    lines = [head] + [",".join(str(v) for v in (r if track else r[:4])) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _swap_rows(gap=()):
    """Fish a swims along y = 0 at 1 unit per frame, track 1 for frames 0-9; from frame 10 'a' is a
    different animal at y = 50 (track 2). Fish b swims along y = 10 throughout (track x). Frames in
    `gap` have no row of a."""
    rows = []
    for f in range(T):
        if f not in gap:
            rows.append((f, "a", float(f), 0.0 if f < 10 else 50.0, 1 if f < 10 else 2))
        rows.append((f, "b", float(f), 10.0, "x"))
    return rows


def test_a_csv_track_column_that_changes_starts_a_new_track(tmp_path):
    tracks = load_tracks(_write_csv(tmp_path / "t.csv", _swap_rows()), fps=10.0)
    assert tracks.ids == ("a", "b")
    np.testing.assert_array_equal(np.argwhere(tracks.breaks), [[10, 0]])  # only a, only where its track changes
    clean = clean_tracks(tracks, max_gap=5, min_valid_fraction=0.8, to_body_lengths=False)
    kin = part_kinematics(clean.positions, clean.dt, 2, clean.breaks)
    # a's two runs are differenced apart: valid transitions 2..8 and 12..18 (skip 2 at each start), not the jump 9
    np.testing.assert_array_equal(np.flatnonzero(kin.valid[:, 0]), [*range(2, 9), *range(12, 19)])
    np.testing.assert_array_equal(np.flatnonzero(kin.valid[:, 1]), range(2, 19))
    tracks_ = track_stretches(kin.breaks, kin.present)
    assert tracks_ == [(0, 0, 10), (0, 10, T), (1, 0, T)] and track_ids(clean.ids, tracks_) == ("a", "a#2", "b")
    # the statistics of the split columns see no speed across the break: every speed is 1 / dt = 10
    speeds = masked_statistics(split_columns(kin.positions, tracks_, np.nan), clean.dt)["speed"]
    assert speeds.size == 2 * (T - 1) - 1 and np.allclose(speeds, 10.0)  # a loses 9 -> 10; b has all 19
    # the same file without the track column: one track, the 50-unit jump is a measured transition
    plain = load_tracks(_write_csv(tmp_path / "p.csv", _swap_rows(), track=False), fps=10.0)
    assert plain.breaks is None
    c2 = clean_tracks(plain, max_gap=5, min_valid_fraction=0.8, to_body_lengths=False)
    k2 = part_kinematics(c2.positions, c2.dt, 2, c2.breaks)
    assert k2.valid[9, 0] and k2.actions[9, 0, 0] == pytest.approx(np.hypot(1.0, 50.0) * 10.0)


def test_no_gap_is_filled_across_a_track_break(tmp_path):
    rows = _swap_rows(gap=(10, 11))  # a is lost for frames 10-11 and re-found as track 2 at frame 12
    tracks = load_tracks(_write_csv(tmp_path / "g.csv", rows), fps=10.0)
    np.testing.assert_array_equal(np.argwhere(tracks.breaks), [[12, 0]])
    clean = clean_tracks(tracks, max_gap=5, min_valid_fraction=0.5, to_body_lengths=False)
    assert np.isnan(clean.positions[10:12, 0]).all()  # not interpolated from frame 9 (y 0) to 12 (y 50)
    assert track_stretches(clean.breaks, clean.present) == [(0, 0, 12), (0, 12, T), (1, 0, T)]
    # one track throughout: the same 2-frame gap is filled linearly, (9, 0) -> (12, 50)
    same = [r[:4] + (1,) for r in rows]
    filled = clean_tracks(
        load_tracks(_write_csv(tmp_path / "s.csv", same), fps=10.0),
        max_gap=5,
        min_valid_fraction=0.5,
        to_body_lengths=False,
    )
    np.testing.assert_allclose(filled.positions[10:12, 0], [[10.0, 50 / 3], [11.0, 100 / 3]])
    assert not filled.breaks.any()


def test_a_gap_longer_than_max_gap_ends_a_track():
    from psairl_jax.tracks import Tracks

    pos = np.stack(np.broadcast_arrays(np.arange(30.0)[:, None], np.array([0.0, 5.0])[None]), -1)  # [30, 2, 2]
    pos[10:18, 1] = np.nan  # individual 1 lost for 8 frames
    pos[:3, 0] = np.nan  # individual 0 not yet detected: no break (no track before it)
    tr = Tracks(pos, fps=10.0)
    short = clean_tracks(tr, max_gap=5, min_valid_fraction=0.5, to_body_lengths=False)
    np.testing.assert_array_equal(np.argwhere(short.breaks), [[18, 1]])
    stretches = track_stretches(short.breaks, short.present)
    assert stretches == [(0, 0, 30), (1, 0, 18), (1, 18, 30)] and track_ids(short.ids, stretches) == ("0", "1", "1#2")
    long = clean_tracks(tr, max_gap=8, min_valid_fraction=0.5, to_body_lengths=False)
    assert not long.breaks.any() and long.present.all(axis=0)[1]  # filled: one track
    # every 2nd frame: the break at raw frame 18 is row 9; at raw 17 it would move to row 9 (raw 18) too
    sub = clean_tracks(tr, max_gap=5, subsample=2, min_valid_fraction=0.5, to_body_lengths=False)
    np.testing.assert_array_equal(np.argwhere(sub.breaks), [[9, 1]])
    b = np.zeros((30, 1), bool)
    b[17] = True
    np.testing.assert_array_equal(np.flatnonzero(subsample_breaks(b, 2)[:, 0]), [9])
    b[17], b[0] = False, True
    np.testing.assert_array_equal(np.flatnonzero(subsample_breaks(b, 3)[:, 0]), [0])
    np.testing.assert_array_equal(gap_breaks(np.array([[0], [1], [0], [0], [1], [1]], bool))[:, 0], [0, 0, 0, 0, 1, 0])


def _idtracker_file(path, low_frame=7) -> str:
    pos = np.stack(np.broadcast_arrays(np.arange(float(T))[:, None], np.array([0.0, 5.0])[None]), -1)
    prob = np.ones((T, 2, 1))
    prob[low_frame, 0, 0] = 0.4  # idtracker.ai was unsure this was individual 0
    prob[3, 1, 0] = np.nan  # an unknown probability keeps its detection
    np.save(
        path,
        {"trajectories": pos, "id_probabilities": prob, "frames_per_second": 10.0, "body_length": 1.0},
        allow_pickle=True,
    )
    return str(path)


def test_an_uncertain_identity_is_dropped_and_starts_a_new_track(tmp_path):
    path = _idtracker_file(tmp_path / "id.npy")
    strict = load_tracks(path, min_id_probability=0.9)
    assert np.isnan(strict.positions[7, 0]).all() and not np.isnan(strict.positions[3, 1]).any()
    np.testing.assert_array_equal(np.argwhere(strict.breaks), [[8, 0]])
    clean = clean_tracks(strict, max_gap=5, min_valid_fraction=0.5)
    assert np.isnan(clean.positions[7, 0]).all()  # the 1-frame gap is not filled across the break
    kin = part_kinematics(clean.positions, clean.dt, 2, clean.breaks)
    np.testing.assert_array_equal(np.flatnonzero(kin.valid[:, 0]), [2, 3, 4, 5, *range(10, T - 1)])
    assert not load_tracks(path, min_id_probability=0.3).breaks.any()  # 0.4 is above that threshold
    assert load_tracks(path).breaks is None  # off by default: the probabilities are not read


def test_an_identity_threshold_needs_identity_probabilities(tmp_path):
    csv = _write_csv(tmp_path / "t.csv", _swap_rows())
    with pytest.raises(TracksError, match="--min-id-probability"):
        load_tracks(csv, fps=10.0, min_id_probability=0.5)
    np.save(tmp_path / "n.npy", {"trajectories": np.zeros((5, 2, 2)), "frames_per_second": 10.0}, allow_pickle=True)
    with pytest.raises(TracksError, match="id_probabilities"):
        load_tracks(tmp_path / "n.npy", min_id_probability=0.5)
    np.save(
        tmp_path / "b.npy",
        {"trajectories": np.zeros((5, 2, 2)), "frames_per_second": 10.0, "id_probabilities": np.ones((4, 2))},
        allow_pickle=True,
    )
    with pytest.raises(TracksError, match=r"shape \[T, N\]"):
        load_tracks(tmp_path / "b.npy", min_id_probability=0.5)
    with pytest.raises(TracksError, match="in \\[0, 1\\]"):
        load_tracks(csv, fps=10.0, min_id_probability=1.5)
