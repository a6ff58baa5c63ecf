"""Format version 3 (issue 26 item 5): simulated demonstrations store states and rebuild their
observations on load, bit for bit; tracks store obs once; old files load; damaged ones are refused."""

import json
import zipfile

import jax
import numpy as np
import pytest

from psairl_jax import demos as demos_lib
from psairl_jax.demos import Demonstrations, DemosError, load_demos, make_meta, save_demos
from psairl_jax.envs import make
from psairl_jax.evaluate import expert_act
from psairl_jax.pipeline import collect_demos

SMALL = {"vicsek": dict(n_agents=5, n_neighbours=3, max_steps=12), "rendezvous": dict(n_agents=4, n_neighbours=2)}


@pytest.fixture(scope="module", params=sorted(SMALL))
def simulated(request):
    """2 rule-expert episodes of a small swarm, as the job collects them."""
    env, params = make(request.param, **{"max_steps": 10, **SMALL[request.param]})
    return collect_demos(env, params, expert_act(env, params), jax.random.key(3), 2, seed=0, score=None, source="rule")


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """Tracks demonstrations of a synthetic school with missing detections: a mask, no simulator."""
    from psairl_jax.tracks.data import build_arena, prepare_tracks, tracks_demos
    from psairl_jax.tracks.options import TracksOptions
    from psairl_jax.tracks.synthetic import synthetic_school

    path = tmp_path_factory.mktemp("tracks") / "school.npy"
    np.save(path, synthetic_school(5, 200, seed=0, missing=0.05), allow_pickle=True)
    data = prepare_tracks(path, TracksOptions(episode_steps=10))
    env, params, _ = build_arena(data, 3, 10)
    return tracks_demos(data, env, params, episode_steps=10, seed=0, mirror=True)


def bits(a):
    return a.dtype, a.shape, a.tobytes()


def members(path) -> dict:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def layout(path) -> str:
    return str(members(path)["layout"][()])


def assert_same(loaded: Demonstrations, demos: Demonstrations):
    for name in demos_lib.ARRAY_NAMES:
        assert bits(getattr(loaded, name)) == bits(getattr(demos, name)), name
    assert (loaded.mask is None) == (demos.mask is None)
    if demos.mask is not None:
        assert bits(loaded.mask) == bits(demos.mask)
    assert loaded.meta == demos.meta and loaded == demos


def test_simulated_demonstrations_store_no_observations_and_rebuild_them_bit_for_bit(simulated, tmp_path):
    path = tmp_path / "demos.npz"
    save_demos(path, simulated)
    stored = set(members(path))
    assert layout(path) == "rebuilt" and {"obs", "next_obs"}.isdisjoint(stored)
    assert stored == {"actions", "states", "truncated", "final_obs", "layout", "meta"}
    assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zipfile.ZipFile(path).infolist())
    demos_lib._observer.cache_clear()  # rebuild with a fresh compile, as a new process would
    loaded = load_demos(path)
    assert np.array_equal(loaded.obs, simulated.obs) and np.array_equal(loaded.next_obs, simulated.next_obs)
    assert_same(loaded, simulated)
    # the turn rate the observations show is the one executed the step before (0 at the start)
    assert np.abs(simulated.actions[:, :-1, :, 1]).max() > 0


def test_observations_the_simulator_does_not_reproduce_are_stored(simulated, tmp_path):
    """save_demos rebuilds before it leaves the observations out: a mismatch keeps them in the file."""
    obs = simulated.obs.copy()
    obs[0, 0, 0, -1] += 0.5  # t = 0 is nobody's next_obs, so next_obs is still obs shifted
    changed = Demonstrations(
        obs, simulated.actions, simulated.next_obs, simulated.states, simulated.truncated, simulated.meta
    )
    path = tmp_path / "demos.npz"
    save_demos(path, changed)
    assert layout(path) == "shifted" and "next_obs" not in members(path)
    assert_same(load_demos(path), changed)


def test_tracks_demonstrations_with_a_mask_store_obs_once_and_round_trip_exactly(tracked, tmp_path):
    assert tracked.mask is not None and not tracked.mask.all() and tracked.meta["scenario"] == "arena"
    # what the shifted layout relies on, checked on the demonstrations themselves (bits, not values)
    assert bits(tracked.next_obs[:, :-1].copy()) == bits(tracked.obs[:, 1:].copy())
    path = tmp_path / "demos.npz"
    save_demos(path, tracked)
    stored = members(path)
    assert layout(path) == "shifted" and "next_obs" not in stored and "mask" in stored
    assert stored["final_obs"].shape == (tracked.n_episodes, tracked.n_agents, tracked.obs_size)
    assert_same(load_demos(path), tracked)


def test_next_obs_that_is_not_obs_shifted_is_stored_in_full(tmp_path):
    rng = np.random.default_rng(0)
    f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
    meta = make_meta("other", 3, 2, 5, {"dt": 0.1}, 0, None, "expert")
    demos = Demonstrations(
        f32(2, 4, 3, 5), f32(2, 4, 3, 2), f32(2, 4, 3, 5), f32(2, 4, 3, 4), np.zeros((2, 4), bool), meta
    )
    path = tmp_path / "demos.npz"
    save_demos(path, demos)
    assert layout(path) == "full" and {"obs", "next_obs"} <= set(members(path))
    assert_same(load_demos(path), demos)


def write_old(path, demos: Demonstrations, version: int):
    """The file the version 1 and 2 writer made: every array in full, uncompressed, no layout."""
    arrays = {n: getattr(demos, n) for n in demos_lib.ARRAY_NAMES}
    if demos.mask is not None:
        arrays["mask"] = demos.mask
    meta = {**demos.meta, "format_version": version}
    np.savez(path, **arrays, meta=np.array(json.dumps(meta, sort_keys=True)))
    return meta


@pytest.mark.parametrize("version", [1, 2])
def test_a_version_1_or_2_file_still_loads_to_the_same_arrays(simulated, tmp_path, version):
    path = tmp_path / "old.npz"
    meta = write_old(path, simulated, version)
    loaded = load_demos(path)
    assert loaded.meta == meta and loaded.meta["format_version"] == version
    for name in demos_lib.ARRAY_NAMES:
        assert bits(getattr(loaded, name)) == bits(getattr(simulated, name)), name
    # saved again, it becomes version 3 and the same arrays
    save_demos(tmp_path / "new.npz", loaded)
    again = load_demos(tmp_path / "new.npz")
    assert again.meta == {**meta, "format_version": 3} and layout(tmp_path / "new.npz") == "rebuilt"
    for name in demos_lib.ARRAY_NAMES:
        assert bits(getattr(again, name)) == bits(getattr(simulated, name)), name


def test_an_old_file_with_a_mask_loads_and_ignores_what_version_3_added(tracked, tmp_path):
    path = tmp_path / "old.npz"
    write_old(path, tracked, 2)
    arrays = members(path)
    np.savez(path, **arrays, layout=np.array("rebuilt"))  # not read in a version 2 file
    loaded = load_demos(path)
    assert bits(loaded.mask) == bits(tracked.mask) and bits(loaded.next_obs) == bits(tracked.next_obs)


def _edit(path, change):
    arrays = change(members(path))
    np.savez_compressed(path, **arrays)


def _meta(**changes):
    def change(a):
        return {**a, "meta": np.array(json.dumps({**json.loads(str(a["meta"][()])), **changes}))}

    return change


def _drop(*keys):
    return lambda a: {k: v for k, v in a.items() if k not in keys}


def _set(key, fn):
    return lambda a: {**a, key: fn(a)}


def _nan(key):
    def change(a):
        x = a[key].copy()
        x.flat[1] = np.nan
        return {**a, key: x}

    return change


TAMPERED = {
    "rebuilt": {
        "no states": (_drop("states"), ["missing 'states'"]),
        "no final_obs": (_drop("final_obs"), ["missing 'final_obs'"]),
        "no layout": (_drop("layout"), ["missing 'obs', 'next_obs'"]),
        "obs added": (_set("obs", lambda a: np.zeros((1,), np.float32)), ["holds 'obs'", "'rebuilt'"]),
        "unknown layout": (_set("layout", lambda a: np.array("zipped")), ["'layout' is 'zipped'"]),
        "layout not a string": (_set("layout", lambda a: np.array(3)), ["'layout'", "0-d unicode"]),
        "states 3 wide": (_set("states", lambda a: a["states"][..., :3]), ["'states'", "shape"]),
        "actions shorter": (_set("actions", lambda a: a["actions"][:, :-1]), ["'actions'", "inconsistent"]),
        "final_obs of one episode": (_set("final_obs", lambda a: a["final_obs"][:1]), ["'final_obs'", "inconsistent"]),
        "final_obs 4-d": (_set("final_obs", lambda a: a["final_obs"][None]), ["'final_obs'", "3"]),
        "nan in states": (_nan("states"), ["'states'", "NaN"]),
        "nan in final_obs": (_nan("final_obs"), ["'final_obs'", "NaN"]),
        "not a simulator": (_meta(scenario="arena"), ["no simulator"]),
        "env_params short": (_meta(env_params={"radius": 0.3}), ["env_params", "radius"]),
        "impossible env_params": (lambda a: _meta(env_params={**_params(a), "radius": -1.0})(a), ["radius"]),
        "other K": (_meta(n_neighbours=1), ["obs_size"]),
        "other N": (_meta(n_agents=3), ["n_agents=3"]),
    },
    "shifted": {
        "no states": (_drop("states"), ["missing 'states'"]),
        "no obs": (_drop("obs"), ["missing 'obs'"]),
        "next_obs added": (_set("next_obs", lambda a: a["obs"]), ["holds 'next_obs'", "'shifted'"]),
        "final_obs of one agent": (_set("final_obs", lambda a: a["final_obs"][:, :1]), ["'final_obs'", "inconsistent"]),
        "mask of one step": (_set("mask", lambda a: a["mask"][:, :1]), ["'mask'"]),
    },
}


def _params(a):
    return json.loads(str(a["meta"][()]))["env_params"]


@pytest.mark.parametrize("case", [(lay, name) for lay, cases in TAMPERED.items() for name in cases])
def test_a_damaged_version_3_file_is_refused_in_one_sentence(simulated, tracked, tmp_path, case):
    kind, name = case
    change, fragments = TAMPERED[kind][name]
    path = tmp_path / "demos.npz"
    save_demos(path, simulated if kind == "rebuilt" else tracked)
    assert layout(path) == kind
    _edit(path, change)
    with pytest.raises(DemosError) as err:
        load_demos(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.endswith(".") and msg.startswith(f"Demonstrations file {path} is ")
    for fragment in fragments:
        assert fragment in msg, (fragment, msg)
