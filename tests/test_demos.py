"""Demonstrations container and .npz I/O: round trips, every malformed file, fuzzed bytes."""

import io
import json
import os
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import psairl_jax
from psairl_jax import demos as demos_lib
from psairl_jax.demos import FORMAT_VERSION, Demonstrations, DemosError, load_demos, make_meta, save_demos

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def make_demos(m=2, t=3, n=4, d=5, seed=0, scenario="rendezvous") -> Demonstrations:
    rng = np.random.default_rng(seed)
    f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)
    truncated = np.zeros((m, t), bool)
    truncated[:, -1] = True
    meta = make_meta(
        scenario=scenario,
        n_agents=n,
        n_neighbours=3,
        obs_size=d,
        env_params={"dt": 0.1, "max_steps": t, "torus": False},
        seed=seed,
        expert_score=-1.5,
        source="expert",
    )
    return Demonstrations(f32(m, t, n, d), f32(m, t, n, 2), f32(m, t, n, d), f32(m, t, n, 4), truncated, meta)


def members(demos: Demonstrations) -> dict:
    """The .npz members save_demos writes, for building malformed files by hand."""
    out = {name: getattr(demos, name) for name in demos_lib.ARRAY_NAMES}
    out["meta"] = np.array(json.dumps(demos.meta))
    return out


def write_npz(path, compressed=False, **arrays):
    (np.savez_compressed if compressed else np.savez)(path, **arrays)
    return path


def assert_one_sentence(err: DemosError, *fragments):
    msg = str(err)
    assert "\n" not in msg and msg.endswith("."), msg
    for fragment in fragments:
        assert fragment in msg, (fragment, msg)


# --- container ---------------------------------------------------------------------------------


def test_properties_flat_and_subset_have_the_documented_shapes():
    demos = make_demos(m=3, t=4, n=5, d=6)
    assert (demos.n_episodes, demos.n_steps, demos.n_agents, demos.obs_size) == (3, 4, 5, 6)
    obs, actions, next_obs = demos.flat()
    assert obs.shape == (3 * 4 * 5, 6) and actions.shape == (60, 2) and next_obs.shape == (60, 6)
    # Agent axis folded last: row (m, t, i) is at index (m*T + t)*N + i.
    np.testing.assert_array_equal(obs[(1 * 4 + 2) * 5 + 3], demos.obs[1, 2, 3])
    np.testing.assert_array_equal(next_obs[-1], demos.next_obs[-1, -1, -1])
    sub = demos.subset(2)
    assert sub.n_episodes == 2 and sub.meta == demos.meta
    np.testing.assert_array_equal(sub.states, demos.states[:2])


@pytest.mark.parametrize("n", [0, 4, -1, 1.5])
def test_subset_outside_the_available_episodes_is_a_demos_error(n):
    with pytest.raises(DemosError, match="3"):
        make_demos(m=3).subset(n)


def test_constructor_accepts_jax_arrays_and_rejects_inconsistent_ones():
    import jax.numpy as jnp

    good = make_demos()
    demos = Demonstrations(jnp.asarray(good.obs), good.actions, good.next_obs, good.states, good.truncated, good.meta)
    assert isinstance(demos.obs, np.ndarray) and demos == good
    with pytest.raises(DemosError, match="'actions'"):
        Demonstrations(good.obs, good.actions[:, :, :2], good.next_obs, good.states, good.truncated, good.meta)
    with pytest.raises(DemosError, match="float32"):
        Demonstrations(good.obs.astype(np.float64), good.actions, good.next_obs, good.states, good.truncated, good.meta)
    with pytest.raises(DemosError, match="n_agents"):
        Demonstrations(*[getattr(good, k) for k in demos_lib.ARRAY_NAMES], {**good.meta, "n_agents": 9})


def test_make_meta_fills_versions_and_converts_numpy_and_jax_scalars():
    import jax.numpy as jnp

    meta = make_meta("vicsek", np.int64(4), 3, 5, {"eta": jnp.float32(0.5), "n": np.int32(2)}, 7, None, "rule")
    assert meta["format_version"] == FORMAT_VERSION
    assert meta["package_version"] == psairl_jax.__version__
    assert meta["env_params"] == {"eta": 0.5, "n": 2}
    assert type(meta["n_agents"]) is int and type(meta["env_params"]["eta"]) is float
    json.dumps(meta)  # plain Python types only
    with pytest.raises(DemosError, match="walls"):
        make_meta("arena", 4, 3, 5, {"walls": np.zeros((3, 2))}, 0, None, "tracks")


# --- round trip and atomic save ----------------------------------------------------------------


@pytest.mark.parametrize("compressed", [False, True])
def test_saved_demonstrations_load_back_bitwise_equal(tmp_path, compressed):
    demos = make_demos()
    path = tmp_path / "demos.npz"
    if compressed:
        write_npz(path, compressed=True, **members(demos))
    else:
        save_demos(path, demos)
    loaded = load_demos(path, scenario="rendezvous", n_agents=4, n_neighbours=3, obs_size=5)
    assert loaded == demos and loaded.meta == demos.meta
    for name in demos_lib.ARRAY_NAMES:
        a, b = getattr(loaded, name), getattr(demos, name)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_float64_arrays_from_other_tools_are_converted_to_float32(tmp_path):
    demos = make_demos()
    arrays = members(demos)
    arrays["obs"] = arrays["obs"].astype(np.float64)
    loaded = load_demos(write_npz(tmp_path / "d.npz", **arrays))
    assert loaded.obs.dtype == np.float32 and loaded == demos


def test_save_leaves_no_temporary_files_and_replaces_an_existing_file(tmp_path):
    path = tmp_path / "demos.npz"
    save_demos(path, make_demos(seed=0))
    save_demos(str(path), make_demos(seed=1))
    assert os.listdir(tmp_path) == ["demos.npz"]
    assert load_demos(path) == make_demos(seed=1)


def test_a_save_failing_midway_keeps_the_old_file_and_leaves_no_temporary_file(tmp_path, monkeypatch):
    path = tmp_path / "demos.npz"
    save_demos(path, make_demos(seed=0))

    def failing_savez(file, **arrays):
        file.write(b"PK\x03\x04 half an archive")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(demos_lib.np, "savez_compressed", failing_savez)  # the writer save_demos uses
    with pytest.raises(DemosError) as err:
        save_demos(path, make_demos(seed=1))
    assert_one_sentence(err.value, str(path), "No space left")
    assert os.listdir(tmp_path) == ["demos.npz"]
    monkeypatch.undo()
    assert load_demos(path) == make_demos(seed=0)


def test_saving_invalid_demonstrations_writes_nothing(tmp_path):
    demos = make_demos()
    demos.obs[0, 0, 0, 0] = np.nan  # arrays stay mutable, so save checks again
    with pytest.raises(DemosError) as err:
        save_demos(tmp_path / "d.npz", demos)
    assert_one_sentence(err.value, "'obs'", "NaN")
    with pytest.raises(DemosError, match="does not exist"):
        save_demos(tmp_path / "missing_dir" / "d.npz", make_demos())
    assert os.listdir(tmp_path) == []


# --- malformed files ---------------------------------------------------------------------------


def test_missing_file_directory_and_unreadable_file_are_demos_errors(tmp_path, monkeypatch):
    with pytest.raises(DemosError) as err:
        load_demos(tmp_path / "nope.npz")
    assert_one_sentence(err.value, "nope.npz", "does not exist")
    with pytest.raises(DemosError) as err:
        load_demos(tmp_path)
    assert_one_sentence(err.value, str(tmp_path), "directory")

    path = tmp_path / "d.npz"
    save_demos(path, make_demos())

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    # Tests run as root here, where chmod 000 would not stop reading.
    monkeypatch.setattr(demos_lib, "open", denied, raising=False)
    with pytest.raises(DemosError) as err:
        load_demos(path)
    assert_one_sentence(err.value, str(path), "could not be read", "Permission denied")


@pytest.mark.parametrize(
    "content, fragment",
    [
        (b"", "not an .npz"),
        (b"obs,actions\n1,2\n", "not an .npz"),
        (b"\x93NUMPY\x01\x00", "not an .npz"),  # a bare .npy is not an archive
        (b"PK\x03\x04" + b"\x00" * 40, "corrupt or truncated"),
    ],
)
def test_files_that_are_not_npz_archives_are_demos_errors(tmp_path, content, fragment):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(DemosError) as err:
        load_demos(path)
    assert_one_sentence(err.value, str(path), fragment)


def test_truncated_and_bit_flipped_archives_are_demos_errors(tmp_path):
    path = tmp_path / "d.npz"
    save_demos(path, make_demos())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DemosError, match="corrupt or truncated"):
        load_demos(path)
    # save_demos compresses: a flipped byte in the middle breaks the deflate stream or its CRC
    middle = len(data) // 2
    path.write_bytes(data[:middle] + bytes([data[middle] ^ 0xFF]) + data[middle + 1 :])
    with pytest.raises(DemosError) as err:
        load_demos(path)
    assert_one_sentence(err.value, str(path), "corrupt or truncated")
    # Flip a byte in the middle of the obs data of an uncompressed archive: only the CRC check can notice.
    data = write_npz(tmp_path / "plain.npz", **members(make_demos())).read_bytes()
    offset = data.index(b"\x93NUMPY") + 200
    path.write_bytes(data[:offset] + bytes([data[offset] ^ 0xFF]) + data[offset + 1 :])
    with pytest.raises(DemosError) as err:
        load_demos(path)
    assert_one_sentence(err.value, str(path), "CRC")


def test_pickled_object_arrays_are_refused(tmp_path):
    arrays = members(make_demos())
    arrays["states"] = np.array([{"x": 1.0}, None], dtype=object)
    path = write_npz(tmp_path / "pickle.npz", **arrays)
    with pytest.raises(DemosError) as err:
        load_demos(path)
    assert_one_sentence(err.value, str(path), "'states'", "pickled")


def _drop(*keys):
    return lambda a: {k: v for k, v in a.items() if k not in keys}


def _set(key, value_fn):
    return lambda a: {**a, key: value_fn(a)}


def _meta(**changes):
    def edit(a):
        meta = json.loads(str(a["meta"][()]))
        meta.update(changes)
        return {**a, "meta": np.array(json.dumps(meta))}

    return edit


def _meta_without(*keys):
    def edit(a):
        meta = {k: v for k, v in json.loads(str(a["meta"][()])).items() if k not in keys}
        return {**a, "meta": np.array(json.dumps(meta))}

    return edit


def _nan_at(key, value):
    def edit(a):
        arr = a[key].copy()
        arr.flat[3] = value
        return {**a, key: arr}

    return edit


MALFORMED = {
    "missing arrays": (_drop("states", "truncated"), ["missing", "'states'", "'truncated'"]),
    "missing meta": (_drop("meta"), ["missing", "'meta'"]),
    "obs not 4-d": (_set("obs", lambda a: a["obs"][0]), ["'obs'", "dimensions"]),
    "truncated not 2-d": (
        _set("truncated", lambda a: a["truncated"][..., None]),
        ["'truncated'", "dimensions"],
    ),
    "actions episodes differ": (_set("actions", lambda a: a["actions"][:1]), ["'actions'", "shape"]),
    "actions not 2 wide": (_set("actions", lambda a: a["actions"][..., :1]), ["'actions'", "shape"]),
    "next_obs features differ": (_set("next_obs", lambda a: a["next_obs"][..., :2]), ["'next_obs'", "shape"]),
    "states not 4 wide": (_set("states", lambda a: a["states"][..., :3]), ["'states'", "shape"]),
    "truncated steps differ": (_set("truncated", lambda a: a["truncated"][:, :1]), ["'truncated'", "shape"]),
    "empty episodes": (
        lambda a: {**{k: v[:0] for k, v in a.items() if k != "meta"}, "meta": a["meta"]},
        ["'obs'", "empty"],
    ),
    "obs integer": (_set("obs", lambda a: a["obs"].astype(np.int32)), ["'obs'", "int32", "floating"]),
    "actions complex": (
        _set("actions", lambda a: a["actions"].astype(np.complex64)),
        ["'actions'", "complex"],
    ),
    "truncated float": (
        _set("truncated", lambda a: a["truncated"].astype(np.float32)),
        ["'truncated'", "bool"],
    ),
    "nan in obs": (_nan_at("obs", np.nan), ["'obs'", "NaN"]),
    "inf in states": (_nan_at("states", np.inf), ["'states'", "infinite"]),
    "nan in next_obs": (_nan_at("next_obs", -np.inf), ["'next_obs'", "NaN"]),
    "meta not json": (_set("meta", lambda a: np.array("{'scenario': rendezvous")), ["meta", "JSON"]),
    "meta NaN token": (_meta(expert_score=float("nan")), ["meta", "JSON", "NaN"]),
    "meta a list": (_set("meta", lambda a: np.array("[1, 2]")), ["meta", "JSON object"]),
    "meta bytes": (_set("meta", lambda a: np.array(b"{}")), ["'meta'", "unicode"]),
    "meta not 0-d": (_set("meta", lambda a: np.array([str(a["meta"][()])])), ["'meta'", "0-d"]),
    "meta missing fields": (_meta_without("seed", "source"), ["meta", "'seed'", "'source'"]),
    "meta wrong type": (_meta(n_agents="4"), ["'n_agents'", "integer"]),
    "meta bool seed": (_meta(seed=True), ["'seed'", "integer"]),
    "meta env_params not numbers": (_meta(env_params={"dt": "fast"}), ["'env_params'", "numbers"]),
    "meta huge int env param": (_meta(env_params={"dt": 10**400}), []),  # valid: ints are finite
    "future format version": (_meta(format_version=FORMAT_VERSION + 1), ["format version", f"1 to {FORMAT_VERSION}"]),
    "future version without new arrays": (
        lambda a: _meta(format_version=99)(_drop("states")(a)),
        ["format version is 99"],
    ),
    "meta n_agents disagrees": (_meta(n_agents=7), ["n_agents=7", "4 agents"]),
    "meta obs_size disagrees": (_meta(obs_size=9), ["obs_size=9", "5 features"]),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_each_malformed_file_is_one_demos_error_naming_the_problem(tmp_path, case):
    edit, fragments = MALFORMED[case]
    path = write_npz(tmp_path / "bad.npz", **edit(members(make_demos())))
    if not fragments:
        load_demos(path)
        return
    with pytest.raises(DemosError) as err:
        load_demos(path)
    assert_one_sentence(err.value, str(path), *fragments)


@pytest.mark.parametrize(
    "expected, fragment",
    [
        ({"scenario": "vicsek"}, "scenario='rendezvous' but 'vicsek'"),
        ({"n_agents": 10}, "n_agents=4 but 10"),
        ({"n_neighbours": 6}, "n_neighbours=3 but 6"),
        ({"obs_size": 7}, "obs_size=5 but 7"),
    ],
)
def test_a_file_for_another_setup_is_refused_naming_the_mismatch(tmp_path, expected, fragment):
    path = tmp_path / "d.npz"
    save_demos(path, make_demos())
    with pytest.raises(DemosError) as err:
        load_demos(path, **expected)
    assert_one_sentence(err.value, str(path), fragment)


# --- property tests ----------------------------------------------------------------------------

finite32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
json_number = st.one_of(st.integers(-(2**40), 2**40), st.floats(allow_nan=False, allow_infinity=False))


@st.composite
def demonstrations(draw):
    m, t, n, d = (draw(st.integers(1, 3)) for _ in range(4))
    arr = lambda *shape: draw(hnp.arrays(np.float32, shape, elements=finite32))
    meta = make_meta(
        scenario=draw(st.text(max_size=12)),
        n_agents=n,
        n_neighbours=draw(st.integers(0, 8)),
        obs_size=d,
        env_params=draw(st.dictionaries(st.text(max_size=6), json_number, max_size=4)),
        seed=draw(st.integers(-(2**63), 2**63)),
        expert_score=draw(st.none() | st.floats(allow_nan=False, allow_infinity=False)),
        source=draw(st.sampled_from(["expert", "rule", "tracks"])),
    )
    truncated = draw(hnp.arrays(np.bool_, (m, t)))
    return Demonstrations(arr(m, t, n, d), arr(m, t, n, 2), arr(m, t, n, d), arr(m, t, n, 4), truncated, meta)


@FUZZ
@given(demos=demonstrations())
def test_any_valid_demonstrations_round_trip(demos):
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "d.npz")
        save_demos(path, demos)
        assert load_demos(path) == demos
        assert os.listdir(tmp) == ["d.npz"]


def _valid_bytes(compressed: bool) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **members(make_demos(m=1, t=2, n=2, d=3)))
    return buf.getvalue()


VALID = {False: _valid_bytes(False), True: _valid_bytes(True)}


def _load_bytes(data: bytes):
    """Load ``data`` as a file: returns the demonstrations, or None for a DemosError."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "d.npz")
        with open(path, "wb") as f:
            f.write(data)
        try:
            return load_demos(path)
        except DemosError as err:
            assert "\n" not in str(err) and path in str(err)
            return None


@FUZZ
@given(
    compressed=st.booleans(),
    flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), min_size=1, max_size=4),
    cut=st.none() | st.floats(0, 1),
)
def test_corrupted_or_truncated_files_load_equal_or_raise_demos_error(compressed, flips, cut):
    data = bytearray(VALID[compressed])
    for where, xor in flips:
        data[int(where * len(data))] ^= xor
    if cut is not None:
        data = data[: int(cut * len(data))]
    loaded = _load_bytes(bytes(data))
    assert loaded is None or loaded == make_demos(m=1, t=2, n=2, d=3)


@FUZZ
@given(
    prefix=st.sampled_from([b"", b"PK\x03\x04", b"PK\x05\x06", VALID[False][:60]]),
    tail=st.binary(max_size=300),
)
def test_garbage_bytes_raise_demos_error(prefix, tail):
    assert _load_bytes(prefix + tail) is None
