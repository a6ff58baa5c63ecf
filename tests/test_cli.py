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
    (out.parent / "stdout.txt").write_text(proc.stdout)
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


def test_the_command_ends_with_the_summary_table_and_where_the_files_are(vicsek_run):
    stdout = (vicsek_run.parent / "stdout.txt").read_text()
    summary = (vicsek_run / "summary.md").read_text().rstrip("\n")
    assert stdout == f"{summary}\n\nresults in {vicsek_run / 'results.json'} (all files in {vicsek_run})\n"


def test_every_json_file_of_a_run_is_strict_json(vicsek_run, strict_json):
    """NaN and Infinity are not JSON: a strict parser must read every file (results, config, metrics,
    the checkpoints' metadata)."""
    parsed = strict_json(vicsek_run)
    assert {"results.json", "config.json", "ps_airl/metrics.jsonl"} <= set(parsed)
    assert any(p.startswith("bc/ckpt/") for p in parsed) and any(p.startswith("ps_airl/ckpt/") for p in parsed)


def test_an_existing_output_directory_is_not_overwritten_without_force(vicsek_run):
    before = (vicsek_run / "results.json").read_bytes()
    proc = run_cli("--scenario", "vicsek", "--agents", "5", *TINY, "--out", str(vicsek_run))
    assert proc.returncode == 2
    assert "already exists" in proc.stderr and "Traceback" not in proc.stderr
    assert (vicsek_run / "results.json").read_bytes() == before


def test_demonstrations_from_a_file_are_learned_without_an_expert(vicsek_run, tmp_path, strict_json):
    out = tmp_path / "from_file"
    proc = run_cli("--scenario", "vicsek", "--agents", "5", *TINY, "--algos", "bc", "--json",
                   "--demos-file", str(vicsek_run / "demos.npz"), "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert json.loads(proc.stdout) == results  # --json: the results on stdout, for scripts
    strict_json(out)
    assert "bc" in results and "ps_airl" not in results
    # the expert's score comes from the demonstrations themselves
    assert results["expert"]["mean"] > results["random"]["mean"] + 100


def test_the_rendezvous_expert_mode_writes_expert_scripted_and_random(tmp_path, strict_json):
    out = tmp_path / "expert"
    proc = run_cli("--scenario", "rendezvous", "--algo", "expert", "--agents", "5", "--expert-budget", "8000",
                   "--eval-seeds", "1", "--eval-episodes", "2", "--no-progress", "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    strict_json(out)
    results = json.loads((out / "results.json").read_text())
    for algo in ("expert", "scripted", "random"):
        assert results[algo]["mean"] < 0 and results[algo]["std"] >= 0
    # the scripted centroid controller gathers the swarm: far better than random actions
    assert results["scripted"]["mean"] > results["random"]["mean"] + 100
    summary = (out / "summary.md").read_text()
    assert "| 5 | Scripted centroid |" in summary and "normalised: random 0, scripted controller 1" in summary


def test_rendezvous_demonstrations_without_an_expert_score_give_null_not_nan(tmp_path, strict_json):
    """The true reward needs no expert to score it, but then there is nothing to normalise against."""
    import jax

    from psairl_jax.demos import save_demos
    from psairl_jax.envs import make
    from psairl_jax.evaluate import expert_act
    from psairl_jax.pipeline import collect_demos

    env, params = make("rendezvous", n_agents=3, n_neighbours=2)
    demos = collect_demos(env, params, expert_act(env, params), jax.random.key(0), 2, seed=0, score=None,
                          source="scripted")  # fmt: skip
    save_demos(tmp_path / "demos.npz", demos)
    out = tmp_path / "run"
    proc = run_cli("--scenario", "rendezvous", "--agents", "3", "--neighbours", "2", *TINY, "--algos", "bc",
                   "--demos-file", str(tmp_path / "demos.npz"), "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    strict_json(out)
    results = json.loads((out / "results.json").read_text())
    assert results["expert"] == {"mean": None, "std": None} and results["normalised"] == {"bc": None}
    assert results["bc"]["mean"] < 0 and results["scripted"]["mean"] > results["random"]["mean"]
    summary = (out / "summary.md").read_text()
    assert "| 3 | Expert | unknown |  |" in summary and "no expert score" in summary
    assert summary in proc.stdout
