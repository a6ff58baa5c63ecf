"""Subprocess smoke tests of `python -m psairl_jax.run` with tiny budgets."""

import json
import os
import subprocess
import sys

import pytest

TINY = ["--budget", "8000", "--demos", "2", "--eval-seeds", "1", "--eval-episodes", "2", "--no-progress"]


def run_cli(*args, cwd=None):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "psairl_jax.run", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=600)  # fmt: skip


@pytest.fixture(scope="module")
def vicsek_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "vicsek"
    proc = run_cli("--scenario", "vicsek", "--agents", "5", *TINY, "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


def test_a_tiny_vicsek_run_writes_a_complete_results_file(vicsek_run):
    results = json.loads((vicsek_run / "results.json").read_text())
    for key in ("scenario", "agents", "demos", "seed", "metric", "expert", "ps_airl", "bc", "random",
                "normalised", "timings_s", "config"):  # fmt: skip
        assert key in results, key
    assert results["scenario"] == "vicsek" and results["agents"] == 5 and results["demos"] == 2
    for algo in ("expert", "ps_airl", "bc", "random"):
        assert 0.0 <= results[algo]["mean"] <= 300.0 and results[algo]["std"] >= 0.0
    # the rule expert aligns the swarm: far above random on the order-parameter score
    assert results["expert"]["mean"] > results["random"]["mean"] + 100
    assert set(results["normalised"]) == {"ps_airl", "bc"}
    for name in ("summary.md", "learning_curve.png", "reward_map_g.png", "reward_map_f.png", "demos.npz",
                 "config.json"):  # fmt: skip
        assert (vicsek_run / name).stat().st_size > 0, name
    assert "| 5 | PS-AIRL |" in (vicsek_run / "summary.md").read_text()


def test_an_existing_output_directory_is_not_overwritten_without_force(vicsek_run):
    before = (vicsek_run / "results.json").read_bytes()
    proc = run_cli("--scenario", "vicsek", "--agents", "5", *TINY, "--out", str(vicsek_run))
    assert proc.returncode == 2
    assert "already exists" in proc.stderr and "Traceback" not in proc.stderr
    assert (vicsek_run / "results.json").read_bytes() == before


def test_demonstrations_from_a_file_are_learned_without_an_expert(vicsek_run, tmp_path):
    out = tmp_path / "from_file"
    proc = run_cli("--scenario", "vicsek", "--agents", "5", *TINY, "--algos", "bc",
                   "--demos-file", str(vicsek_run / "demos.npz"), "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert "bc" in results and "ps_airl" not in results
    # the expert's score comes from the demonstrations themselves
    assert results["expert"]["mean"] > results["random"]["mean"] + 100


def test_the_rendezvous_expert_mode_writes_expert_scripted_and_random(tmp_path):
    out = tmp_path / "expert"
    proc = run_cli("--scenario", "rendezvous", "--algo", "expert", "--agents", "5", "--expert-budget", "8000",
                   "--eval-seeds", "1", "--eval-episodes", "2", "--no-progress", "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    for algo in ("expert", "scripted", "random"):
        assert results[algo]["mean"] < 0 and results[algo]["std"] >= 0
    # the scripted centroid controller gathers the swarm: far better than random actions
    assert results["scripted"]["mean"] > results["random"]["mean"] + 100
    summary = (out / "summary.md").read_text()
    assert "| 5 | Scripted centroid |" in summary and "normalised: random 0, scripted controller 1" in summary
