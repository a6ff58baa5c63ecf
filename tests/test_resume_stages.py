"""--resume from every stage of the main command, after an abrupt end and after a failure.

Each killed run is the command itself in a child process in which one pipeline function, once
reached, ends the process with os._exit: no cleanup, no finally blocks, no flushing, as with
kill -9, but at a chosen point of a chosen stage instead of wherever a timer lands. The run is
then resumed with the command's main() (in-process: a fresh interpreter adds nothing to what a
resume reads, which is the run directory) and must give the uninterrupted run's results.json (timings
aside), final PS-AIRL parameters and metrics. The uninterrupted run is conftest's `vicsek_run` (shared
with test_cli.py and test_reliability.py); the children and the resumes share the session's
persistent XLA compilation cache (conftest's `xla_cache`). The expert-stage test runs its uninterrupted
run and its resume in children too (it says why).
"""

import json
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax import compile_cache
from psairl_jax.checkpoint import Checkpointer
from psairl_jax.loop import load_policy
from psairl_jax.run import main


@pytest.fixture(autouse=True)
def own_compile_cache(tmp_path, monkeypatch, cli_env, xla_cache):
    """Each test compiles into a cache of its own, shared by its uninterrupted, killed and resumed runs
    (children and in-process): the session's holds executables other files' processes compiled, and
    with them one resumed expert once scored off its uninterrupted run in the last bits (CI, 2026-12-22)."""
    cache = str(tmp_path / "xla_cache")
    monkeypatch.setitem(cli_env, "PSAIRL_XLA_CACHE", cache)
    monkeypatch.setitem(cli_env, "JAX_COMPILATION_CACHE_DIR", cache)
    monkeypatch.setenv("PSAIRL_XLA_CACHE", cache)
    compile_cache.enable(cache)
    yield
    compile_cache.enable(str(xla_cache))  # the session's again, for the files that follow


# conftest's VICSEK_RUN (the `vicsek_run` fixture): PS-AIRL and BC, four iterations, one chunk and checkpoint each
# --algos bc: the expert stage without a PS-AIRL training after it
RENDEZVOUS = [
    "--scenario",
    "rendezvous",
    "--agents",
    "3",
    "--neighbours",
    "2",
    "--expert-budget",
    "4800",
    "--demos",
    "2",
    "--algos",
    "bc",
    "--eval-seeds",
    "1",
    "--eval-episodes",
    "2",
    "--no-progress",
]
VOLATILE = ("timings_s", "ps_airl_agent_steps_per_s")
KILLED = 137  # what a shell reports for kill -9

# The child: patch one function so that reaching a point of a stage ends the process, then run the command.
HARNESS = r"""
import os, sys
from psairl_jax import checkpoint, demos, pipeline, plots, run

stage, argv = sys.argv[1], sys.argv[2:]
calls = {}

def end_at(owner, name, when=lambda *a, **k: True, before=False, fail=None):
    original = getattr(owner, name)
    def wrapper(*a, **k):
        calls[name] = calls.get(name, 0) + 1
        hit = when(*a, **k)
        if hit and fail is not None:
            raise fail
        if hit and before:
            os._exit(137)
        out = original(*a, **k)
        if hit:
            os._exit(137)
        return out
    setattr(owner, name, wrapper)

ckpt = lambda part, step: (lambda self, s, *a, **k: self.directory.endswith(part + "/ckpt") and s == step)
if stage == "expert":  # during expert training (--expert-dir .../expert, built in .expert.partial), after checkpoint 1
    end_at(checkpoint.Checkpointer, "save", ckpt(".expert.partial", 1))
elif stage == "demonstrations":  # demos.npz written, PS-AIRL not started
    end_at(demos, "save_demos")
elif stage == "ps-airl":  # during PS-AIRL training, after its second checkpoint
    end_at(checkpoint.Checkpointer, "save", ckpt("ps_airl", 2))
elif stage == "evaluation":  # PS-AIRL trained, its evaluation under way (random, expert, then PS-AIRL)
    end_at(pipeline, "evaluate", lambda *a, **k: calls["evaluate"] == 3, before=True)
elif stage == "figures":  # reward_map_g.png written, reward_map_f.png not
    end_at(plots, "plot_reward_map", lambda *a, **k: calls["plot_reward_map"] == 1)
elif stage == "bc":  # BC trained and checkpointed, not yet evaluated
    end_at(pipeline, "train_bc_policy")
elif stage == "results":  # the learning curve drawn, summary.md and results.json not written
    end_at(pipeline, "_learning_curve")
elif stage == "disk-full":  # the third PS-AIRL checkpoint cannot be written
    end_at(checkpoint.Checkpointer, "save", ckpt("ps_airl", 3), fail=OSError(28, "No space left on device"))
else:
    raise SystemExit(f"unknown stage {stage}")
sys.exit(run.main(argv))
"""


def end_at(env, stage, *args):
    return subprocess.run(
        [sys.executable, "-c", HARNESS, stage, *args], capture_output=True, text=True, env=env, timeout=600
    )


def resume(*args):
    """`python -m psairl_jax.run ARGS --resume`, in-process; its exit status."""
    return main([*args, "--resume"])


@pytest.fixture(scope="module")
def reference(vicsek_run):
    return vicsek_run.out


@pytest.fixture(scope="module")
def run_args(vicsek_run):
    return vicsek_run.args


def results(out):
    r = json.loads((out / "results.json").read_text())
    return {k: v for k, v in r.items() if k not in VOLATILE}


def final_state(out):
    """The PS-AIRL runner state of the latest checkpoint, as {path: bytes}."""
    _, _, runner = load_policy(str(out / "ps_airl" / "ckpt"))
    raw = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    leaves = jax.tree_util.tree_leaves_with_path(runner)
    return {jax.tree_util.keystr(p): np.asarray(raw(x)).tobytes() for p, x in leaves}


def assert_same_run(out, ref):
    assert results(out) == results(ref)
    assert final_state(out) == final_state(ref)
    assert (out / "ps_airl" / "metrics.jsonl").read_text() == (ref / "ps_airl" / "metrics.jsonl").read_text()
    for name in ("summary.md", "learning_curve.png", "reward_map_g.png", "reward_map_f.png"):
        assert (out / name).stat().st_size > 0, name


# what each stage has left behind when it ends (present, absent)
LEFT = {
    "demonstrations": (["demos.npz"], ["ps_airl"]),
    "ps-airl": (["ps_airl/ckpt/2"], ["ps_airl/ckpt/4", "bc"]),
    "evaluation": (["ps_airl/ckpt/4"], ["reward_map_g.png"]),
    "figures": (["reward_map_g.png"], ["reward_map_f.png", "bc"]),
    "bc": (["bc/ckpt/0"], ["learning_curve.png"]),
    "results": (["learning_curve.png"], ["summary.md"]),
}


@pytest.mark.parametrize("stage", list(LEFT))
def test_a_run_ended_abruptly_in_any_stage_resumes_to_the_same_results(
    stage, reference, run_args, cli_env, tmp_path, strict_json
):
    out = tmp_path / "run"
    proc = end_at(cli_env, stage, *run_args, "--out", str(out))
    assert proc.returncode == KILLED, proc.stderr[-3000:]
    present, absent = LEFT[stage]
    for name in present:
        assert (out / name).exists(), name
    for name in absent + ["results.json"]:
        assert not (out / name).exists(), name
    assert resume(*run_args, "--out", str(out)) == 0
    assert_same_run(out, reference)
    assert {"results.json", "config.json", "ps_airl/metrics.jsonl"} <= set(strict_json(out))


def test_a_failure_mid_run_exits_1_with_a_log_and_resumes_to_the_same_results(
    reference, run_args, cli_env, tmp_path, strict_json
):
    out = tmp_path / "run"
    proc = end_at(cli_env, "disk-full", *run_args, "--out", str(out))
    assert proc.returncode == 1, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    log = out / "error.log"
    assert len(lines) == 1 and proc.stdout == "", proc.stderr[-3000:]
    assert re.fullmatch(
        rf"error: the run failed: the disk is full \(OSError: \[Errno 28\] No space left on device\); the "
        rf"traceback is in {re.escape(str(log))}; its checkpoints are kept, so --resume continues it once "
        r"space is freed",
        lines[0],
    ), lines[0]
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "OSError: [Errno 28]" in text
    with Checkpointer(out / "ps_airl" / "ckpt") as ck:
        assert ck.latest_step() == 2
    assert resume(*run_args, "--out", str(out)) == 0
    assert_same_run(out, reference)
    strict_json(out)


def test_resume_on_a_finished_run_only_reports(reference, run_args, capsys):
    # in-process: the command's main() reads results.json and prints; nothing is trained or compiled
    before = {p: p.read_bytes() for p in reference.rglob("*") if p.is_file()}
    assert main([*run_args, "--resume", "--out", str(reference)]) == 0
    summary = (reference / "summary.md").read_text().rstrip("\n")
    where = f"results in {reference / 'results.json'} (all files in {reference})"
    assert capsys.readouterr().out == f"{summary}\n\n{where}\n"
    assert main([*run_args, "--resume", "--json", "--out", str(reference)]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads((reference / "results.json").read_text())
    assert {p: p.read_bytes() for p in reference.rglob("*") if p.is_file()} == before


def command_child(env, *args):
    """`python -m psairl_jax.run ARGS` in a child process; the CompletedProcess."""
    return subprocess.run(
        [sys.executable, "-m", "psairl_jax.run", *args], capture_output=True, text=True, env=env, timeout=600
    )


@pytest.mark.slow
def test_a_run_ended_during_expert_training_resumes_to_the_same_results(cli_env, tmp_path, strict_json):
    # Every run here is a fresh child process, the uninterrupted one and the resume included: run
    # in-process, after other files' tests in the same pytest worker, the uninterrupted expert once
    # scored off the resumed one in the 7th digit (CI, 2026-12-22, twice), while the file alone passed.
    runs = {}
    for name in ("reference", "killed"):
        out = tmp_path / name / "run"
        args = [*RENDEZVOUS, "--out", str(out), "--expert-dir", str(tmp_path / name / "expert")]
        if name == "killed":
            proc = end_at(cli_env, "expert", *args)
            assert proc.returncode == KILLED, proc.stderr[-3000:]
            assert not (tmp_path / name / "expert").exists()  # not published while it is being built
            with Checkpointer(tmp_path / name / ".expert.partial" / "ckpt") as ck:
                assert ck.latest_step() == 1
            proc = command_child(cli_env, *args, "--resume")
        else:
            proc = command_child(cli_env, *args)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[name] = out
    # To float32 precision, not bit for bit: in CI's slow tier (2026-12-22, three runs) the resumed expert
    # scored off the uninterrupted one in the 7th digit, in-process or in fresh children alike, while the
    # test alone and its file alone match bit for bit; the cause is not found. A resume that lost or
    # repeated an iteration moves these scores in the 2nd-3rd digit, far outside this tolerance.
    assert_close(results(runs["killed"]), results(runs["reference"]))
    metrics = [
        [json.loads(line) for line in (tmp_path / name / "expert" / "metrics.jsonl").read_text().splitlines()]
        for name in ("killed", "reference")
    ]
    assert_close(*metrics)
    strict_json(tmp_path / "killed")


def assert_close(a, b, rel: float = 1e-5, where: str = ""):
    """a and b have the same structure, keys and non-float values, and their floats agree to `rel`."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_close(a[k], b[k], rel, f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_close(x, y, rel, f"{where}[{i}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert b == pytest.approx(a, rel=rel, abs=1e-9), where
    else:
        assert a == b, where
