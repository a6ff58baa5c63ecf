"""Reliability: determinism, kill -9 and --resume, and the divergence guard.

The command-line runs share the session's persistent XLA compilation cache (conftest's `cli_env`),
so only the first one pays for compiling; a cached executable is the same program, and the bitwise
comparisons below would catch it if it were not. The first uninterrupted run is conftest's
`vicsek_run` (shared with test_cli.py and test_resume_stages.py). KILL_TRIALS is the count reported
in the README.
"""

import json
import re
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from psairl_jax.checkpoint import Checkpointer
from psairl_jax.loop import DivergenceError, fit, load_policy
from psairl_jax.run import main

# The runs are conftest's VICSEK_RUN: 16000 agent-steps / (8 envs x 100 steps x 5 agents); one iteration per chunk
N_ITER = 4
KILL_AFTER = (1, 2)  # kill as soon as the first / the second checkpoint has appeared
KILL_TRIALS = len(KILL_AFTER)
VOLATILE = ("timings_s", "ps_airl_agent_steps_per_s")  # wall-clock measurements


# --- the host loop with a stand-in trainer (no environment, compiles in a second) ------------------


@struct.dataclass
class _State:
    w: jax.Array
    iteration: jax.Array


class _Config:
    n_iterations = 8
    agent_steps_per_iteration = 10
    hparams = None

    def to_dict(self):
        return {"stand-in": True}


class _Trainer:
    """w grows by 1.5 each iteration; from iteration `bad_at` on, w (and optionally the loss) is NaN."""

    config = _Config()

    def __init__(self, bad_at: int, loss_too: bool = True):
        self.bad_at, self.loss_too = bad_at, loss_too

    def init(self, key, hp, expert):
        return _State(jnp.ones(3), jnp.zeros((), jnp.int32))

    def run(self, r, hp, expert, length):
        def iteration(r, _):
            i = r.iteration + 1
            w = jnp.where(i >= self.bad_at, jnp.nan, r.w * 1.5)
            loss = jnp.sum(w) if self.loss_too else jnp.sum(jnp.nan_to_num(w))
            return _State(w, i), {"policy_loss": loss, "finite": jnp.all(jnp.isfinite(w))}

        return jax.lax.scan(iteration, r, None, length=length)


@pytest.mark.parametrize(
    "loss_too, every, kept",
    [
        (True, 1, "the last good checkpoint (iteration 4)"),
        (False, 2, "the last good checkpoint (iteration 4)"),
        (True, 3, "no checkpoint had been written yet"),
    ],
    ids=["loss-named", "only-parameters-nonfinite", "before-any-checkpoint"],
)
def test_divergence_names_the_quantity_and_iteration_and_keeps_the_last_good_checkpoint(
    tmp_path, loss_too, every, kept
):
    ckpt = tmp_path / "ckpt"
    with pytest.raises(DivergenceError) as err:
        fit(
            _Trainer(bad_at=6, loss_too=loss_too),
            jax.random.key(0),
            ckpt_dir=str(ckpt),
            progress=False,
            chunk=2,
            checkpoint_every=every,
        )
    what = "policy_loss" if loss_too else "parameters or rewards"
    assert str(err.value).startswith(f"training diverged: non-finite {what} at iteration 6 of 8; {kept}")
    with Checkpointer(ckpt) as ck:
        if every == 3:
            assert ck.latest_step() is None
        else:
            assert ck.latest_step() == 4
            state, _, _ = ck.restore(_Trainer(6).init(None, None, None))
            np.testing.assert_array_equal(np.asarray(state.w), np.full(3, 1.5**4, np.float32))


def test_checkpoints_land_on_the_same_iterations_after_a_resume(tmp_path):
    trainer = _Trainer(bad_at=100)
    ckpt = str(tmp_path / "ckpt")
    full, hist, _ = fit(trainer, jax.random.key(0), progress=False, chunk=2)
    with pytest.raises(ValueError, match="checkpoint_every"):
        fit(trainer, jax.random.key(0), ckpt_dir=ckpt, progress=False, chunk=2, checkpoint_every=0)
    trainer.config = type("C", (_Config,), {"n_iterations": 4})()  # a first, shorter leg to iteration 4
    fit(trainer, jax.random.key(0), ckpt_dir=ckpt, progress=False, chunk=2, checkpoint_every=3)
    with Checkpointer(ckpt) as ck:
        assert ck.all_steps() == [4]  # the last chunk is always saved
    del trainer.config
    resumed, hist2, _ = fit(
        trainer, jax.random.key(0), ckpt_dir=ckpt, resume=True, progress=False, chunk=2, checkpoint_every=3
    )
    with Checkpointer(ckpt) as ck:
        assert ck.all_steps() == [6, 8]  # chunk 3 (iteration 6) as in an uninterrupted run, then the end
    assert np.asarray(resumed.w).tobytes() == np.asarray(full.w).tobytes() and hist2 == hist


# --- the command: determinism, kill -9 / --resume, divergence --------------------------------------


def _cmd(*args):
    return [sys.executable, "-m", "psairl_jax.run", *args]


@pytest.fixture(scope="module")
def job_args(vicsek_run):
    """The job's flags with progress bars on (the runs add --no-progress where they want it off)."""
    return [a for a in vicsek_run.args if a != "--no-progress"]


@pytest.fixture(scope="module")
def runs(vicsek_run, job_args, command, tmp_path_factory):
    """Two uninterrupted runs of the same job, one after the other (the first is the shared `vicsek_run`)."""
    second = tmp_path_factory.mktemp("runs") / "second"
    proc = command(*job_args, "--no-progress", "--out", str(second))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [vicsek_run.out, second]


def final_state(out):
    """The whole PS-AIRL runner state of the latest checkpoint, as {path: bytes}."""
    _, _, runner = load_policy(str(out / "ps_airl" / "ckpt"))
    leaves = jax.tree_util.tree_leaves_with_path(runner)
    raw = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    return {jax.tree_util.keystr(p): (np.asarray(raw(x)).dtype.str, np.asarray(raw(x)).tobytes()) for p, x in leaves}


def results(out):
    r = json.loads((out / "results.json").read_text())
    return {k: v for k, v in r.items() if k not in VOLATILE}


def test_two_identical_runs_give_bitwise_identical_parameters_and_results(runs):
    first, second = runs
    assert results(first) == results(second)
    assert final_state(first) == final_state(second)
    assert (first / "ps_airl" / "metrics.jsonl").read_text() == (second / "ps_airl" / "metrics.jsonl").read_text()
    with Checkpointer(first / "ps_airl" / "ckpt") as ck:
        assert ck.latest_step() == N_ITER


def _kill_after_checkpoints(env, run, out, n):
    """Start the run, SIGKILL it once n checkpoints have appeared; return the latest complete step."""
    ckpt = out / "ps_airl" / "ckpt"
    with open(out.parent / f"{out.name}.stderr", "w") as err:
        proc = subprocess.Popen(
            _cmd(*run, "--no-progress", "--out", str(out)), env=env, stdout=subprocess.DEVNULL, stderr=err
        )
        seen: set[int] = set()
        deadline = time.monotonic() + 600
        while proc.poll() is None and len(seen) < n and time.monotonic() < deadline:
            if ckpt.is_dir():
                seen |= {int(p.name) for p in ckpt.iterdir() if p.name.isdigit()}
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before the kill: {proc.returncode}"
    assert not (out / "results.json").exists()
    steps = sorted(int(p.name) for p in ckpt.iterdir() if p.name.isdigit())
    assert steps and steps[-1] < N_ITER
    return steps[-1]


@pytest.mark.parametrize("after", KILL_AFTER, ids=[f"after-checkpoint-{n}" for n in KILL_AFTER])
def test_a_killed_run_resumes_from_its_last_checkpoint_to_the_same_final_parameters(
    runs, job_args, cli_env, tmp_path, capsys, after
):
    reference = runs[0]
    out = tmp_path / "killed"
    last = _kill_after_checkpoints(cli_env, job_args, out, after)
    assert last >= after
    # the resume is the command's main() in-process (what it reads is the run directory), progress bars on:
    # the PS-AIRL bar must start at the checkpoint, not at 0
    assert main([*job_args, "--resume", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    starts = re.findall(rf"ps-airl:\s+\d+%\|[^|]*\|\s*(\d+)/{N_ITER}", err)
    assert starts and int(starts[0]) == last, err[-2000:]
    assert final_state(out) == final_state(reference)
    assert (out / "ps_airl" / "metrics.jsonl").read_text() == (reference / "ps_airl" / "metrics.jsonl").read_text()
    assert results(out) == results(reference)


def test_a_diverging_run_exits_with_status_3_naming_the_quantity_and_iteration(job_args, command, tmp_path):
    config = tmp_path / "huge_reward.json"
    config.write_text(json.dumps({"ps_airl": {"reward_scale": 1e30}}))  # finite, but squared losses overflow
    out = tmp_path / "diverged"
    proc = command(*job_args, "--no-progress", "--config", str(config), "--out", str(out))
    assert proc.returncode == 3, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    last = proc.stderr.strip().splitlines()[-1]
    assert re.fullmatch(
        rf"error: training diverged: non-finite \w+ at iteration 1 of {N_ITER}; "
        r"no checkpoint had been written yet",
        last,
    ), last
    assert not (out / "results.json").exists()
