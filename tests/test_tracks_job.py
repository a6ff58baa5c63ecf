"""The tracks job's command line (flags, messages naming them), the spread-aware verdict, and an end-to-end run
on a synthetic school of 60 animals with missing detections and a tiny budget over 2 seeds."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from psairl_jax.run import build_parser, main
from psairl_jax.tracks.options import TracksOptions, tracks_options
from psairl_jax.tracks.report import compare_methods, verdict
from psairl_jax.tracks.synthetic import synthetic_school

TINY_JOB = ["--budget", "1", "--eval-seeds", "1", "--eval-episodes", "3", "--no-progress"]


@pytest.fixture(scope="module")
def school(tmp_path_factory):
    """60 animals, 300 frames at 30 fps, 6 % of the detections knocked out (half in long runs)."""
    rec = synthetic_school(n_animals=60, n_frames=300, fps=30.0, seed=1, missing=0.06)
    path = tmp_path_factory.mktemp("school") / "school60.npy"
    np.save(path, rec, allow_pickle=True)
    return str(path)


def _options(*flags) -> TracksOptions:
    return tracks_options(build_parser().parse_args(["--scenario", "tracks", "--data", "x.npy", *flags]))


def test_every_tracks_flag_reaches_the_options_with_defaults_that_work():
    assert _options() == TracksOptions() and TracksOptions().seeds == 3 and TracksOptions().turn_horizon == 0.5
    o = _options(
        "--episode-steps",
        "20",
        "--max-gap",
        "3",
        "--subsample",
        "1",
        "--holdout",
        "0.25",
        "--min-tracked",
        "0.5",
        "--seeds",
        "2",
        "--turn-horizon",
        "0.25",
        "--fps",
        "30",
        "--min-id-probability",
        "0.9",
    )
    assert (
        o.episode_steps,
        o.max_gap,
        o.subsample,
        o.holdout,
        o.min_tracked,
        o.seeds,
        o.turn_horizon,
        o.fps,
        o.min_id_probability,
    ) == (20, 3, 1, 0.25, 0.5, 2, 0.25, 30.0, 0.9)


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--holdout", "0"], "--holdout"),
        (["--holdout", "1.5"], "--holdout"),
        (["--seeds", "0"], "--seeds"),
        (["--episode-steps", "0"], "--episode-steps"),
        (["--min-tracked", "1.5"], "--min-tracked"),
        (["--max-gap", "-1"], "--max-gap"),
        (["--subsample", "0"], "--subsample"),
        (["--turn-horizon", "0"], "--turn-horizon"),
        (["--max-gap", "2.5"], "--max-gap"),
        (["--min-id-probability", "1.5"], "--min-id-probability"),
    ],
)
def test_a_bad_tracks_flag_is_named_with_exit_status_2(tmp_path, capsys, school, flags, named):
    code = main(["--scenario", "tracks", "--data", school, "--out", str(tmp_path / "o"), *flags, "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and named in err and "Traceback" not in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--episode-steps", "400"], "--episode-steps"),  # longer than the training part
        (["--min-tracked", "1.0", "--max-gap", "0"], "--min-tracked"),  # nobody is tracked in every frame
        (["--subsample", "200"], "--subsample"),  # too few frames left to split
        (["--min-id-probability", "0.5"], "--min-id-probability"),  # the file has no identity probabilities
    ],
)
def test_an_unusable_setting_for_this_recording_names_the_flag_that_fixes_it(tmp_path, capsys, school, flags, named):
    code = main(["--scenario", "tracks", "--data", school, "--out", str(tmp_path / "o"), *flags, *TINY_JOB])
    err = capsys.readouterr().err
    assert code == 2 and named in err and err.count("\n") == 1, err


def test_tracks_flags_are_refused_for_the_simulated_scenarios(tmp_path, capsys):
    assert main(["--scenario", "vicsek", "--seeds", "2", "--out", str(tmp_path / "o")]) == 2
    assert "--seeds is read only by --scenario tracks" in capsys.readouterr().err


def test_the_verdict_says_whether_a_difference_exceeds_the_spread_over_seeds():
    clear = {"ps_airl": [0.50, 0.52, 0.51], "bc": [0.70, 0.69, 0.72], "vicsek": [0.90, 0.95, 0.93]}
    v = verdict(clear)
    assert v["closest"] == "ps_airl" and v["ranking"] == ["ps_airl", "bc", "vicsek"]
    assert v["against_runner_up"]["exceeds_spread"] and v["against_runner_up"]["seeds_won"] == 3
    assert v["against_runner_up"]["difference"] == pytest.approx(0.19333, abs=1e-4)
    noisy = {"ps_airl": [0.50, 0.80, 0.60], "bc": [0.62, 0.66, 0.70]}
    c = compare_methods(noisy, "ps_airl", "bc")
    assert c["difference"] == pytest.approx(0.66 - 0.6333, abs=1e-3) and not c["exceeds_spread"]
    behind = compare_methods(clear, "bc", "ps_airl")  # a clear loss also exceeds the spread
    assert behind["difference"] < 0 and behind["exceeds_spread"] and behind["seeds_won"] == 0
    acc = verdict({"ps_airl": [0.6, 0.62], "bc": [0.55, 0.56], "vicsek": [0.5, 0.5]}, lower_is_better=False)
    assert acc["closest"] == "ps_airl" and acc["ps_airl_against"]["vicsek"]["exceeds_spread"]
    one = compare_methods({"ps_airl": [0.5], "bc": [0.6]}, "ps_airl", "bc")
    assert one["spread"] is None and one["exceeds_spread"] is None  # one seed: no spread


def _strict(text: str):
    def refuse(token):
        raise ValueError(token)

    return json.loads(text, parse_constant=refuse)


def test_sixty_animals_with_missing_detections_run_end_to_end_over_two_seeds(tmp_path, capsys, school, monkeypatch):
    # The command's options with a smaller Vicsek grid (8 points, 2 fitting episodes, not 280 and 8): the grid
    # search is the same vmapped program, and its size is not what this test is about (it was 40 % of its time).
    from psairl_jax.tracks import options

    small_grid = dict(
        vicsek_radius_factors=(1.0, float("inf")),
        vicsek_noises=(0.25, 1.0),
        vicsek_align_rates=(1.0,),
        vicsek_wall_factors=(0.0, 1.0),
        vicsek_fit_episodes=2,
        field_horizons=(),  # the field's horizons (0.5 s, 1 s) are checked by test_tracks_pipeline's tiny run
    )
    full = options.tracks_options
    monkeypatch.setattr(options, "tracks_options", lambda args: dataclasses.replace(full(args), **small_grid))
    out = tmp_path / "school"
    code = main(
        [
            "--scenario",
            "tracks",
            "--data",
            school,
            "--out",
            str(out),
            "--seeds",
            "2",
            "--episode-steps",
            "30",
            "--turn-horizon",
            "0.2",
            *TINY_JOB,
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0, printed
    res = _strict((out / "results.json").read_text())
    methods = {"ps_airl", "bc", "vicsek", "random"}
    assert res["agents"] + len(res["data_info"]["dropped_individuals"]) == 60 and res["agents"] >= 55
    assert res["seeds"] == [0, 1] and len(res["per_seed"]) == 2
    assert res["data_info"]["missing"]["raw"] >= 0.05 and res["data_info"]["masked_fraction"] > 0.0
    assert set(res["mean_normalised_distance"]) == methods == set(res["mean_normalised_distance_std"])
    for m in methods - {"random"}:
        per = [r["mean_normalised_distance"][m] for r in res["per_seed"]]
        assert res["mean_normalised_distance"][m] == pytest.approx(np.mean(per))
        assert res["mean_normalised_distance_std"][m] == pytest.approx(np.std(per, ddof=1))
        assert set(res["normalised_distances_std"][m]) == set(res["normalised_distances"][m])
    turn = res["turning_side"]
    assert turn["horizon_steps"] == 3 and turn["pairs"] > 0 and turn["chance"] == 0.5 and 0.5 <= turn["majority"] <= 1
    assert set(turn["accuracy"]) == {"ps_airl", "bc", "vicsek"} and all(0 <= a <= 1 for a in turn["accuracy"].values())
    assert res["verdict"]["distance"]["closest"] in methods and "ps_airl_against" in res["verdict"]["turning_side"]
    summary = (out / "summary.md").read_text()
    assert "2 seeds" in summary and "±" in summary and "turning side" in summary and "spread over seeds" in summary
    assert summary in printed.replace("\r", "") or summary.splitlines()[0] in printed
    for name in (
        "trajectories.png",
        "histograms.png",
        "demos.npz",
        "ps_airl/seed0/metrics.jsonl",
        "ps_airl/seed1/metrics.jsonl",
    ):
        assert (out / name).stat().st_size > 0
    from psairl_jax.demos import load_demos

    demos = load_demos(out / "demos.npz")
    assert demos.mask is not None and demos.meta["format_version"] == 3
    config = _strict((out / "config.json").read_text())["tracks"]
    assert config["seeds"] == 2 and config["vicsek_fit_episodes"] == 2  # the options the command ran with
