"""Subprocess smoke tests of `python -m psairl_jax.run` with tiny budgets.

The Vicsek run is conftest's `vicsek_run` (shared with test_reliability.py and test_resume_stages.py), and
the children share the session's persistent XLA compilation cache (conftest's `command`).
"""

import json

import pytest

from psairl_jax.run import main

TINY = ["--budget", "8000", "--demos", "2", "--eval-seeds", "1", "--eval-episodes", "2", "--no-progress"]


@pytest.fixture(scope="module")
def run_dir(vicsek_run):
    """A finished tiny Vicsek run of both learners (5 agents, 2 demonstrations)."""
    return vicsek_run.out


def test_a_tiny_vicsek_run_writes_a_complete_results_file(run_dir):
    results = json.loads((run_dir / "results.json").read_text())
    for key in (
        "scenario",
        "agents",
        "demos",
        "seed",
        "metric",
        "expert",
        "ps_airl",
        "bc",
        "random",
        "normalised",
        "timings_s",
        "config",
    ):
        assert key in results, key
    assert results["scenario"] == "vicsek" and results["agents"] == 5 and results["demos"] == 2
    for algo in ("expert", "ps_airl", "bc", "random"):
        assert 0.0 <= results[algo]["mean"] <= 300.0 and results[algo]["std"] >= 0.0
    # the rule expert aligns the swarm: far above random on the order-parameter score
    assert results["expert"]["mean"] > results["random"]["mean"] + 100
    assert set(results["normalised"]) == {"ps_airl", "bc"}
    for name in (
        "summary.md",
        "learning_curve.png",
        "reward_map_g.png",
        "reward_map_f.png",
        "demos.npz",
        "config.json",
    ):
        assert (run_dir / name).stat().st_size > 0, name
    assert "| 5 | PS-AIRL |" in (run_dir / "summary.md").read_text()


def test_the_command_ends_with_the_summary_table_and_where_the_files_are(vicsek_run):
    out = vicsek_run.out
    summary = (out / "summary.md").read_text().rstrip("\n")
    assert vicsek_run.stdout == f"{summary}\n\nresults in {out / 'results.json'} (all files in {out})\n"


def test_every_json_file_of_a_run_is_strict_json(run_dir, strict_json):
    """NaN and Infinity are not JSON: a strict parser must read every file (results, config, metrics,
    the checkpoints' metadata)."""
    parsed = strict_json(run_dir)
    assert {"results.json", "config.json", "ps_airl/metrics.jsonl"} <= set(parsed)
    assert any(p.startswith("bc/ckpt/") for p in parsed) and any(p.startswith("ps_airl/ckpt/") for p in parsed)


def test_an_existing_output_directory_is_not_overwritten_without_force(run_dir, capsys):
    before = (run_dir / "results.json").read_bytes()
    assert main(["--scenario", "vicsek", "--agents", "5", *TINY, "--out", str(run_dir)]) == 2  # in-process
    err = capsys.readouterr().err
    assert "already exists" in err and "Traceback" not in err
    assert (run_dir / "results.json").read_bytes() == before


def test_demonstrations_from_a_file_are_learned_without_an_expert(run_dir, command, tmp_path, strict_json):
    out = tmp_path / "from_file"
    proc = command(
        "--scenario",
        "vicsek",
        "--agents",
        "5",
        *TINY,
        "--algos",
        "bc",
        "--json",
        "--demos-file",
        str(run_dir / "demos.npz"),
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert json.loads(proc.stdout) == results  # --json: the results on stdout, for scripts
    strict_json(out)
    assert "bc" in results and "ps_airl" not in results
    # the expert's score comes from the demonstrations themselves
    assert results["expert"]["mean"] > results["random"]["mean"] + 100


def test_the_rendezvous_expert_mode_writes_expert_scripted_and_random(command, tmp_path, strict_json):
    out = tmp_path / "expert"
    # the expert of test_resume_stages.py's rendezvous runs (3 agents, 4800 agent-steps): its programs compile once
    proc = command(
        "--scenario",
        "rendezvous",
        "--algo",
        "expert",
        "--agents",
        "3",
        "--neighbours",
        "2",
        "--expert-budget",
        "4800",
        "--eval-seeds",
        "1",
        "--eval-episodes",
        "2",
        "--no-progress",
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    strict_json(out)
    results = json.loads((out / "results.json").read_text())
    for algo in ("expert", "scripted", "random"):
        assert results[algo]["mean"] < 0 and results[algo]["std"] >= 0
    # the scripted centroid controller gathers the swarm: far better than random actions (measured: -10 vs -205)
    assert results["scripted"]["mean"] > results["random"]["mean"] + 100
    summary = (out / "summary.md").read_text()
    assert "| 3 | Scripted centroid |" in summary and "normalised: random 0, scripted controller 1" in summary


def test_rendezvous_demonstrations_without_an_expert_score_give_null_not_nan(command, tmp_path, strict_json):
    """The true reward needs no expert to score it, but then there is nothing to normalise against."""
    import jax

    from psairl_jax.demos import save_demos
    from psairl_jax.envs import make
    from psairl_jax.evaluate import expert_act
    from psairl_jax.pipeline import collect_demos

    env, params = make("rendezvous", n_agents=3, n_neighbours=2)
    demos = collect_demos(
        env, params, expert_act(env, params), jax.random.key(0), 2, seed=0, score=None, source="scripted"
    )
    save_demos(tmp_path / "demos.npz", demos)
    out = tmp_path / "run"
    proc = command(
        "--scenario",
        "rendezvous",
        "--agents",
        "3",
        "--neighbours",
        "2",
        *TINY,
        "--algos",
        "bc",
        "--demos-file",
        str(tmp_path / "demos.npz"),
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    strict_json(out)
    results = json.loads((out / "results.json").read_text())
    assert results["expert"] == {"mean": None, "std": None} and results["normalised"] == {"bc": None}
    assert results["bc"]["mean"] < 0 and results["scripted"]["mean"] > results["random"]["mean"]
    summary = (out / "summary.md").read_text()
    assert "| 3 | Expert | unknown |  |" in summary and "no expert score" in summary
    assert summary in proc.stdout
