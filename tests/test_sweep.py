"""Sweeps: grid parsing and validation, vmapped == single runs, sharded == unsharded, the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from psairl_jax import sweep

# A tiny PS-AIRL sweep: 2 learning rates x 2 seeds, small networks, 2 iterations of 2 x 20 steps.
TINY = [
    "--scenario",
    "vicsek",
    "--agents",
    "4",
    "--neighbours",
    "3",
    "--budget",
    "320",
    "--demos",
    "1",
    "--grid",
    "ppo.lr=1e-4,1e-2",
    "--grid",
    "n_envs=2",
    "--grid",
    "n_steps=20",
    "--grid",
    "n_epochs=1",
    "--grid",
    "n_minibatches=2",
    "--grid",
    "disc_steps=1",
    "--grid",
    "disc_batch=64",
    "--grid",
    "hidden=16",
    "--grid",
    "h_hidden=16",
    "--grid",
    "policy_freeze=0",
    "--seeds",
    "2",
    "--eval",
    "stochastic",
    "--eval-episodes",
    "2",
]
ENV = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}


def _run(args, env=None, timeout=400):
    return subprocess.run(
        [sys.executable, "-m", "psairl_jax.sweep", *args],
        capture_output=True,
        text=True,
        env=env or ENV,
        timeout=timeout,
    )


def _rows(out):
    with open(os.path.join(out, "results.jsonl")) as f:
        return [json.loads(line) for line in f]


# --------------------------------------------------------------------------- parsing (no compiling)


def test_grid_specifications_are_parsed_with_prefixes_aliases_and_widths():
    grid = sweep.parse_grid(
        [
            "ppo.lr=1e-4,3e-4",
            "airl.disc_lr=1e-3",
            "reward_scale=0.5,1",
            "hidden=32x32,64",
            "g_hidden=linear,16",
            "n_agents=5,10",
            "airl.grad_penalty=0,10",
        ]
    )
    assert grid == {
        "lr": [1e-4, 3e-4],
        "disc_lr": [1e-3],
        "reward_scale": [0.5, 1.0],
        "hidden": [(32, 32), (64,)],
        "g_hidden": [(), (16,)],
        "agents": [5, 10],
        "grad_penalty": [0.0, 10.0],
    }


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("ppo.learning_rate=1e-3", "unknown sweep field 'ppo.learning_rate'"),
        ("n_iterations=10", "cannot be traced or swept"),
        ("airl.normalize_obs=1", "cannot be traced or swept"),
        ("scenario=vicsek", "cannot be traced or swept"),
        ("ppo.lr=", "empty list"),
        ("ppo.lr=1e-4,,1e-3", "empty"),
        ("ppo.lr=1e-4,abc", "lr value 'abc' is not a number"),
        ("ppo.lr=nan", "not a finite number"),
        ("n_envs=2.5", "not a whole number"),
        ("hidden=64xq", "widths"),
        ("ppo.lr", "must look like FIELD=V1,V2"),
    ],
)
def test_bad_grid_specifications_give_one_clear_sentence(spec, message):
    with pytest.raises(sweep.SweepError, match=message.replace("(", r"\(").replace(".", r"\.")) as e:
        sweep.parse_grid([spec])
    assert "\n" not in str(e.value)


def test_a_field_given_twice_is_refused():
    with pytest.raises(sweep.SweepError, match="more than once"):
        sweep.parse_grid(["ppo.lr=1e-4", "lr=1e-3"])


def test_the_grid_expands_to_every_combination_and_random_samples_stay_in_range():
    grid = sweep.parse_grid(["lr=1e-4,3e-4,1e-3", "disc_lr=1e-5,1e-3", "n_envs=2,4", "ent_coef=0,0.01"])
    full = sweep.expand(grid)
    assert len(full) == 3 * 2 * 2 * 2 and len({json.dumps(c) for c in full}) == len(full)
    rnd = sweep.expand(grid, random_k=200, seed=1)
    lr = np.array([c["lr"] for c in rnd])
    assert len(rnd) == 200 and lr.min() >= 1e-4 and lr.max() <= 1e-3
    # log-uniform: about half the samples below the geometric mean sqrt(1e-4 * 1e-3)
    assert 0.35 < np.mean(lr < np.sqrt(1e-7)) < 0.65
    assert {c["n_envs"] for c in rnd} == {2, 4}
    assert all(0 <= c["ent_coef"] <= 0.01 for c in rnd)
    assert sweep.expand(grid, random_k=5, seed=3) == sweep.expand(grid, random_k=5, seed=3)


def test_shape_changing_fields_are_grouped_into_separate_programs():
    grid = sweep.parse_grid(["lr=1e-4,1e-3", "n_envs=2,4", "hidden=16,32"])
    configs = sweep.expand(grid)
    groups = sweep.group_configs(configs, lambda c: sweep.train_config("vicsek", "airl", 4, 3, 1000, c))
    assert len(groups) == 4 and sorted(len(ix) for _, ix in groups) == [2, 2, 2, 2]
    for g, ix in groups:
        assert len({(configs[i]["n_envs"], configs[i]["hidden"]) for i in ix}) == 1
        assert g.n_iterations * g.agent_steps_per_iteration >= 1000  # same budget in agent-steps


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--grid", "ppo.bogus=1"], "unknown sweep field"),
        (["--grid", "ppo.lr=2"], "hyperparameter lr must be < 1"),
        (["--grid", "n_minibatches=7"], "does not split into 7 minibatches"),
        (["--seeds", "two"], "--seeds must be a whole number"),
        (["--seeds", "0"], "--seeds must be at least 1"),
        (["--algo", "ppo", "--grid", "airl.disc_lr=1e-3"], "only affect PS-AIRL"),
        (["--random", "0"], "--random must be at least 1"),
        (["--demos-file", "/nonexistent/demos.npz"], "does not exist"),
    ],
)
def test_bad_command_lines_exit_2_with_one_line(extra, message, tmp_path, capsys):
    base = ["--scenario", "vicsek", "--grid", "reward_scale=0.5,1", "--out", str(tmp_path / "o")]
    assert sweep.main(base + extra) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.startswith("error: ") and len(err.splitlines()) == 1
    assert not os.path.exists(tmp_path / "o")


def test_an_existing_output_directory_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert sweep.main(["--scenario", "vicsek", "--grid", "lr=1e-3", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and (out / "keep.txt").exists()


def test_chunking_pads_to_a_multiple_of_the_device_count():
    assert sweep.chunking(5, 100, 2) == (6, 1)
    assert sweep.chunking(5, 1, 2) == (2, 3)
    assert sweep.chunking(17, 8, 1) == (6, 3)  # three chunks of 6 rather than 8 + 8 + 1


# --------------------------------------------------------------------------- training (compiles)


@pytest.fixture(scope="module")
def unsharded(tmp_path_factory):
    """The TINY sweep vmapped in-process on one device, chunks of 2 forced by the memory budget."""
    import jax

    from psairl_jax.engine.program import Trainer

    out = str(tmp_path_factory.mktemp("sweep") / "unsharded")
    plan = sweep.plan_from_args(sweep.build_parser().parse_args([*TINY, "--out", out]))
    assert len(plan.groups) == 1
    gcfg, idx = plan.groups[0]
    trainer = Trainer(gcfg)
    _, expert = sweep.references_and_expert(plan, gcfg, lambda m: None)
    cfgs = [plan.cfgs[i] for i in idx for _ in plan.seeds]
    hp = sweep.stack_hparams(cfgs)
    keys = np.concatenate([sweep.run_keys(plan.seeds)] * len(idx))
    per_run = sweep.estimate_run_bytes(gcfg, trainer.env.obs_size, 2)
    res, info = sweep.train_group(
        trainer,
        hp,
        keys,
        expert,
        eval_modes=plan.eval_modes,
        eval_episodes=2,
        devices=jax.devices()[:1],
        max_memory_bytes=int(2.5 * per_run),
        strategy="vmap",
    )
    return {"plan": plan, "trainer": trainer, "expert": expert, "hp": hp, "keys": keys, "res": res, "info": info}


def test_the_memory_guard_splits_the_batch_into_chunks(unsharded):
    assert unsharded["info"]["chunk_size"] == 2 and unsharded["info"]["chunks"] == 2
    assert unsharded["res"]["score_stochastic"].shape == (4,)
    assert np.all(unsharded["res"]["finite"])


def test_the_vmapped_result_for_a_configuration_equals_a_single_run(unsharded):
    """The CPU strategy (`strategy="sequential"`: each run alone by the one host loop, its key split as
    `Pieces.start` splits it) is the single-run reference the vmapped batch must match."""
    import jax

    u = unsharded
    single, info = sweep.train_group(
        u["trainer"],
        u["hp"],
        u["keys"],
        u["expert"],
        eval_modes=u["plan"].eval_modes,
        eval_episodes=2,
        devices=jax.devices()[:1],
        strategy="sequential",
        workers=0,
    )
    assert info["strategy"] == "sequential" and info["chunks"] == 4
    assert float(u["hp"]["lr"][3]) == pytest.approx(1e-2)  # run 3: configuration 1 (lr = 1e-2), second seed
    for k in ("policy_norm", "policy_loss", "curve"):  # the trained parameters agree to float precision
        np.testing.assert_allclose(single[k], u["res"][k], rtol=1e-4, atol=1e-5, err_msg=k)
    # a warm-started policy aligns the swarm, and two stochastic 300-step episodes amplify the vmapped
    # training's last-bit differences (measured here up to 6.6 %; benchmarks/sweep_speedup.py: up to half
    # a seed standard deviation) - the same bound as the sharded sweep's below
    np.testing.assert_allclose(single["score_stochastic"], u["res"]["score_stochastic"], rtol=0.2)
    assert not np.allclose(u["res"]["policy_norm"][1], u["res"]["policy_norm"][3])  # lr changes the outcome


def test_the_command_shards_over_two_devices_and_matches_the_unsharded_sweep(unsharded, tmp_path):
    out = str(tmp_path / "sharded")
    env = dict(ENV, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    proc = _run([*TINY, "--out", out, "--max-memory-gb", "0.001"], env=env)
    assert proc.returncode == 0, proc.stderr
    assert "on 2 cpu device(s)" in proc.stderr and "chunk" in proc.stderr
    for name in ("results.jsonl", "leaderboard.md", "best_config.json", "sweep.json", "sweep.png"):
        assert os.path.isfile(os.path.join(out, name)), name
    rows = _rows(out)
    assert [(r["config_id"], r["seed"]) for r in rows] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all(len(r["curve"]) == 2 and r["normalised"] is not None for r in rows)
    np.testing.assert_allclose([r["policy_norm"] for r in rows], unsharded["res"]["policy_norm"], rtol=1e-4)
    # the trained parameters agree (above); a warm-started policy aligns the swarm, and two stochastic
    # 300-step episodes amplify the batched training's last-bit differences to about the seed spread
    np.testing.assert_allclose([r["score"] for r in rows], unsharded["res"]["score_stochastic"], rtol=0.2)
    board = open(os.path.join(out, "leaderboard.md")).read()
    assert "± " in board and "lr=0.0001" in board and "lr=0.01" in board
    best = json.load(open(os.path.join(out, "best_config.json")))
    assert set(best) == {"job", "ps_airl"} and best["job"]["scenario"] == "vicsek" and best["job"]["agents"] == 4
    assert best["ps_airl"]["lr"] in (pytest.approx(1e-4), pytest.approx(1e-2)) and best["ps_airl"]["n_envs"] == 2
    meta = json.load(open(os.path.join(out, "sweep.json")))
    assert meta["groups"][0]["devices"] == 2 and meta["groups"][0]["chunks"] >= 2
    # the best config is accepted by the main command's config loader
    from psairl_jax.pipeline import airl_config
    from psairl_jax.run import build_parser, job_from_args

    job, _ = job_from_args(
        build_parser().parse_args(["--scenario", "vicsek", "--config", os.path.join(out, "best_config.json")])
    )
    assert airl_config(job).hparams.lr == pytest.approx(best["ps_airl"]["lr"]) and airl_config(job).n_envs == 2


def test_bad_input_to_the_command_exits_2_with_one_line_on_stderr(tmp_path):
    proc = _run(["--scenario", "vicsek", "--grid", "ppo.lr=1e-4,oops", "--out", str(tmp_path / "o")], timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["error: lr value 'oops' is not a number"]
