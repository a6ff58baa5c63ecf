"""Result files: the one atomic writer and strict JSON (psairl_jax.io), null for missing values,
the environment parameters demonstrations carry, and the demonstrations' own Vicsek score."""

import json
import math
import os
import stat

import jax
import numpy as np
import pytest

from psairl_jax import demos as demos_io
from psairl_jax import io
from psairl_jax.envs import make, param_dict
from psairl_jax.evaluate import expert_act
from psairl_jax.pipeline import collect_demos, demo_score, normalised_or_none, summary_markdown
from psairl_jax.rollout import episode_scores, run_episodes


def strict(text: str):
    def refuse(token):
        raise ValueError(f"{token} is not JSON")

    return json.loads(text, parse_constant=refuse)


# --- psairl_jax.io -----------------------------------------------------------------------------------


def test_strict_json_writes_null_for_nan_and_infinities_and_plain_numbers_for_numpy():
    obj = {
        "nan": float("nan"),
        "inf": np.float32("inf"),
        "neg": -math.inf,
        "x": np.float64(1.5),
        "n": np.int32(3),
        "arr": np.array([1.0, np.nan]),
        "tuple": (1, 2),
        "ok": True,
        "none": None,
    }
    text = io.dumps(obj)
    assert strict(text) == {
        "nan": None,
        "inf": None,
        "neg": None,
        "x": 1.5,
        "n": 3,
        "arr": [1.0, None],
        "tuple": [1, 2],
        "ok": True,
        "none": None,
    }
    with pytest.raises(ValueError):
        io.loads('{"a": NaN}')
    assert io.loads(io.jsonl([{"a": float("nan")}, {"b": 1}]).splitlines()[0]) == {"a": None}


def test_atomic_write_leaves_no_temporary_file_and_gives_the_umask_mode(tmp_path):
    old = os.umask(0o022)
    try:
        io.write_json(tmp_path / "r.json", {"a": 1})
        io.atomic_write(tmp_path / "b.bin", b"\x00\x01")
        io.atomic_write(tmp_path / "f.bin", lambda f: f.write(b"abc"))
        os.umask(0o077)
        io.atomic_write(tmp_path / "private.txt", "x")
    finally:
        os.umask(old)
    mode = lambda name: stat.S_IMODE((tmp_path / name).stat().st_mode)  # noqa: E731
    assert mode("r.json") == mode("b.bin") == 0o644 and mode("private.txt") == 0o600
    assert (tmp_path / "r.json").read_text() == '{\n  "a": 1\n}\n' and (tmp_path / "f.bin").read_bytes() == b"abc"
    assert sorted(os.listdir(tmp_path)) == ["b.bin", "f.bin", "private.txt", "r.json"]


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    path = tmp_path / "r.json"
    io.write_json(path, {"old": True})

    def boom(f):
        f.write(b"half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        io.atomic_write(path, boom)
    with pytest.raises(TypeError):  # a set is not JSON: refused before anything is written
        io.write_json(path, {"bad": {1, 2}})
    assert strict(path.read_text()) == {"old": True} and os.listdir(tmp_path) == ["r.json"]


def test_saved_demonstrations_have_the_normal_file_mode(tmp_path):
    env, params = make("vicsek", n_agents=3, n_neighbours=2, max_steps=4)
    demos = collect_demos(env, params, expert_act(env, params), jax.random.key(0), 1, seed=0, score=None, source="rule")
    old = os.umask(0o022)
    try:
        demos_io.save_demos(tmp_path / "d.npz", demos)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "d.npz").stat().st_mode) == 0o644


# --- null where a value is missing ----------------------------------------------------------------


def test_normalised_scores_are_none_without_an_expert_score_or_gap():
    assert normalised_or_none(5.0, 0.0, 10.0) == 0.5
    assert normalised_or_none(5.0, 0.0, None) is None and normalised_or_none(None, 0.0, 1.0) is None
    assert normalised_or_none(5.0, 3.0, 3.0) is None  # expert equal to random: no scale


def test_the_summary_of_demonstrations_without_an_expert_score_says_so():
    results = {
        "scenario": "rendezvous",
        "metric": "episode_return",
        "agents": 5,
        "demos": 2,
        "expert": {"mean": None, "std": None},
        "random": {"mean": -300.0, "std": 5.0},
        "bc": {"mean": -200.0, "std": 3.0},
        "normalised": {"bc": None},
        "timings_s": {"bc": 1.0},
    }
    text = summary_markdown(results)
    assert "| 5 | Expert | unknown |  |" in text and "| 5 | Behavioral cloning | -200.00 ± 3.00 |  |" in text
    assert "no expert score" in text
    assert strict(io.dumps(results))["expert"] == {"mean": None, "std": None}


# --- demonstrations and their environment --------------------------------------------------------------


@pytest.fixture(scope="module")
def vicsek_demos():
    env, params = make("vicsek", n_agents=5, n_neighbours=4, max_steps=30)
    act = expert_act(env, params)
    key = jax.random.key(3)
    demos = collect_demos(env, params, act, key, 3, seed=3, score=None, source="rule")
    ep = jax.jit(lambda k: run_episodes(env, params, act, k, 3))(key)
    return env, params, demos, ep


def test_the_vicsek_demonstration_score_is_the_order_parameter_after_each_step(vicsek_demos):
    """The same score rollout.score_episodes gives a policy: eq. 13 on the state after each step."""
    env, params, demos, ep = vicsek_demos
    want = np.asarray(episode_scores("vicsek", ep), np.float64)
    got = demo_score(env, params, demos)
    np.testing.assert_allclose(got["mean"], want.mean(), rtol=1e-6)
    np.testing.assert_allclose(got["std"], want.std(), rtol=1e-4, atol=1e-6)
    # the pre-step headings (the old score) are one step off: they miss the last step, count the first
    from psairl_jax.envs import order_parameter

    before = np.asarray(jax.vmap(jax.vmap(order_parameter))(demos.states[..., 2])).sum(1)
    assert abs(before.mean() - want.mean()) > 1e-3


def test_demonstrations_recorded_with_other_environment_parameters_are_refused(vicsek_demos, tmp_path):
    env, params, demos, _ = vicsek_demos
    path = tmp_path / "d.npz"
    demos_io.save_demos(path, demos)
    same = demos_io.load_demos(path, env_params=param_dict(params))  # float32 round trip still matches
    assert same.meta["env_params"]["radius"] == pytest.approx(params.radius)
    other = dict(param_dict(params), noise=0.5, radius=0.1)
    with pytest.raises(demos_io.EnvMismatchError) as err:
        demos_io.load_demos(path, env_params=other)
    msg = str(err.value)
    assert "noise 0.3 in the file but 0.5 in this run" in msg and "radius 0.3 in the file but 0.1" in msg
    assert msg.startswith(f"Demonstrations file {path} was recorded") and msg.endswith(").") and "\n" not in msg
    bare = dataclass_replace_meta(demos, env_params={})
    demos_io.save_demos(tmp_path / "bare.npz", bare)
    missing = "no value recorded for action_cost, dt, .*noise, omega_max, radius"
    with pytest.raises(demos_io.EnvMismatchError, match=missing):
        demos_io.load_demos(tmp_path / "bare.npz", env_params=param_dict(params))
    assert demos_io.load_demos(tmp_path / "bare.npz").n_episodes == 3  # no check asked for


def dataclass_replace_meta(demos, **meta):
    import dataclasses

    return dataclasses.replace(demos, meta=dict(demos.meta, **meta))


def test_a_fifo_is_refused_as_demonstrations_without_blocking(tmp_path):
    path = tmp_path / "pipe.npz"
    os.mkfifo(path)
    with pytest.raises(demos_io.DemosError, match="not a regular file"):
        demos_io.load_demos(path)
