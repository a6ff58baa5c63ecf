"""`python -m psairl_jax.run --scenario tracks --reward-from TRACKS_RUN --agents M`: PS-PPO on the fish's learned g
in the recording's arena at another group size, end to end on a tiny tracks run of a synthetic school, the start
frames of another group size by hand, and mismatched inputs refused with exit status 2 and nothing written."""

from __future__ import annotations

import dataclasses
import json
import shutil

import jax
import numpy as np
import pytest

from psairl_jax.run import EXIT_BAD_INPUT, main
from psairl_jax.tracks.synthetic import synthetic_school
from psairl_jax.tracks_reward_from import exploited, group_starts

TINY = ["--budget", "1", "--eval-seeds", "1", "--eval-episodes", "2", "--no-progress"]  # one iteration
METHODS = {"ppo_on_learned_g", "ps_airl", "vicsek", "random"}


@pytest.fixture(scope="module")
def fish_run(tmp_path_factory):
    """A finished tracks run (PS-AIRL only, one seed, one iteration) on 6 synthetic animals, and its data file."""
    from psairl_jax.tracks import options

    root = tmp_path_factory.mktemp("tracks_rf")
    data = root / "school6.npy"
    np.save(data, synthetic_school(n_animals=6, n_frames=240, fps=30.0, seed=3), allow_pickle=True)
    small_grid = dict(
        vicsek_radius_factors=(1.0,), vicsek_noises=(0.5,), vicsek_align_rates=(1.0,), vicsek_wall_factors=(0.0,)
    )
    full = options.tracks_options
    mp = pytest.MonkeyPatch()
    mp.setattr(options, "tracks_options", lambda args: dataclasses.replace(full(args), **small_grid))
    out = root / "fish"
    argv = ["--scenario", "tracks", "--data", str(data), "--algos", "ps-airl", "--seeds", "1"]
    code = main([*argv, "--episode-steps", "20", "--neighbours", "3", "--out", str(out), *TINY])
    mp.undo()
    assert code == 0
    return out, data


def _run(src, out, *flags):
    return main(["--scenario", "tracks", "--reward-from", str(src), "--out", str(out), *TINY, *flags])


def test_another_group_size_trains_on_the_fish_reward_and_reports_statistics_without_distances(
    fish_run, tmp_path, strict_json
):
    src, data = fish_run
    out = tmp_path / "n9"
    assert _run(src, out, "--agents", "9") == 0
    r = json.loads((out / "results.json").read_text())
    s = r["reward_from"]
    got = (r["scenario"], r["agents"], r["recorded_agents"], s["source_agents"], s["reward"])
    assert got == ("tracks", 9, 6, 6, "g")
    assert s["data"] == str(data.resolve()) and s["source_seed"] == 0
    assert r["distances"] is None and r["mean_normalised_distance"] is None  # no recording of 9 animals
    assert r["exploited"] is None  # nothing to measure it on
    assert set(r["statistics_means"]) == METHODS | {"recording"}
    for m in METHODS:
        assert r["statistics_means"][m]["speed"] > 0.0
        assert 0.0 <= r["statistics_means"][m]["polarisation"] <= 1.0
        g = r["learned_reward"][m]
        assert g["shift"] == pytest.approx((g["policy_mean"] - g["demos_mean"]) / g["demos_std"])
    # every method sees g against the same demonstrations
    assert len({r["learned_reward"][m]["demos_mean"] for m in METHODS}) == 1
    summary = (out / "summary.md").read_text()
    assert "No recording of 9 individuals" in summary and "PS-PPO on learned g" in summary
    assert (out / "ppo_on_g" / "metrics.jsonl").read_text().count("\n") == 1
    assert strict_json(out)


def test_the_recorded_group_size_is_scored_by_its_distance_to_the_held_out_recording(fish_run, tmp_path):
    src, _ = fish_run
    out = tmp_path / "n6"
    assert _run(src, out, "--agents", "6") == 0
    r = json.loads((out / "results.json").read_text())
    assert set(r["mean_normalised_distance"]) == METHODS
    assert r["mean_normalised_distance"]["random"] == pytest.approx(1.0)  # random is the unit
    assert all(np.isfinite(v) and v > 0 for v in r["mean_normalised_distance"].values())
    summary = (out / "summary.md").read_text()
    assert "Mean normalised distance to the held-out recording" in summary
    assert r["exploited"] == exploited(r["learned_reward"], r["mean_normalised_distance"])
    assert ("PS-PPO exploits this g" in summary) == r["exploited"]


def test_g_is_exploited_when_it_rates_ps_ppo_above_the_ps_airl_policy_that_is_closer_to_the_recording():
    g = lambda a, b: {"ppo_on_learned_g": {"shift": a}, "ps_airl": {"shift": b}}  # noqa: E731
    d = lambda a, b: {"ppo_on_learned_g": a, "ps_airl": b, "random": 1.0}  # noqa: E731
    assert exploited(g(-2.7, -3.6), d(2.07, 0.61)) is True  # higher g, farther: the fish8 case
    assert exploited(g(-2.7, -3.6), d(0.50, 0.61)) is False  # higher g and closer: g is right
    assert exploited(g(-3.9, -3.6), d(2.07, 0.61)) is False  # farther, but g agrees it is worse
    assert exploited(g(-2.7, -3.6), None) is None  # another group size: no recording
    assert exploited(g(None, -3.6), d(2.07, 0.61)) is None  # constant demonstrations: no shift


def test_start_frames_of_another_group_size_are_recorded_individuals_without_repeats():
    f, n = 4, 3
    starts = np.arange(f * n * 5, dtype=np.float32).reshape(f, n, 5)  # every row unique
    assert np.array_equal(group_starts(starts, n, jax.random.key(0)), starts)
    small = group_starts(starts, 2, jax.random.key(0))  # 2 of each frame's own 3
    assert small.shape == (f, 2, 5)
    for i in range(f):
        assert all(any(np.array_equal(row, r) for r in starts[i]) for row in small[i])
        assert len({tuple(row) for row in small[i]}) == 2
    big = group_starts(starts, 5, jax.random.key(1))  # c = 2 frames: f and f + 2 (mod 4)
    assert big.shape == (f, 5, 5)
    for i in range(f):
        pool = {tuple(r) for r in starts[i]} | {tuple(r) for r in starts[(i + 2) % f]}
        rows = {tuple(row) for row in big[i]}
        assert len(rows) == 5 and rows <= pool


def _refused(capsys, argv, out, *needles):
    assert main([*argv, "--out", str(out), "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    for needle in needles:
        assert needle in err, err
    assert not out.exists()


def test_mismatched_inputs_for_a_tracks_source_are_refused(fish_run, tmp_path, capsys):
    src, data = fish_run
    rf = ["--scenario", "tracks", "--reward-from", str(src)]
    _refused(capsys, [*rf, "--neighbours", "5"], tmp_path / "o1", "K = 3")
    _refused(capsys, [*rf, "--density", "2"], tmp_path / "o2", "--density", "not read by --reward-from")
    _refused(capsys, [*rf, "--episode-steps", "10"], tmp_path / "o3", "--episode-steps", "not read")
    _refused(capsys, ["--scenario", "vicsek", "--reward-from", str(src)], tmp_path / "o4", "--scenario tracks")
    _refused(capsys, [*rf, "--agents", "100000"], tmp_path / "o7", "at most")  # more than the start frames hold
    # the recording moved: named, with the flag that points to it
    moved = tmp_path / "moved"
    shutil.copytree(src, moved, ignore=shutil.ignore_patterns("ps_airl"))
    shutil.copytree(src / "ps_airl", moved / "ps_airl")
    res = json.loads((moved / "results.json").read_text())
    res["data"] = str(tmp_path / "gone.npy")
    (moved / "results.json").write_text(json.dumps(res))
    _refused(capsys, ["--scenario", "tracks", "--reward-from", str(moved)], tmp_path / "o5", "pass --data FILE")
    # ... and --data gives it back (checked only: a wrong file would be refused here)
    other = tmp_path / "other.npy"
    np.save(other, synthetic_school(n_animals=4, n_frames=240, fps=30.0, seed=3), allow_pickle=True)
    _refused(capsys, [*rf, "--data", str(other)], tmp_path / "o6", "trained on 6 individuals")
    same_n = tmp_path / "same_n.npy"  # another school of 6: its action box gives it away
    np.save(same_n, synthetic_school(n_animals=6, n_frames=240, fps=30.0, seed=4), allow_pickle=True)
    _refused(capsys, [*rf, "--data", str(same_n)], tmp_path / "o8", "not the same recording")
    (moved / "demos.npz").write_bytes(b"not an npz")
    res["data"] = str(data)
    (moved / "results.json").write_text(json.dumps(res))
    _refused(capsys, ["--scenario", "tracks", "--reward-from", str(moved)], tmp_path / "o9", "demonstrations")
