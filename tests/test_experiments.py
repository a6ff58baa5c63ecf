"""Reduced runs of the experiment scripts (in-process `main(argv)`) and what they write."""

import importlib
import json
import math
import os
import sys

import numpy as np
import pytest

from psairl_jax.train import Expert, Trainer

EXPERIMENTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "experiments")
sys.path[:0] = [EXPERIMENTS, os.path.join(EXPERIMENTS, "screens")]

PNG = b"\x89PNG"
CELL_KEYS = {"scenario", "agents", "demos", "algo", "mean", "std", "normalised", "seeds"}


def script(name):
    return importlib.import_module(name)


def is_png(path) -> bool:
    with open(path, "rb") as f:
        return f.read(4) == PNG


def test_the_paper_grid_writes_cells_tables_and_figures_and_resumes(tmp_path):
    pt = script("paper_tables")
    out = tmp_path / "grid"
    argv = ["--out", str(out), "--quick", "--scenarios", "vicsek", "--demos", "2,3"]
    assert pt.main(argv) == 0
    cells = json.loads((out / "cells.json").read_text())
    assert {(c["algo"], c["demos"]) for c in cells} == {
        ("expert", None),
        ("random", None),
        ("ps-airl", 2),
        ("ps-airl", 3),
        ("bc", 2),
        ("bc", 3),
    }
    for c in cells:
        assert CELL_KEYS <= set(c), c
        assert c["scenario"] == "vicsek" and c["agents"] == 5 and c["seeds"] == 2
        assert math.isfinite(c["mean"]) and math.isfinite(c["std"]) and c["std"] >= 0
        assert 0.0 <= c["mean"] <= 300.0  # a sum of 300 order parameters in [0, 1]
        assert math.isfinite(c["normalised"])
    by = {c["algo"]: c for c in cells if c["demos"] in (None, 3)}
    assert by["expert"]["normalised"] == 1.0 and by["random"]["normalised"] == 0.0
    assert by["expert"]["mean"] > by["random"]["mean"] + 100  # the rule expert aligns the swarm
    tables = (out / "tables.md").read_text()
    assert "Table II" in tables and "| 5 | PS-AIRL |" in tables and "| 5 | Expert |" in tables
    for name in ("fig4_vicsek_vs_demos.png", "fig5_vicsek_reward_map_g.png", "fig5_vicsek_reward_map_f.png"):
        assert is_png(out / name), name
    # a second run with the same directory and settings finds every cell finished
    before = (out / "cells.json").read_bytes()
    assert pt.main(argv) == 0
    assert (out / "cells.json").read_bytes() == before


def test_bad_flags_exit_with_status_2_and_write_nothing(tmp_path, capsys):
    pt = script("paper_tables")
    assert pt.main(["--out", str(tmp_path / "x"), "--agents", "1"]) == 2
    assert pt.main(["--out", str(tmp_path / "x"), "--scenarios", "flocking"]) == 2
    assert pt.main(["--out", str(tmp_path / "x"), "--set", "no_such_field=1"]) == 2
    assert pt.main(["--out", str(tmp_path / "x"), "--set", "policy_warmup"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "no_such_field" in err and "FIELD=VALUE" in err
    assert not (tmp_path / "x").exists()
    # a good --set reaches the settings (and so the cells' keys and the PS-AIRL config)
    assert pt.parse(["--out", "d", "--set", "policy_warmup=20"]).overrides == {"policy_warmup": 20}
    assert pt.parse(["--out", "d"]).overrides == {}


def test_the_prefix_trainer_never_samples_expert_rows_beyond_its_count():

    import common
    import jax
    import jax.numpy as jnp

    cfg = common.airl_config("vicsek", 3, budget=48, profile="pipeline")
    cfg = cfg.with_fields(
        n_envs=2, n_steps=8, n_iterations=2, disc_steps=2, disc_batch=64, hidden=(8,), g_hidden=(8,), h_hidden=(8,)
    )
    trainer = Trainer(cfg)
    d = trainer.env.obs_size
    rows, valid = 200, 50
    bad = jnp.arange(rows)[:, None] >= valid  # rows past the count are NaN: sampling one poisons the run
    obs = jnp.where(bad, jnp.nan, jnp.zeros((rows, d)))
    expert = Expert(obs, jnp.where(bad, jnp.nan, 0.0) * jnp.ones((rows, 2)), obs, jnp.asarray(rows, jnp.int32))
    keys = jnp.stack([jax.random.key(0), jax.random.key(1)])
    _, metrics, _ = common.train_many(
        trainer, keys, expert, np.array([valid, rows]), log=lambda m: None, check_finite=False
    )
    assert np.all(metrics["finite"][0])  # drew only from the first 50 rows
    assert not np.all(metrics["finite"][1])  # drew from all 200


def test_rank_correlations_match_scipy():
    stats = pytest.importorskip("scipy.stats")
    rr = script("reward_recovery")
    rng = np.random.default_rng(0)
    a = rng.normal(size=200)
    b = np.round(a + rng.normal(size=200), 1)  # ties
    assert rr.pearson(a, b) == pytest.approx(stats.pearsonr(a, b)[0], abs=1e-10)
    assert rr.spearman(a, b) == pytest.approx(stats.spearmanr(a, b)[0], abs=1e-10)
    np.testing.assert_allclose(rr.rankdata(b), stats.rankdata(b))


def test_reward_recovery_retrains_on_the_learned_reward_and_scores_agreement(tmp_path):
    rr = script("reward_recovery")
    out = tmp_path / "rr"
    assert rr.main(["--out", str(out), "--quick", "--scenarios", "rendezvous"]) == 0
    (res,) = json.loads((out / "reward_recovery.json").read_text())
    assert res["scenario"] == "rendezvous"
    for kind in ("g", "f"):
        r = res["retrain"][kind]
        assert r["mean"] < 0 and math.isfinite(r["normalised"])
    for group in ("expert", "random", "mixed", "pooled"):
        for kind in ("g", "f"):
            for level in ("agent_step", "swarm_step", "return"):
                for m in ("pearson", "spearman"):
                    v = res["correlations"][0][group][kind][level][m]
                    assert -1.0 - 1e-9 <= v <= 1.0 + 1e-9, (group, kind, level, m)
    e = res["epic"]
    for k in ("true_vs_g", "true_vs_f"):
        assert 0.0 <= e[k][0]["epic"] <= 1.0
    # potential shaping cancels exactly in the sample-based canonicalisation
    assert e["g_vs_f"][0]["epic"] < 1e-3
    assert "EPIC" in (out / "reward_recovery.md").read_text()


def test_transfer_scores_the_learned_policy_at_other_swarm_sizes(tmp_path):
    tr = script("transfer")
    out = tmp_path / "tr"
    assert tr.main(["--out", str(out), "--quick", "--scenarios", "vicsek"]) == 0
    (res,) = json.loads((out / "transfer.json").read_text())
    assert [row["agents"] for row in res["rows"]] == [5, 8]
    for row in res["rows"]:
        assert 0.0 <= row["ps_airl"]["mean"] <= 300.0 and math.isfinite(row["ps_airl"]["normalised"])
        assert 0.0 <= row["greedy_turn_error_rad"] <= math.pi
    assert "| 8 |" in (out / "transfer.md").read_text()


def test_reward_transfer_writes_one_row_per_size_and_density_and_renders_them_all(tmp_path):
    rt = script("reward_transfer")
    out = tmp_path / "rt"
    assert rt.main(["--out", str(out), "--quick"]) == 0
    res = json.loads((out / "reward_transfer.json").read_text())
    (row,) = res["rows"]
    assert row["agents"] == 6 and row["density_factor"] == 1
    assert row["world_size"] == pytest.approx(math.sqrt(6 / 4))  # the training density of N0 = 4 on 1 x 1
    for k in ("expert", "random", "ps_airl_transferred", "bc_transferred", "ppo_on_learned_g"):
        assert 0.0 <= row[k]["mean"] <= 300.0
    assert (out / "rows" / "N6_k1.json").exists()
    assert "| 6 | 1 |" in (out / "reward_transfer.md").read_text()


def test_reward_transfer_on_rendezvous_scores_the_learned_reward_against_ppo_on_the_true_one(tmp_path):
    rt = script("reward_transfer")
    out = tmp_path / "rt"
    assert rt.main(["--out", str(out), "--quick", "--scenario", "rendezvous", "--first-seed", "3"]) == 0
    (row,) = json.loads((out / "reward_transfer.json").read_text())["rows"]
    assert (row["scenario"], row["reference"], row["seeds"]) == ("rendezvous", "scripted", [3])
    lo, true, learned = row["random"]["mean"], row["ppo_on_true_reward"]["mean"], row["ppo_on_learned_g"]["mean"]
    assert row["of_true_reward_expert"]["mean"] == pytest.approx((learned - lo) / (true - lo))
    assert row["of_true_reward_expert"]["seeds"] == [pytest.approx(row["of_true_reward_expert"]["mean"])]  # 1 seed
    for k in ("expert", "random", "ps_airl_transferred", "bc_transferred", "ppo_on_learned_g", "ppo_on_true_reward"):
        assert row[k]["mean"] < 0.0  # rendezvous returns are costs
    # seed 3's models are cached apart from seed 0's
    assert any("_seeds3to3_" in p.name for p in (out / "cache").iterdir())
    text = (out / "reward_transfer.md").read_text()
    assert "(Rendezvous)" in text and "Against the expert at each N" in text


def test_a_large_swarm_uses_the_grid_search_and_reports_its_wall_time(tmp_path):
    ls = script("large_swarm")
    out = tmp_path / "ls"
    assert ls.main(["--out", str(out), "--quick"]) == 0
    res = json.loads((out / "large_swarm.json").read_text())
    assert res["agents"] == 300 and res["neighbour_method"] == "grid"
    assert res["world_size"] == pytest.approx(math.sqrt(30.0))
    for k in ("expert", "ps_airl", "random"):
        assert 0.0 <= res["scores"][k]["mean"] <= 300.0
    assert math.isfinite(res["normalised"]) and res["total"]["wall_s"] > 0
    assert "N = 300" in (out / "large_swarm.md").read_text()


def test_the_learned_reward_trainer_trains_on_the_learned_reward_not_the_true_one():
    # the iteration's `true_reward` metric is the mean reward PPO was given: 0 when the learned
    # reward is scaled by 0, linear in the scale, and never the environment's own (negative) reward

    import common
    import jax

    from psairl_jax.train import TrainConfig

    cfg = TrainConfig.from_flat(
        scenario="rendezvous",
        n_agents=3,
        n_neighbours=2,
        n_envs=2,
        n_steps=8,
        n_iterations=1,
        n_epochs=1,
        n_minibatches=1,
        hidden=(8,),
    )
    airl = Trainer(cfg.with_fields(algo="airl", g_hidden=(8,), h_hidden=(8,)))
    disc = airl.init(jax.random.key(1)).disc_params
    trainer = common.learned_reward_trainer(cfg, airl)
    base = trainer.init(jax.random.key(0))
    step = jax.jit(trainer.iteration)

    def mean_reward(scale, shaping):
        return float(
            step(base.replace(disc_params=common.reward_params(disc, scale, shaping)), cfg.hparams)[1]["true_reward"]
        )

    true = float(jax.jit(Trainer(cfg).iteration)(base, cfg.hparams)[1]["true_reward"])
    assert true < -0.05  # rendezvous: minus the mean pair distance
    assert mean_reward(0.0, 1.0) == 0.0
    g1, g2 = mean_reward(1.0, 0.0), mean_reward(2.0, 0.0)
    assert g2 == pytest.approx(2 * g1, rel=1e-5) and abs(g1 - true) > 1e-3
    assert mean_reward(1.0, 1.0) != pytest.approx(g1, abs=1e-7)  # f adds the shaping term


def test_grid_run_metrics_retrains_one_grid_run_and_writes_its_diagnostics(tmp_path, capsys):
    grm = script("grid_run_metrics")
    out = tmp_path / "run.json"
    tiny = [
        "n_iterations=2",
        "n_envs=1",
        "n_steps=8",
        "disc_batch=64",
        "disc_steps=1",
        "bc_warm_start=2",
        "policy_freeze=1",
        "policy_warmup=0",
        "hidden=[8]",
        "g_hidden=[8]",
        "h_hidden=[8]",
    ]  # N = 3 ships a ramp
    assert (
        grm.main(
            ["--agents", "3", "--demos", "1", "--seed", "0", "--out", str(out)]
            + [x for t in tiny for x in ("--set", t)]
        )
        == 0
    )
    r = json.loads(out.read_text())
    assert r["agents"] == 3 and r["demos"] == 1 and r["policy_freeze"] == 1
    assert [row["iteration"] for row in r["iterations"]] == [1, 2]
    # frozen for the first iteration, then the policy moves (policy_warmup 0: at full step at once)
    assert [row["policy_updates"] for row in r["iterations"]] == [0.0, 1.0]
    assert r["iterations"][0]["approx_kl"] == 0.0
    refs = r["references"]
    assert refs["expert"] > refs["random"] + 50  # the rule expert aligns the swarm, random does not
    assert r["normalised"] == (r["score"] - refs["random"]) / (refs["expert"] - refs["random"])
    assert grm.main(["--seed", "5", "--out", str(tmp_path / "x.json")]) == 2
    assert "--seed must be below 5" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_an_option_added_later_keeps_the_digest_of_finished_cells_at_its_old_behaviour():

    common = script("common")
    cfg = common.airl_config("vicsek", 10, None, "pipeline")
    # the key the shipped N = 10 cells of experiments/results/paper_tables were stored under, before
    # `adam_through_freeze` existed: at False the field is the old behaviour and leaves the digest alone
    assert common.config_digest(cfg) == "b54eb1a1"
    on = common.config_digest(cfg.with_fields(adam_through_freeze=True))
    assert on != "b54eb1a1"
    assert common.config_digest(cfg.with_fields(policy_warmup=20)) not in ("b54eb1a1", on)


def test_a_group_run_that_replaces_only_some_cells_keeps_the_earlier_runs_timing():
    pt = script("paper_tables")
    timings = {"rendezvous_N5": {"total": {"wall_s": 300.0}, "demos_run": [100]}}
    pt.keep_group_timing(timings, "rendezvous_N5", {"total": {"wall_s": 900.0}}, [50, 80, 150])
    assert timings["rendezvous_N5"]["demos_run"] == [50, 80, 150]
    assert timings["earlier"]["rendezvous_N5"] == [{"total": {"wall_s": 300.0}, "demos_run": [100]}]
    # a run that recomputes every M of the earlier one replaces it: its cells are all gone
    pt.keep_group_timing(timings, "rendezvous_N5", {"total": {"wall_s": 800.0}}, [50, 80, 150])
    assert len(timings["earlier"]["rendezvous_N5"]) == 1


def test_the_arena_reproduces_a_recording_step_by_step_and_observes_it_as_the_demonstrations_do(tmp_path):
    from psairl_jax.tracks.synthetic import synthetic_school

    tc = script("tracks_consistency")
    data = tmp_path / "school.npy"
    np.save(data, synthetic_school(n_animals=6, n_frames=200, fps=30.0, seed=2), allow_pickle=True)
    out = tmp_path / "c.json"
    assert tc.main(["--data", str(data), "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["individuals"] == 6 and row["transitions"] > 300  # 6 x 70 % of 100 frames
    # the recorded action from frame t gives frame t + 1 (unicycle, one sub-step), but where the box clips it
    assert row["position_error"]["median"] < 1e-4
    assert row["position_error"]["share_above_0.01"] <= row["action_box_clipped_share"] + 0.005
    assert 0.0 < row["action_box_clipped_share"] < 0.05  # the 99th percentiles of v and |omega|
    nxt = row["next_observation"]  # the arena's state after the step, observed as the demonstrations observe t + 1
    assert nxt["own_speed_turn_p90_abs_difference"] == 0.0 and nxt["walls_median_abs_difference"] < 1e-5
    assert nxt["neighbour_median_abs_difference"] < 1e-5
