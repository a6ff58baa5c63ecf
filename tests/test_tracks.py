"""Tracked trajectories: loading (idtracker.ai .npy, plain arrays, CSV), cleaning, kinematics."""

from __future__ import annotations

import importlib.util
import io
import os
import pickle
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from psairl_jax.tracks import (
    BODY_LENGTH,
    PX,
    CleanTracks,
    Tracks,
    TracksError,
    clean_tracks,
    integrate_unicycle,
    interpolate_gaps,
    load_tracks,
    moving_average,
    restricted_loads,
    split_train_test,
    tracks_to_kinematics,
    wrap_angle,
)

# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------


def _trajectorytools_data() -> Path | None:
    spec = importlib.util.find_spec("trajectorytools")
    if spec is None or spec.origin is None:
        return None
    folder = Path(spec.origin).parent / "data"
    return folder if folder.is_dir() else None


DATA = _trajectorytools_data()


def real_file(name: str) -> Path:
    if DATA is None or not (DATA / name).is_file():
        pytest.skip(f"trajectorytools data file {name} is not installed")
    return DATA / name


def write_object_npy(path: Path, payload: bytes) -> Path:
    """A .npy file with an object-dtype header followed by the given pickle bytes."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|O", "fortran_order": False, "shape": ()})
    path.write_bytes(buf.getvalue() + payload)
    return path


def two_fish(t: int = 6) -> np.ndarray:
    """[t, 2, 2]: fish 0 at (k, 0), fish 1 at (0, 2k)."""
    k = np.arange(t, dtype=float)
    return np.stack([np.stack([k, 0 * k], -1), np.stack([0 * k, 2 * k], -1)], axis=1)


def smooth_paths(t: int = 300, n: int = 4, dt: float = 0.05) -> np.ndarray:
    """Smooth wiggly synthetic tracks [t, n, 2] with varying speed and turning rate."""
    s = np.arange(t)[:, None] * dt
    i = np.arange(n)[None]
    heading = 0.7 * np.sin(0.9 * s + i) + 0.3 * s * (i - 1.5)
    speed = 1.0 + 0.5 * np.cos(1.3 * s + 2 * i)
    vel = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    return np.cumsum(vel * dt, axis=0) + 3.0 * i[..., None]


# --------------------------------------------------------------------------------------------------
# Loading real idtracker.ai files
# --------------------------------------------------------------------------------------------------


def test_idtracker_example_file_loads_with_its_frame_rate_and_body_length():
    path = real_file("test_trajectories_idtrackerai.npy")
    tr = load_tracks(path)
    assert tr.positions.shape == (508, 8, 2) and tr.positions.dtype == np.float64
    assert tr.fps == 28.0 and tr.body_length == 58.0
    assert tr.setup_points is None and tr.units == PX
    assert tr.ids == tuple(str(i) for i in range(8))
    assert int(np.isnan(tr.positions[..., 0]).sum()) == 43  # 43 of 4064 detections missing
    assert np.isnan(tr.positions[..., 0]).sum() == np.isnan(tr.positions[..., 1]).sum()
    assert str(path) == tr.source


def test_idtracker_file_with_setup_points_loads_every_landmark():
    tr = load_tracks(real_file("trajectories_with_points.npy"))
    assert tr.positions.shape == (1000, 15, 2)
    assert tr.fps == 32.0 and tr.body_length == 57.0
    assert set(tr.setup_points) == {"left_light", "right_light", "right_feeder", "left_feeder", "border"}
    assert tr.setup_points["border"].shape == (16, 2) and tr.setup_points["left_light"].shape == (1, 2)
    assert tr.setup_points["border"].dtype == np.float64
    assert int(np.isnan(tr.positions[..., 0]).sum()) == 7


def test_keyword_fps_and_body_length_override_the_file():
    tr = load_tracks(real_file("test_trajectories_idtrackerai.npy"), fps=14, body_length=29.0)
    assert tr.fps == 14.0 and tr.body_length == 29.0


def test_real_plain_array_file_loads_when_fps_is_given():
    path = real_file("test_trajectories.npy")
    tr = load_tracks(path, fps=32.0)
    assert tr.positions.shape == (300, 100, 2) and tr.body_length is None
    with pytest.raises(TracksError, match="pass it with --fps"):
        load_tracks(path)


# --------------------------------------------------------------------------------------------------
# Loading synthetic files of every format
# --------------------------------------------------------------------------------------------------


def test_plain_numeric_array_round_trips(tmp_path):
    pos = two_fish().astype(np.float32)
    pos[2, 1] = np.nan
    np.save(tmp_path / "a.npy", pos)
    tr = load_tracks(tmp_path / "a.npy", fps=10)
    np.testing.assert_array_equal(tr.positions, pos.astype(np.float64))
    assert tr.fps == 10.0 and tr.body_length is None and tr.setup_points is None


def test_integer_and_fortran_order_arrays_load(tmp_path):
    pos = np.asfortranarray(two_fish().astype(np.int32))
    np.save(tmp_path / "f.npy", pos)
    np.testing.assert_array_equal(load_tracks(tmp_path / "f.npy", fps=5).positions, two_fish())


@pytest.mark.parametrize("protocol", [2, 3, 5])
def test_synthetic_idtracker_dict_loads_under_every_pickle_protocol(tmp_path, protocol):
    pos = two_fish()
    d = {
        "trajectories": pos,
        "frames_per_second": np.int64(25),
        "body_length": np.float64(4.0),
        "setup_points": {"border": np.array([[0, 0], [8, 0], [8, 8]], dtype=np.int64)},
        "video_path": "/x/y.avi",
        "id_probabilities": np.ones((6, 2, 1)),
        "identities_groups": {},
        "tags": {1, 2},
        "blob": b"\x00\xff",
    }
    path = write_object_npy(tmp_path / "d.npy", pickle.dumps(np.array(d, dtype=object), protocol=protocol))
    tr = load_tracks(path)
    np.testing.assert_array_equal(tr.positions, pos)
    assert tr.fps == 25.0 and tr.body_length == 4.0
    np.testing.assert_array_equal(tr.setup_points["border"], [[0, 0], [8, 0], [8, 8]])


def test_np_save_of_a_dict_loads(tmp_path):
    np.save(tmp_path / "d.npy", {"trajectories": two_fish(), "frames_per_second": 30}, allow_pickle=True)
    tr = load_tracks(tmp_path / "d.npy")
    assert tr.fps == 30.0 and tr.body_length is None and tr.setup_points is None


CSV_TEXT = """\
# exported by a tracker
Frame, ID, likelihood, X, Y
10, fish_b, 0.9, 5.0, 6.0
10, fish_a, 0.8, 1.0, 2.0
11, fish_a, 0.7, 1.5, 2.5
12, fish_a, 0.7, 2.0, 3.0
12, fish_b, 0.9, 5.5, NaN
13, fish_b, 0.9, 6.0, 7.0
13, fish_a, 0.9, "2.5", 3.5
"""


def test_csv_with_string_ids_missing_rows_and_extra_columns(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text(CSV_TEXT)
    tr = load_tracks(path, fps=50)
    assert tr.ids == ("fish_a", "fish_b") and tr.start_frame == 10 and tr.fps == 50.0
    nan = np.nan
    expected = np.array(
        [
            [[1.0, 2.0], [5.0, 6.0]],
            [[1.5, 2.5], [nan, nan]],  # fish_b has no row for frame 11
            [[2.0, 3.0], [nan, nan]],  # a NaN y hides the whole detection
            [[2.5, 3.5], [6.0, 7.0]],
        ]
    )
    np.testing.assert_array_equal(tr.positions, expected)


def test_csv_integer_ids_sort_numerically_and_tabs_are_accepted(tmp_path):
    rows = ["x\ty\tframe\tid"] + [f"{f}\t{-f}\t{f}\t{i}" for f in range(3) for i in (10, 2, 1)]
    (tmp_path / "t.tsv").write_text("\n".join(rows) + "\n")
    tr = load_tracks(tmp_path / "t.tsv", fps=1)
    assert tr.ids == ("1", "2", "10")
    np.testing.assert_array_equal(tr.positions[:, 0, 0], [0, 1, 2])
    np.testing.assert_array_equal(tr.positions[:, 2, 1], [0, -1, -2])


# --------------------------------------------------------------------------------------------------
# The restricted unpickler
# --------------------------------------------------------------------------------------------------


class _System:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _Open:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_pickle_calling_os_system_is_refused_without_running(tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps(np.array({"trajectories": two_fish(), "x": _System(marker)}, dtype=object))
    path = write_object_npy(tmp_path / "evil.npy", payload)
    with pytest.raises(TracksError, match="system") as e:
        load_tracks(path, fps=10)
    assert str(path) in str(e.value)
    assert not marker.exists()


@pytest.mark.parametrize("protocol", [0, 2, 4])
def test_pickle_calling_open_is_refused_though_plain_pickle_would_run_it(tmp_path, protocol):
    marker = tmp_path / "created"
    payload = pickle.dumps({"trajectories": two_fish(), "fps": 1, "evil": _Open(marker)}, protocol=protocol)
    with pytest.raises(TracksError, match="not allowed"):
        load_tracks(write_object_npy(tmp_path / "evil.npy", payload))
    assert not marker.exists()
    pickle.loads(payload)["evil"].close()  # control: the payload is live under an ordinary unpickler
    assert marker.exists()


def test_crafted_dtype_state_is_refused_instead_of_crashing(tmp_path):
    # An object dtype whose state drops numpy's reference-counting flags (63 -> 67) makes
    # numpy's own unpickling read raw bytes as object pointers; run it in a child process so a
    # regression shows up as a failed test, not a crashed test session.
    payload = pickle.dumps(np.array({"trajectories": two_fish()}, dtype=object), protocol=3)
    canonical = b"J\xff\xff\xff\xffJ\xff\xff\xff\xffK?t"  # elsize -1, alignment -1, flags 63
    assert payload.count(canonical) == 1
    path = write_object_npy(tmp_path / "flags.npy", payload.replace(canonical, canonical.replace(b"K?", b"KC")))
    code = (
        "import sys\nfrom psairl_jax.tracks import load_tracks, TracksError\n"
        "try:\n    load_tracks(sys.argv[1])\nexcept TracksError as e:\n    print('refused', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("refused") and "dtype" in out.stdout, out


def test_huge_memo_index_is_refused_before_allocating(tmp_path):
    # LONG_BINPUT 2**31 - 1 would make the C unpickler grow its memo table to 16 GiB
    payload = b"\x80\x02N" + b"r" + struct.pack("<I", 2**31 - 1) + b"."
    with pytest.raises(TracksError, match="damaged"):
        load_tracks(write_object_npy(tmp_path / "memo.npy", payload))


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_restricted_loads_rebuilds_numpy_values_exactly(protocol):
    value = {
        "f8": np.linspace(0, 1, 6).reshape(2, 3),
        "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
        "big_endian": np.arange(4, dtype=">i4"),
        "text": np.array(["ab", "c"]),
        "objects": np.array([np.zeros(2), "x", None], dtype=object),
        "scalars": [np.float64(2.5), np.int64(-3), np.bool_(True), 1j, {1, 2}, frozenset({3})],
        "empty": np.zeros((0, 2)),
        "nested": {"border": np.array([[0, 0], [8, 8]], dtype=np.int64)},
    }
    out = restricted_loads(pickle.dumps(value, protocol=protocol))
    assert set(out) == set(value)
    for key in ("f8", "fortran", "big_endian", "text", "empty"):
        assert out[key].dtype == value[key].dtype and out[key].shape == value[key].shape
        np.testing.assert_array_equal(out[key], value[key])
    assert out["fortran"].flags.f_contiguous
    assert out["objects"][1] == "x" and out["objects"][2] is None
    np.testing.assert_array_equal(out["objects"][0], np.zeros(2))
    assert out["scalars"] == value["scalars"] and type(out["scalars"][0]) is np.float64
    np.testing.assert_array_equal(out["nested"]["border"], [[0, 0], [8, 8]])


def test_pickled_numpy_function_other_than_array_rebuilding_is_refused(tmp_path):
    payload = pickle.dumps({"trajectories": np.save})
    with pytest.raises(TracksError, match="not allowed"):
        load_tracks(write_object_npy(tmp_path / "f.npy", payload))


# --------------------------------------------------------------------------------------------------
# Bad inputs
# --------------------------------------------------------------------------------------------------


def _npy(array):
    return lambda p: np.save(p, array)


def _dict_npy(d):
    return lambda p: np.save(p, d, allow_pickle=True)


def _text(s):
    return lambda p: p.write_text(s)


BAD = {
    "wrong shape": ("a.npy", _npy(np.zeros((5, 3, 3))), {"fps": 1}, "shape"),
    "two dimensional": ("a.npy", _npy(np.zeros((5, 2))), {"fps": 1}, "shape"),
    "too few frames": ("a.npy", _npy(np.zeros((2, 3, 2))), {"fps": 1}, "3 frames"),
    "one individual": ("a.npy", _npy(np.zeros((5, 1, 2))), {"fps": 1}, "2 individuals"),
    "all missing": ("a.npy", _npy(np.full((5, 2, 2), np.nan)), {"fps": 1}, "missing"),
    "infinite": ("a.npy", _npy(np.where(two_fish() > 3, np.inf, 0.0)), {"fps": 1}, "infinite"),
    "strings": ("a.npy", _npy(np.full((5, 2, 2), "a")), {"fps": 1}, "numbers"),
    "booleans": ("a.npy", _npy(np.ones((5, 2, 2), bool)), {"fps": 1}, "numbers"),
    "zero fps": ("a.npy", _npy(two_fish()), {"fps": 0}, "positive"),
    "nan fps": ("a.npy", _npy(two_fish()), {"fps": float("nan")}, "positive"),
    "text fps": ("a.npy", _npy(two_fish()), {"fps": "30"}, "number"),
    "negative body length": ("a.npy", _npy(two_fish()), {"fps": 1, "body_length": -2}, "body length"),
    "zero fps in file": ("d.npy", _dict_npy({"trajectories": two_fish(), "frames_per_second": 0}), {}, "positive"),
    "no fps in file": ("d.npy", _dict_npy({"trajectories": two_fish()}), {}, "frames_per_second"),
    "no trajectories": ("d.npy", _dict_npy({"frames_per_second": 3}), {}, "'trajectories'"),
    "pickled text": ("d.npy", _dict_npy(np.array("hello", dtype=object)), {}, "pickled str"),
    "pickled mixed list": ("d.npy", _dict_npy(np.array(["a", 1], dtype=object)), {"fps": 1}, "numeric"),
    "ragged": ("d.npy", _dict_npy({"trajectories": [[1], [1, 2]], "fps": 2}), {}, "numeric"),
    "bad setup points": (
        "d.npy",
        _dict_npy({"trajectories": two_fish(), "fps": 2, "setup_points": {"b": np.zeros((3, 3))}}),
        {},
        "setup point",
    ),
    "garbage npy": ("g.npy", _text("hello"), {"fps": 1}, "NumPy"),
    "truncated npy": ("t.npy", lambda p: p.write_bytes(_npy_bytes(two_fish())[:-8]), {"fps": 1}, "truncated"),
    "truncated pickle": (
        "t.npy",
        lambda p: p.write_bytes(_npy_bytes({"trajectories": two_fish()})[:-30]),
        {},
        "damaged",
    ),
    "empty csv": ("e.csv", _text(""), {"fps": 1}, "empty"),
    "csv missing columns": ("m.csv", _text("frame,id,x\n0,a,1\n"), {"fps": 1}, "lacks column"),
    "csv header only": ("h.csv", _text("frame,id,x,y\n"), {"fps": 1}, "no data rows"),
    "csv non-numeric x": ("n.csv", _text("frame,id,x,y\n0,a,one,2\n"), {"fps": 1}, "not a finite number"),
    "csv fractional frame": ("n.csv", _text("frame,id,x,y\n0.5,a,1,2\n"), {"fps": 1}, "not an integer"),
    "csv short row": ("n.csv", _text("frame,id,x,y\n0,a,1\n"), {"fps": 1}, "fields"),
    "csv duplicate": ("d.csv", _text("frame,id,x,y\n0,a,1,2\n0,a,1,2\n0,b,1,1\n"), {"fps": 1}, "more than once"),
    "csv without fps": ("c.csv", _text("frame,id,x,y\n0,a,1,2\n"), {}, "pass it with --fps"),
    "csv one fish": ("c.csv", _text("frame,id,x,y\n0,a,1,2\n1,a,1,2\n2,a,1,2\n"), {"fps": 1}, "2 individuals"),
    "csv huge frame range": ("c.csv", _text("frame,id,x,y\n0,a,1,2\n9999999999,b,1,2\n"), {"fps": 1}, "limit"),
    "binary csv": ("b.csv", lambda p: p.write_bytes(b"\xff\xfe\x00\x81"), {"fps": 1}, "UTF-8"),
}


def _npy_bytes(obj) -> bytes:
    buf = io.BytesIO()
    np.save(buf, obj, allow_pickle=True)
    return buf.getvalue()


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_raises_one_sentence_tracks_error_naming_the_file(tmp_path, case):
    name, write, kwargs, fragment = BAD[case]
    path = tmp_path / name
    write(path)
    with pytest.raises(TracksError, match=fragment) as e:
        load_tracks(path, **kwargs)
    msg = str(e.value)
    assert str(path) in msg and msg.endswith(".") and "\n" not in msg


def test_missing_file_and_directory_raise_tracks_error(tmp_path):
    with pytest.raises(TracksError, match="does not exist"):
        load_tracks(tmp_path / "nope.npy", fps=1)
    with pytest.raises(TracksError, match="not a regular file"):
        load_tracks(tmp_path, fps=1)
    with pytest.raises(TracksError, match="path"):
        load_tracks(3, fps=1)


def test_tracks_error_is_a_value_error():
    assert issubclass(TracksError, ValueError)


# --------------------------------------------------------------------------------------------------
# Cleaning
# --------------------------------------------------------------------------------------------------


def tracks_of(pos, fps=10.0, body_length=None, **kw) -> Tracks:
    return Tracks(np.asarray(pos, float), fps, body_length, **kw)


def test_short_gap_is_filled_linearly():
    pos = np.zeros((4, 2, 2))
    pos[:, 0, 0] = [0.0, np.nan, np.nan, 3.0]
    pos[:, 0, 1] = [6.0, np.nan, np.nan, 0.0]
    out = interpolate_gaps(pos, max_gap=2)
    np.testing.assert_allclose(out[:, 0, 0], [0, 1, 2, 3])
    np.testing.assert_allclose(out[:, 0, 1], [6, 4, 2, 0])
    assert np.isnan(interpolate_gaps(pos, max_gap=1)[1:3, 0]).all()  # the gap is 2 frames long


def test_gaps_at_the_ends_are_not_extrapolated():
    pos = np.zeros((5, 2, 2))
    pos[[0, 4], 1] = np.nan
    out = interpolate_gaps(pos, max_gap=10)
    assert np.isnan(out[[0, 4], 1]).all() and not np.isnan(out[1:4]).any()


def test_long_gap_is_masked_and_low_coverage_individual_dropped():
    t = 20
    pos = np.stack([np.arange(t) * 1.0, np.zeros(t)], -1)[:, None].repeat(3, axis=1)
    pos[5:12, 0] = np.nan  # 7-frame gap: too long for max_gap=5, coverage 13/20 = 0.65 -> dropped
    pos[3:5, 1] = np.nan  # 2-frame gap: filled
    pos[14:16, 2] = np.nan  # 2-frame gap, filled when max_gap >= 2 ...
    c = clean_tracks(tracks_of(pos), max_gap=5)
    assert c.ids == ("1", "2") and c.dropped == ("0",)
    assert c.coverage == pytest.approx({"0": 0.65, "1": 1.0, "2": 1.0})
    assert c.valid.all() and c.segments() == [(0, 20)]
    np.testing.assert_allclose(c.positions[3:5, 0, 0], [3, 4])
    # ... and masked when it is not: frames 14 and 15 are then invalid, splitting the recording
    c = clean_tracks(tracks_of(pos), max_gap=1, min_valid_fraction=0.5)
    assert c.dropped == () and not c.valid[5:12].any() and not c.valid[14:16].any()
    assert c.segments() == [(0, 3), (16, 20)]  # frames 3-4, 5-11 and 14-15 are invalid; (12, 14) is short
    assert np.isnan(c.positions[14, 2]).all() and not np.isnan(c.positions[14, 1]).any()


def test_too_few_surviving_individuals_is_a_tracks_error():
    pos = two_fish(10)
    pos[2:9, 0] = np.nan
    with pytest.raises(TracksError, match="only 1 of 2 individuals"):
        clean_tracks(tracks_of(pos, source="fish.csv"))


def test_moving_average_hand_values_and_nan_ignored():
    x = np.array([0.0, 3.0, 6.0, 0.0])
    pos = np.stack([x, -x], -1)[:, None].repeat(2, axis=1)
    out = moving_average(pos, 3)
    np.testing.assert_allclose(out[:, 0, 0], [1.5, 3.0, 3.0, 3.0])
    np.testing.assert_allclose(out[:, 1, 1], [-1.5, -3.0, -3.0, -3.0])
    pos[1, 0] = np.nan  # x = 0, NaN, 6, 0
    out = moving_average(pos, 3)
    np.testing.assert_allclose(out[[0, 2, 3], 0, 0], [0.0, 3.0, 3.0])
    assert np.isnan(out[1, 0]).all()
    np.testing.assert_allclose(moving_average(pos, 1), pos)


def test_smoothing_keeps_a_straight_uniform_line_in_the_interior():
    pos = two_fish(9)
    c = clean_tracks(tracks_of(pos), smooth=5)
    np.testing.assert_allclose(c.positions[2:7], pos[2:7])


def test_subsampling_and_unit_conversion():
    pos = two_fish(10) * 4.0
    tr = tracks_of(pos, fps=20.0, body_length=2.0, setup_points={"border": np.array([[0, 0], [8, 8]])})
    c = clean_tracks(tr, subsample=3)
    assert c.dt == pytest.approx(0.15) and c.units == BODY_LENGTH and c.frame_step == 3
    np.testing.assert_allclose(c.positions, pos[::3] / 2.0)  # frames 0, 3, 6, 9
    np.testing.assert_allclose(c.setup_points["border"], [[0, 0], [4, 4]])
    np.testing.assert_allclose(tr.setup_points["border"], [[0, 0], [8, 8]])  # the input is untouched
    raw = clean_tracks(tr, to_body_lengths=False)
    assert raw.units == PX and raw.dt == pytest.approx(0.05)
    np.testing.assert_allclose(raw.positions, pos)
    unknown = clean_tracks(tracks_of(pos, fps=20.0))  # no body length: the units stay pixels
    assert unknown.units == PX


@pytest.mark.parametrize(
    "kwargs", [{"smooth": 2}, {"smooth": 0}, {"max_gap": -1}, {"subsample": 0}, {"min_valid_fraction": 1.5}]
)
def test_bad_cleaning_arguments_raise_value_error(kwargs):
    with pytest.raises(ValueError):
        clean_tracks(tracks_of(two_fish()), **kwargs)


def test_segments_keep_runs_of_at_least_three_valid_frames():
    valid = np.array([1, 1, 1, 0, 1, 1, 0, 0, 1, 1, 1, 1], bool)
    c = CleanTracks(np.zeros((12, 2, 2)), valid, 0.1, ("a", "b"), (), PX)
    assert c.segments() == [(0, 3), (8, 12)]
    assert c.segments(min_length=2) == [(0, 3), (4, 6), (8, 12)]


def test_split_train_test_is_in_time():
    pos = np.arange(40.0).reshape(10, 2, 2)
    c = clean_tracks(tracks_of(pos), subsample=1)
    train, test = split_train_test(c)
    assert train.positions.shape[0] == 7 and test.positions.shape[0] == 3
    np.testing.assert_array_equal(np.concatenate([train.positions, test.positions]), c.positions)
    assert train.first_frame == 0 and test.first_frame == 7 and test.dt == c.dt and test.ids == c.ids
    train, test = split_train_test(c, test_fraction=0.5)
    assert train.positions.shape[0] == test.positions.shape[0] == 5
    with pytest.raises(ValueError):
        split_train_test(c, test_fraction=1.0)


def test_real_fish_clean_into_body_lengths_with_plausible_speeds():
    c = clean_tracks(load_tracks(real_file("trajectories_with_points.npy")))
    assert c.positions.shape == (1000, 15, 2) and c.dropped == () and c.units == BODY_LENGTH
    assert c.dt == pytest.approx(1 / 32)
    assert c.segments() == [(0, 528), (535, 1000)]  # one 7-frame gap, longer than max_gap = 5
    assert c.valid.sum() == 993
    # the border lies around the fish: every tracked position is inside its bounding box
    border = c.setup_points["border"]
    lo, hi = border.min(0), border.max(0)
    inside = c.positions[c.valid]
    assert (inside >= lo - 0.5).all() and (inside <= hi + 0.5).all()
    s, e = c.segments()[0]
    _, actions = tracks_to_kinematics(c.positions[s:e], c.dt)
    assert 2.0 < np.median(actions[..., 0]) < 12.0  # body lengths per second (measured: 5.7)


# --------------------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------------------


def test_straight_line_has_constant_speed_heading_and_no_turning():
    dt = 0.5
    k = np.arange(5.0)
    pos = np.stack([np.stack([1 + k, 2 + k], -1), np.stack([-k * 3, 0 * k], -1)], axis=1)
    states, actions = tracks_to_kinematics(pos, dt)
    assert states.shape == (4, 2, 4) and actions.shape == (4, 2, 2)
    np.testing.assert_allclose(actions[:, 0, 0], np.sqrt(2) / dt)  # |(1, 1)| / 0.5
    np.testing.assert_allclose(actions[:, 1, 0], 6.0)  # 3 / 0.5
    np.testing.assert_allclose(actions[..., 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(states[:, 0, 2], np.pi / 4)
    np.testing.assert_allclose(states[:, 1, 2], -np.pi)  # moving along -x: wrapped into [-pi, pi)
    np.testing.assert_allclose(states[..., :2], pos[:-1])
    np.testing.assert_allclose(states[:, 0, 3], np.sqrt(2) / dt)


def test_circle_has_known_constant_speed_and_turning_rate():
    radius, w, dt, t = 2.0, 0.5, 0.1, 60
    a = w * dt * np.arange(t)
    pos = radius * np.stack([np.cos(a), np.sin(a)], -1)[:, None].repeat(2, axis=1)
    pos[:, 1, 1] *= -1  # the second agent runs clockwise
    states, actions = tracks_to_kinematics(pos, dt)
    chord_speed = 2 * radius * np.sin(w * dt / 2) / dt  # 0.99990 for these values
    np.testing.assert_allclose(actions[..., 0], chord_speed, rtol=1e-12)
    np.testing.assert_allclose(actions[1:, 0, 1], w, rtol=1e-9)
    np.testing.assert_allclose(actions[1:, 1, 1], -w, rtol=1e-9)
    assert actions[0, 0, 1] == 0.0  # the first step starts with the first chord's heading
    # heading of chord t: tangent at its midpoint, (t + 1/2) w dt + pi/2
    chord = w * dt * (np.arange(t - 1) + 0.5) + np.pi / 2
    np.testing.assert_allclose(np.cos(states[1:, 0, 2] - chord[:-1]), 1.0, atol=1e-12)


def test_heading_is_held_while_standing_still():
    x = np.array([0.0, 1.0, 1.0, 1.0, 1.0, 2.0])  # moves +x, stops three steps, moves +x
    pos = np.stack([np.stack([x, 0 * x], -1), np.stack([0 * x, -x], -1)], axis=1)
    states, actions = tracks_to_kinematics(pos, 1.0)
    np.testing.assert_allclose(actions[:, 0, 0], [1, 0, 0, 0, 1])
    np.testing.assert_allclose(states[:, 1, 2], -np.pi / 2)
    np.testing.assert_allclose(actions[..., 1], 0.0)
    # an agent that starts still takes its first move's heading
    still = pos.copy()
    still[:2, 0] = [[0, 0], [0, 0]]
    states, _ = tracks_to_kinematics(still[:, :, ::-1], 1.0)  # first agent now moves along +y
    np.testing.assert_allclose(states[:, 0, 2], np.pi / 2)


def test_kinematics_refuses_nan_positions():
    pos = two_fish()
    pos[2, 0] = np.nan
    with pytest.raises(ValueError, match="segment"):
        tracks_to_kinematics(pos, 0.1)


def test_wrap_angle_range():
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.5, -7.0]))
    np.testing.assert_allclose(a, [-np.pi, -np.pi, -np.pi, 0.5, -7.0 + 2 * np.pi])


def test_reintegration_reproduces_smooth_synthetic_tracks():
    dt = 0.05
    pos = smooth_paths(300, 4, dt)
    states, actions = tracks_to_kinematics(pos, dt)
    rec = integrate_unicycle(pos[0], states[0, :, 2], actions, dt)
    assert rec.shape == pos.shape
    np.testing.assert_allclose(rec, pos, rtol=1e-6, atol=1e-9)


def test_reintegration_reproduces_a_full_real_fish_segment():
    c = clean_tracks(load_tracks(real_file("test_trajectories_idtrackerai.npy")), smooth=3)
    s, e = max(c.segments(), key=lambda r: r[1] - r[0])
    assert e - s >= 200
    pos = c.positions[s:e]
    states, actions = tracks_to_kinematics(pos, c.dt)
    rec = integrate_unicycle(pos[0], states[0, :, 2], actions, c.dt)
    np.testing.assert_allclose(rec, pos, rtol=1e-6, atol=1e-9)
    # the env-state convention: states[t] carries the heading and speed of the move into p_t
    np.testing.assert_allclose(states[1:, :, 3], actions[:-1, :, 0])


def test_each_step_matches_the_environment_integrator():
    pytest.importorskip("jax")
    swarm = pytest.importorskip("psairl_jax.envs.swarm")
    import jax.numpy as jnp

    dt = 0.05
    pos = smooth_paths(40, 3, dt)
    states, actions = tracks_to_kinematics(pos, dt)
    params = swarm.EnvParams(world_size=1e4, dt=dt)
    for t in (0, 1, 17, 38):
        p_next, _ = swarm.integrate(
            jnp.asarray(pos[t] + 100.0),  # inside the walls
            jnp.asarray(states[t, :, 2]),
            jnp.asarray(actions[t]),
            params,
            1,
            swarm.WALLS,
        )
        np.testing.assert_allclose(np.asarray(p_next) - 100.0, pos[t + 1], atol=1e-3)


# --------------------------------------------------------------------------------------------------
# Properties: any file either loads or raises TracksError
# --------------------------------------------------------------------------------------------------

_HEADER = io.BytesIO()
np.lib.format.write_array_header_1_0(_HEADER, {"descr": "|O", "fortran_order": False, "shape": ()})
_DICT = _npy_bytes({"trajectories": np.zeros((3, 2, 2)), "frames_per_second": 3})
PREFIXES = [b"", b"\x93NUMPY", _HEADER.getvalue(), _DICT[:70], _DICT[:200]]


def _load_or_tracks_error(data: bytes, suffix: str, **kw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"f{suffix}"
        path.write_bytes(data)
        try:
            tr = load_tracks(path, **kw)
        except TracksError:
            return None
        assert isinstance(tr, Tracks) and tr.positions.ndim == 3
        return tr


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    prefix=st.sampled_from(PREFIXES),
    body=st.binary(max_size=300),
    suffix=st.sampled_from([".npy", ".csv", ".txt"]),
)
def test_random_bytes_load_or_raise_tracks_error(prefix, body, suffix):
    _load_or_tracks_error(prefix + body, suffix, fps=10)


@settings(max_examples=40, deadline=None)
@given(
    array=hnp.arrays(
        dtype=hnp.scalar_dtypes(),
        shape=hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5),
    ),
    fps=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True), st.integers(-3, 100)),
)
def test_random_arrays_load_or_raise_tracks_error(array, fps):
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    tr = _load_or_tracks_error(buf.getvalue(), ".npy", fps=fps)
    if tr is not None:
        assert tr.positions.shape == array.shape and tr.fps > 0


CELL = st.one_of(
    st.integers(-5, 5).map(str), st.floats(allow_nan=True).map(str), st.sampled_from(["", "a", "NaN", '"1"'])
)


@settings(max_examples=40, deadline=None)
@given(rows=st.lists(st.lists(CELL, min_size=3, max_size=5), max_size=12))
def test_random_csv_rows_load_or_raise_tracks_error(rows):
    text = "frame,id,x,y\n" + "\n".join(",".join(r) for r in rows)
    _load_or_tracks_error(text.encode(), ".csv", fps=5)
