"""SIGTERM (what `timeout` and cluster schedulers send) stops a run as Ctrl-C does, in every stage.

Each terminated run is the command in a child process that sends itself SIGTERM at a chosen point
of a chosen stage (the expert, the demonstrations, BC), or gets it from outside once PS-AIRL has
written its first checkpoint; it must print one line, exit with 143 and keep its checkpoints, and
`--resume` (the command's main() in-process) must give the uninterrupted run's results. The
uninterrupted Vicsek run is conftest's `vicsek_run`.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from psairl_jax.checkpoint import Checkpointer
from psairl_jax.errors import EXIT_TERMINATED
from psairl_jax.run import main

VOLATILE = ("timings_s", "ps_airl_agent_steps_per_s")
LINE = "terminated (SIGTERM); continue with --resume"

# The child: the named function sends SIGTERM to its own process at the chosen point, then the command runs.
HARNESS = r"""
import os, signal, sys
from psairl_jax import bc, checkpoint, demos, pipeline, run

stage, argv = sys.argv[1], sys.argv[2:]

def term_at(owner, name, when=lambda *a, **k: True, before=False):
    original = getattr(owner, name)
    def wrapper(*a, **k):
        hit = when(*a, **k)
        if hit and before:
            os.kill(os.getpid(), signal.SIGTERM)
        out = original(*a, **k)
        if hit:
            os.kill(os.getpid(), signal.SIGTERM)
        return out
    setattr(owner, name, wrapper)

if stage == "expert":  # after the expert's first checkpoint, built in its hidden sibling directory
    term_at(checkpoint.Checkpointer, "save", lambda self, s, *a, **k: self.directory.endswith(".partial/ckpt"))
elif stage == "demonstrations":  # while the episodes are collected, before demos.npz is written
    term_at(pipeline, "collect_demos", before=True)
elif stage == "bc":  # during behavioural cloning, before its checkpoint
    term_at(bc, "train_bc")
else:
    raise SystemExit(f"unknown stage {stage}")
sys.exit(run.main(argv))
"""


def term_at(env, stage, *args):
    return subprocess.run(
        [sys.executable, "-c", HARNESS, stage, *args], capture_output=True, text=True, env=env, timeout=600
    )


def results(out):
    r = json.loads((out / "results.json").read_text())
    return {k: v for k, v in r.items() if k not in VOLATILE}


def assert_terminated(proc, out):
    assert proc.returncode == EXIT_TERMINATED, proc.stderr[-3000:]
    assert proc.stderr == LINE + "\n" and proc.stdout == ""
    assert not (out / "results.json").exists()


# what each stage has left behind when SIGTERM ends it (present, absent)
LEFT = {"demonstrations": (["config.json"], ["demos.npz"]), "bc": (["ps_airl/ckpt/4"], ["bc"])}


@pytest.mark.parametrize("stage", list(LEFT))
def test_sigterm_in_a_stage_prints_one_line_exits_143_and_resume_gives_the_same_results(
    stage, vicsek_run, cli_env, tmp_path
):
    out = tmp_path / "run"
    proc = term_at(cli_env, stage, *vicsek_run.args, "--out", str(out))
    assert_terminated(proc, out)
    present, absent = LEFT[stage]
    assert all((out / p).exists() for p in present) and not any((out / p).exists() for p in absent)
    assert main([*vicsek_run.args, "--out", str(out), "--resume"]) == 0
    assert results(out) == results(vicsek_run.out)
    assert (out / "ps_airl" / "metrics.jsonl").read_text() == (vicsek_run.out / "ps_airl" / "metrics.jsonl").read_text()


def test_sigterm_from_outside_during_ps_airl_keeps_the_last_checkpoint_and_resume_gives_the_same_results(
    vicsek_run, cli_env, tmp_path
):
    out = tmp_path / "run"
    ckpt = out / "ps_airl" / "ckpt"
    proc = subprocess.Popen(
        [sys.executable, "-m", "psairl_jax.run", *vicsek_run.args, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env,
    )
    deadline = time.monotonic() + 600
    while proc.poll() is None and not (ckpt / "1").is_dir() and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert_terminated(subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), out)
    with Checkpointer(ckpt) as ck:
        last = ck.latest_step()
    assert last is not None and 1 <= last < 4  # the last checkpoint kept, the run not finished
    assert main([*vicsek_run.args, "--out", str(out), "--resume"]) == 0
    assert results(out) == results(vicsek_run.out)
    assert (out / "ps_airl" / "metrics.jsonl").read_text() == (vicsek_run.out / "ps_airl" / "metrics.jsonl").read_text()


EXPERT = ["--scenario", "rendezvous", "--algo", "expert", "--agents", "3", "--neighbours", "2"]
EXPERT += ["--expert-budget", "4800", "--eval-seeds", "1", "--eval-episodes", "2", "--no-progress"]


def test_sigterm_during_expert_training_keeps_its_checkpoint_and_resume_gives_the_same_expert(cli_env, tmp_path):
    out, ref = tmp_path / "run", tmp_path / "reference"
    proc = term_at(cli_env, "expert", *EXPERT, "--out", str(out))
    assert_terminated(proc, out)
    assert not (out / "expert").exists()  # not published: still being built
    with Checkpointer(out / ".expert.partial" / "ckpt") as ck:
        assert ck.latest_step() == 1
    assert main([*EXPERT, "--out", str(out), "--resume"]) == 0
    assert main([*EXPERT, "--out", str(ref)]) == 0  # the uninterrupted run, in-process too
    assert results(out) == results(ref)
    assert (out / "expert" / "metrics.jsonl").read_text() == (ref / "expert" / "metrics.jsonl").read_text()
    assert not os.path.exists(out / ".expert.partial")
