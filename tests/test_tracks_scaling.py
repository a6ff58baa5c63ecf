"""experiments/tracks_scaling.py: a --quick cell runs the tracks job on a synthetic school, scores the
generating rule itself beside it, writes scaling.json / .md / .png, and is skipped when run again."""

from __future__ import annotations

import importlib.util
import json
import os

import pytest

PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "experiments", "tracks_scaling.py")


@pytest.fixture(scope="module")
def scaling():
    spec = importlib.util.spec_from_file_location("tracks_scaling", PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_quick_cell_scores_every_method_and_the_generating_rule_then_is_skipped(scaling, tmp_path, monkeypatch):
    out = str(tmp_path / "scaling")
    flags = ["--out", out, "--quick", "--models", "fov", "--frames", "150", "--algos", "bc", "--seeds", "1"]
    assert scaling.main(flags) == 0
    cell = os.path.join(out, "fov_n5_f150")
    for name in ("school.npy", "results.json", "reference.json", "summary.md"):
        assert os.path.getsize(os.path.join(cell, name)) > 0
    rows = json.load(open(os.path.join(out, "scaling.json"), encoding="utf-8"))["rows"]
    by = {r["method"]: r for r in rows}
    assert set(by) == {"bc", "vicsek", "random", "reference"} and by["random"]["distance"] == 1.0
    # the rule that generated the school moves like its held-out frames, unlike random actions: its speed
    # and turning-rate distances are well below random's (the group statistics of 3 tiny rollouts are noise)
    ref = json.load(open(os.path.join(cell, "reference.json"), encoding="utf-8"))
    assert ref["model"] == "fov" and len(ref["per_seed"]) == 1
    norm = ref["per_seed"][0]["normalised_distances"]
    assert norm["speed"] < 0.6 and norm["turning_rate"] < 0.6
    side = by["reference"]["turning_side"]["1"]
    assert set(by["reference"]["turning_side"]) == {"0.5", "1"} and 0.0 <= side["accuracy"] <= 1.0
    md = open(os.path.join(out, "scaling.md"), encoding="utf-8").read()
    assert "fov model, 5 animals" in md and "| 150 | generating rule |" in md
    assert open(os.path.join(out, "scaling.png"), "rb").read(4) == b"\x89PNG"

    import psairl_jax.tracks_pipeline as tp

    def refuse(*a, **k):
        raise AssertionError("a finished cell was run again")

    monkeypatch.setattr(tp, "run_tracks", refuse)
    assert scaling.main(flags) == 0  # skipped: nothing rerun, the tables rewritten from the files


@pytest.mark.parametrize(
    ("flags", "named"),
    [(["--models", "boids"], "--models"), (["--frames", "0"], "--frames"), (["--algos", "gail"], "--algos")],
)
def test_bad_flags_are_named_with_exit_status_2(scaling, tmp_path, capsys, flags, named):
    assert scaling.main(["--out", str(tmp_path / "o"), *flags]) == 2
    assert named in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_the_tracks_tables_print_the_field_scores_when_the_results_have_them():
    spec = importlib.util.spec_from_file_location("tracks_tables", PATH.replace("tracks_scaling", "tracks_tables"))
    tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tables)
    row = {
        "majority": 0.55,
        "accuracy": {"ps_airl": 0.61, "bc": None},
        "accuracy_std": {"ps_airl": 0.02, "bc": None},
        "gain": {"ps_airl": 0.06, "bc": None},
        "auc": {"ps_airl": 0.64, "bc": None},
    }
    assert tables.field_lines({"1": row}) == [
        "- turning side at 1 s: majority side 0.550; PS-AIRL 0.610 ± 0.020 (gain +0.060, AUC 0.640)."
    ]
    assert tables.field_lines({}) == []


def test_the_learned_zones_are_compared_with_the_generating_models_radii(scaling, tmp_path):
    cell = tmp_path / "zonal_n30_f600"
    cell.mkdir()
    zones = {"radii": {"repulsion": 1.2, "attraction": None, "alignment": 3.0}}
    (cell / "results.json").write_text(json.dumps({"reward_zones": zones}))
    (tmp_path / "fov_n30_f600").mkdir()
    (tmp_path / "fov_n30_f600" / "results.json").write_text(json.dumps({"reward_zones": zones}))
    rows = scaling.collect_zones(str(tmp_path))
    z = {r["model"]: r["radii"] for r in rows}
    assert z["zonal"]["repulsion"] == {"true": 1.0, "learned": 1.2, "relative_error": pytest.approx(0.2)}
    assert (
        z["zonal"]["alignment"]["relative_error"] == pytest.approx(0.25) and z["zonal"]["attraction"]["learned"] is None
    )
    assert "alignment" not in z["fov"] and z["fov"]["repulsion"]["true"] == 1.5  # the fov model does not align
    md = scaling.zones_markdown(rows)
    assert "| zonal | 30 | 600 | 1.2 (true 1; 20%) | none found (true 10) | 3 (true 4; 25%) |" in md
    assert "(no such zone)" in md
