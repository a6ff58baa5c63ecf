"""`python -m psairl_jax.run --reward-from RUN_DIR`: PS-PPO on a finished run's learned g, end to end through
the command line on a tiny run, and every mismatched input refused with exit status 2 and nothing written.

The end-to-end source is conftest's `vicsek_run` (N = 5, K = 10), shared read-only with other files; the refusals
need only a run directory's layout (`layout`), so they train nothing.
"""

import json
import math
import shutil

import pytest

from psairl_jax.envs import make
from psairl_jax.run import EXIT_BAD_INPUT, main

TINY = ["--budget", "7200", "--eval-seeds", "1", "--eval-episodes", "1", "--no-progress"]  # 3 iterations at N = 3


def test_reward_from_trains_on_the_learned_g_at_another_size_and_density_and_writes_the_usual_files(
    vicsek_run, command, tmp_path, strict_json
):
    out = tmp_path / "rf"
    proc = command(
        "--scenario",
        "vicsek",
        "--reward-from",
        str(vicsek_run.out),
        "--agents",
        "3",
        "--density",
        "2",
        *TINY,
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads((out / "results.json").read_text())
    s = r["reward_from"]
    assert (r["scenario"], r["agents"], s["reward"], s["source_agents"], s["density_factor"]) == (
        "vicsek",
        3,
        "g",
        5,
        2,
    )
    # twice the density of 5 agents: 3 agents on a square of side world0 * sqrt(3 / (2 * 5))
    world0 = float(make("vicsek", n_agents=5)[1].world_size)
    assert s["world_size"] == pytest.approx(world0 * math.sqrt(0.3))
    assert r["reference"] == "expert"
    for k in ("expert", "random", "ppo_on_learned_g"):
        assert 0.0 < r[k]["mean"] <= 300.0  # a sum of 300 order parameters in [0, 1]
    lo, hi = r["random"]["mean"], r["expert"]["mean"]
    assert r["normalised"]["ppo_on_learned_g"] == pytest.approx((r["ppo_on_learned_g"]["mean"] - lo) / (hi - lo))
    c = r["exploitation"]
    assert -1.0 <= c["pearson_g_true"] <= 1.0
    assert c["learned_gap"] == pytest.approx(
        (c["g_spread"]["policy_mean"] - c["g_reference_mean"]) / c["g_spread"]["demos_std"]
    )
    assert c["warning"] == (c["exploited"] or c["not_climbed"])
    # the source run itself carries the check after PS-AIRL, against its demonstrations
    src = json.loads((vicsek_run.out / "results.json").read_text())["exploitation"]
    assert src["reference"] == "demonstrations"
    assert src["learned_gap"] == pytest.approx(src["g_spread"]["shift"])
    assert -1.0 <= src["pearson_g_true"] <= 1.0
    assert (out / "learning_curve.png").stat().st_size > 0
    summary = (out / "summary.md").read_text()
    assert "PS-PPO on learned g" in summary and "Exploitation check" in summary
    assert summary.strip() in proc.stdout
    assert strict_json(out)
    assert not (vicsek_run.out / "rf").exists()


def _refused(capsys, argv, out, *needles):
    """main(argv) exits 2 with one line naming the problem, and `out` was not created."""
    assert main([*argv, "--out", str(out), "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    for needle in needles:
        assert needle in err, err
    assert not out.exists()


@pytest.fixture
def layout(tmp_path):
    """A run directory's layout without a trained model: config.json of a Vicsek N = 5, K = 10 PS-AIRL run and
    an empty ps_airl/ckpt (what the checks read before any checkpoint is opened)."""
    from psairl_jax.config import default_airl_config

    d = tmp_path / "src"
    (d / "ps_airl" / "ckpt").mkdir(parents=True)
    cfg = default_airl_config("vicsek", 5)
    (d / "config.json").write_text(json.dumps({"job": {"seed": 0}, "ps_airl": cfg.to_dict()}))
    return d


def test_a_directory_without_a_ps_airl_model_is_refused(layout, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused(capsys, ["--scenario", "vicsek", "--reward-from", str(empty)], tmp_path / "o1", "holds no PS-AIRL model")
    config_only = tmp_path / "config_only"  # a run's config.json without its ps_airl checkpoint
    config_only.mkdir()
    shutil.copy(layout / "config.json", config_only / "config.json")
    _refused(capsys, ["--scenario", "vicsek", "--reward-from", str(config_only)], tmp_path / "o2", "no PS-AIRL model")
    _refused(capsys, ["--scenario", "vicsek", "--reward-from", str(tmp_path / "nowhere")], tmp_path / "o3", "not a dir")
    # the layout, but no checkpoint step in ps_airl/ckpt
    _refused(capsys, ["--scenario", "vicsek", "--reward-from", str(layout)], tmp_path / "o4", "no finished checkpoint")


def test_a_reward_whose_observation_layout_does_not_fit_the_new_run_is_refused(layout, tmp_path, capsys):
    src = str(layout)
    _refused(capsys, ["--scenario", "rendezvous", "--reward-from", src], tmp_path / "o1", "scenario vicsek")
    _refused(capsys, ["--scenario", "vicsek", "--reward-from", src, "--neighbours", "4"], tmp_path / "o2", "K = 10")
    _refused(capsys, ["--scenario", "tracks", "--reward-from", src], tmp_path / "o3", "tracks")


def test_flags_that_do_not_apply_to_reward_from_and_bad_densities_are_refused(layout, tmp_path, capsys):
    src = ["--scenario", "vicsek", "--reward-from", str(layout)]
    _refused(capsys, [*src, "--demos", "5"], tmp_path / "o1", "--demos", "not read by --reward-from")
    _refused(capsys, [*src, "--density", "0"], tmp_path / "o2", "--density")
    _refused(capsys, [*src, "--density", "nan"], tmp_path / "o3", "--density")
    _refused(capsys, ["--scenario", "vicsek", "--density", "2"], tmp_path / "o4", "--density applies only")
    _refused(capsys, [*src, "--agents", "1"], tmp_path / "o5", "--agents")


def test_an_output_directory_that_would_overwrite_the_source_run_is_refused(layout, capsys):
    before = sorted(str(p) for p in layout.rglob("*"))
    argv = ["--scenario", "vicsek", "--reward-from", str(layout), "--out", str(layout), "--force"]
    assert main([*argv, "--no-progress"]) == EXIT_BAD_INPUT
    assert "would overwrite the --reward-from run" in capsys.readouterr().err
    assert sorted(str(p) for p in layout.rglob("*")) == before


def test_a_resume_with_other_settings_and_a_budget_over_the_cap_are_refused(tmp_path):
    from psairl_jax.config import default_expert_config
    from psairl_jax.errors import UsageError
    from psairl_jax.reward_from import check_budget_and_resume

    cfg = default_expert_config(5, budget=2_000)  # 1 iteration of 8 x 100 x 5 = 4,000 agent-steps
    now = {"reward_from": "/src", "agents": 5, "seed": 0}
    out = tmp_path / "run"
    out.mkdir()
    check_budget_and_resume(cfg, 1, str(out), True, now)  # nothing written yet: a fresh start
    with pytest.raises(UsageError, match="1 iterations, more than 0"):
        check_budget_and_resume(cfg, 0, str(out), False, now)
    (out / "config.json").write_text(json.dumps({"reward_from": now, "ppo": cfg.to_dict()}))
    check_budget_and_resume(cfg, 1, str(out), True, now)  # the same settings resume
    with pytest.raises(UsageError, match=r"agents 5 -> 6"):
        check_budget_and_resume(cfg, 1, str(out), True, {**now, "agents": 6})
    with pytest.raises(UsageError, match="the training settings"):
        check_budget_and_resume(default_expert_config(5, budget=8_000), 2, str(out), True, now)
    check_budget_and_resume(cfg, 1, str(out), False, {**now, "agents": 6})  # no --resume: nothing compared
    (out / "config.json").write_text("{}")
    with pytest.raises(UsageError, match="not a --reward-from run's"):
        check_budget_and_resume(cfg, 1, str(out), True, now)
