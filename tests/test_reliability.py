"""Reliability: determinism, kill -9 and --resume, and the divergence guard.

The command-line runs share the session's persistent XLA compilation cache (conftest's `cli_env`),
so only the first one pays for compiling; a cached executable is the same program, and the bitwise
comparisons below would catch it if it were not. The first uninterrupted run is conftest's
`vicsek_run` (shared with test_cli.py and test_resume_stages.py). KILL_TRIALS is the count reported
in the README.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from psairl_jax.checkpoint import Checkpointer, CheckpointError, start_over_if_unreadable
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


# --- a damaged checkpoint, a write failing inside orbax ---------------------------------------------


def _state(i):
    return {"w": jnp.arange(1000.0) * i, "key": jax.random.key(i)}


def _damage(step_dir, how):
    """Truncate the largest array file of a step to half, or overwrite its config with non-JSON."""
    if how == "truncated":
        data = max((p for p in (step_dir / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
        os.truncate(data, data.stat().st_size // 2)
    else:
        (step_dir / "config" / "metadata").write_text("{not json")


@pytest.mark.parametrize("how", ["truncated", "corrupted-config"])
def test_a_damaged_newest_checkpoint_is_set_aside_in_one_line_and_the_next_newest_is_restored(tmp_path, how):
    lines = []
    with Checkpointer(tmp_path, max_to_keep=None, report=lines.append) as ck:
        for i in (1, 2, 3):
            ck.save(i, _state(i), {"i": i}, {"history": [i]})
    _damage(tmp_path / "3", how)
    with Checkpointer(tmp_path, report=lines.append) as ck:
        assert ck.read_config() == {"i": 2 if how != "truncated" else 3}  # a truncated array leaves the config readable
        state, config, extra = ck.restore(_state(0))
        assert config == {"i": 2} and extra == {"history": [2]}
        np.testing.assert_array_equal(np.asarray(state["w"]), np.arange(1000.0) * 2)
        assert ck.all_steps() == [1, 2]
        ck.save(3, _state(3), {"i": 3})  # the step is free again for the resumed run
    assert len(lines) == 1 and "\n" not in lines[0], lines
    assert lines[0].startswith(f"warning: Checkpoint step 3 in {tmp_path} is damaged")
    assert lines[0].endswith("it is set aside as 3.damaged and step 2, the next newest, is used instead")
    assert sorted(os.listdir(tmp_path)) == ["1", "2", "3", "3.damaged"]


def test_with_every_step_damaged_restore_is_one_checkpoint_error(tmp_path):
    with Checkpointer(tmp_path) as ck:
        ck.save(1, _state(1), {"i": 1})
    _damage(tmp_path / "1", "truncated")
    with Checkpointer(tmp_path, report=pytest.fail) as ck, pytest.raises(CheckpointError) as err:
        ck.restore(_state(0))
    assert "\n" not in str(err.value) and str(err.value).endswith("no older step is left to resume from.")


def test_with_every_step_damaged_a_stage_that_can_start_over_says_so_in_one_line_and_does(tmp_path):
    lines = []
    with Checkpointer(tmp_path) as ck:
        ck.save(1, _state(1), {"i": 1})
    _damage(tmp_path / "1", "truncated")
    fresh = _state(0)
    state = fresh
    with Checkpointer(tmp_path) as ck, start_over_if_unreadable(lines.append):
        state, _, _ = ck.restore(fresh)
        pytest.fail("a restore with no readable step returned")
    assert state is fresh
    assert len(lines) == 1 and lines[0].startswith(f"warning: Checkpoint step 1 in {tmp_path} is damaged"), lines
    assert lines[0].endswith("it is set aside as 1.damaged and no older step is left, so this stage starts over")
    with Checkpointer(tmp_path) as ck:
        assert ck.all_steps() == []
        ck.save(1, _state(1), {"i": 1})  # the started-over stage writes its steps again
    with start_over_if_unreadable(lines.append), pytest.raises(ValueError):  # any other error passes through
        raise ValueError("not a checkpoint problem")


@pytest.fixture
def unfinished_copy(vicsek_run, tmp_path):
    """The finished reference run copied with only config, demonstrations and PS-AIRL kept: what a run
    killed while evaluating PS-AIRL leaves (its checkpoints at iterations 3 and 4)."""
    out = tmp_path / "run"
    shutil.copytree(vicsek_run.out, out)
    for p in out.iterdir():
        if p.name not in ("config.json", "demos.npz", "ps_airl"):
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    return out


def test_resume_with_the_newest_checkpoint_truncated_falls_back_in_one_line_and_gives_the_same_results(
    vicsek_run, unfinished_copy, capsys
):
    out, ckpt = unfinished_copy, unfinished_copy / "ps_airl" / "ckpt"
    with Checkpointer(ckpt) as ck:
        assert ck.all_steps() == [3, 4]
    _damage(ckpt / "4", "truncated")
    assert main([*vicsek_run.args, "--resume", "--out", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"warning: Checkpoint step 4 in {ckpt} is damaged"), err
    assert err[0].endswith("step 3, the next newest, is used instead")
    assert results(out) == results(vicsek_run.out)
    assert final_state(out) == final_state(vicsek_run.out)
    assert (out / "ps_airl" / "metrics.jsonl").read_text() == (vicsek_run.out / "ps_airl" / "metrics.jsonl").read_text()
    assert (ckpt / "4.damaged").is_dir()


def test_resume_with_every_checkpoint_of_both_learners_damaged_starts_them_over_to_the_same_results(
    vicsek_run, tmp_path, capsys
):
    out = tmp_path / "run"
    shutil.copytree(vicsek_run.out, out)
    (out / "results.json").unlink()  # a run killed while evaluating: both learners trained, nothing scored
    for step in ("ps_airl/ckpt/3", "ps_airl/ckpt/4", "bc/ckpt/0"):
        _damage(out / step, "truncated")
    assert main([*vicsek_run.args, "--resume", "--out", str(out)]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert len(err) == 3, err
    assert err[0].endswith("step 3, the next newest, is used instead")
    assert all(line.endswith("no older step is left, so this stage starts over") for line in err[1:]), err
    assert results(out) == results(vicsek_run.out)
    assert final_state(out) == final_state(vicsek_run.out)


# The child: PS-AIRL's second checkpoint is written under a file-size limit of 1,000 bytes, so that
# tensorstore's own writer threads fail (EFBIG) inside orbax's asynchronous save, as on a full disk.
WRITE_FAILS = r"""
import resource, signal, sys
from psairl_jax import checkpoint, run

signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing
save = checkpoint.Checkpointer.save

def limited(self, step, *a, **k):
    if not (self.directory.endswith("ps_airl/ckpt") and step == 2):
        return save(self, step, *a, **k)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, resource.RLIM_INFINITY))
    try:
        return save(self, step, *a, **k)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))

checkpoint.Checkpointer.save = limited
sys.exit(run.main(sys.argv[1:]))
"""


def test_a_write_failing_inside_orbax_is_one_line_naming_the_cause_and_resume_gives_the_same_results(
    vicsek_run, cli_env, tmp_path
):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-c", WRITE_FAILS, *vicsek_run.args, "--out", str(out)],
        capture_output=True,
        text=True,
        env=cli_env,
        timeout=600,
    )
    assert proc.returncode == 1, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) <= 3 and "Traceback" not in proc.stderr and proc.stdout == "", proc.stderr[-3000:]
    log = out / "error.log"
    assert lines[-1].startswith(
        f"error: the run failed: a file reached the file-size limit (Could not write checkpoint step 2 in "
        f"{out / 'ps_airl' / 'ckpt'}: File too large)"
    ), lines
    assert lines[-1].endswith(
        f"the traceback is in {log}; its checkpoints are kept, so --resume continues it once the limit is raised"
    )
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "File too large" in text
    assert "messages logged during the run" in text  # orbax's own reports of the failure, kept off the terminal
    assert main([*vicsek_run.args, "--resume", "--out", str(out)]) == 0
    assert results(out) == results(vicsek_run.out)
    assert final_state(out) == final_state(vicsek_run.out)


@pytest.mark.parametrize(
    "error, cause",
    [
        (OSError(28, "No space left on device"), "the disk is full"),
        (PermissionError(13, "Permission denied"), "permission denied"),
        (OSError(30, "Read-only file system"), "the file system is read-only"),
        # tensorstore's report, as measured on a full tmpfs during a PS-AIRL checkpoint
        (
            ValueError(
                'RESOURCE_EXHAUSTED: Error writing "disc_opt_state.0.mu" in OCDBT database at local file "/t/": '
                "Failed to write 162872 bytes to file 4: No space left on device [os_error_code='28']"
            ),
            "the disk is full",
        ),
        (RuntimeError("something else"), None),
    ],
    ids=["ENOSPC", "EACCES", "EROFS", "tensorstore-ENOSPC", "other"],
)
def test_the_failure_line_names_the_file_system_fault_behind_an_error(error, cause):
    from psairl_jax.checkpoint import CheckpointError as CE
    from psairl_jax.errors import failure_message

    try:
        try:
            raise error
        except Exception as e:
            raise CE("Could not write checkpoint step 2 in /r/ckpt.") from e
    except CE as wrapped:
        line = failure_message(wrapped, "/r/error.log")
    assert "\n" not in line
    if cause is None:
        assert line == (
            "error: the run failed (Could not write checkpoint step 2 in /r/ckpt); the traceback is in "
            "/r/error.log; its checkpoints are kept, so --resume continues it once the cause is fixed"
        )
    else:
        assert line.startswith(f"error: the run failed: {cause} (Could not write checkpoint step 2 in /r/ckpt);")


def test_coroutines_a_failed_save_abandons_warn_into_the_log_not_the_terminal(capfd):
    """CI saw "coroutine ... was never awaited" printed after the one-line message: orbax's
    abandoned writes warn when they are collected, during the failure or at exit."""
    import gc
    import warnings

    from psairl_jax.errors import library_noise_to

    async def write_fragment():
        return None

    def abandoned():
        """A coroutine that only the garbage collector frees (held in a cycle, as orbax's are)."""
        cycle = [write_fragment()]
        cycle.append(cycle)

    def to_terminal(message, category, filename, lineno, file=None, line=None):
        sys.stderr.write(f"{category.__name__}: {message}\n")

    shown, notes = warnings.showwarning, []
    gc.collect()
    gc.disable()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = to_terminal  # what Python does outside pytest
            abandoned()
            gc.collect()
            assert "never awaited" in capfd.readouterr().err  # the hazard is real without the guard
            with pytest.raises(OSError), library_noise_to(notes):
                abandoned()  # created by the save, never awaited
                raise OSError(27, "File too large")
            abandoned()  # collected later, as at exit
            gc.collect()
    finally:
        gc.enable()
        warnings.showwarning = shown
    assert capfd.readouterr().err == ""
    assert len(notes) == 1 and notes[0].startswith("RuntimeWarning: coroutine") and "never awaited" in notes[0]


def test_after_a_failure_the_libraries_background_reports_stay_off_the_terminal(caplog):
    """What orbax's abandoned futures log when they are collected at exit must not reach the terminal."""
    import logging
    import threading

    from psairl_jax.errors import library_noise_to

    loggers = [logging.getLogger(n) for n in ("asyncio", "absl")]
    saved = [(lg.handlers[:], lg.propagate) for lg in loggers]
    hooks = (sys.excepthook, threading.excepthook, sys.unraisablehook)
    notes = []
    try:
        with pytest.raises(OSError), library_noise_to(notes):
            raise OSError(28, "No space left on device")
        caplog.clear()
        logging.getLogger("asyncio").error("Future exception was never retrieved")  # as at exit
        assert caplog.records == [] and notes == []  # reached no handler: neither the root's nor stderr
        assert sys.excepthook is hooks[0]  # an error of the command itself still prints
    finally:
        for lg, (handlers, propagate) in zip(loggers, saved, strict=True):
            lg.handlers, lg.propagate = handlers, propagate
        sys.excepthook, threading.excepthook, sys.unraisablehook = hooks
