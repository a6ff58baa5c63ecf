"""The thin host loop around the jitted training program: chunks, progress, logs, checkpoints.

The program is compiled once for a fixed chunk length; between chunks the host shows progress,
appends metrics, checks the divergence flag computed inside the jitted step, and checkpoints the
whole runner state (so a resumed run continues bit for bit). Chunk boundaries depend only on the
config, so an interrupted and resumed run follows the same sequence as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.checkpoint import Checkpointer
from psairl_jax.engine.program import HParams, RunnerState, TrainConfig, Trainer
from psairl_jax.io import jsonl, write_jsonl

__all__ = [
    "HISTORY_KEYS",
    "DivergenceError",
    "ResumeError",
    "chunk_length",
    "divergence_message",
    "first_bad",
    "load_policy",
    "train_run",
]

HISTORY_KEYS = (
    "mean_return",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "disc_loss",
    "disc_expert_accuracy",
    "disc_policy_accuracy",
    "airl_reward",
    "learned_f",
    "policy_log_pi",
    "true_reward",
)


class DivergenceError(RuntimeError):
    """A non-finite loss, parameter or reward; the message names it and the iteration."""


class ResumeError(ValueError):
    """A checkpoint that cannot be resumed with the requested configuration."""


def chunk_length(n_iterations: int, target_chunks: int = 20) -> int:
    """Largest divisor of n_iterations not above n_iterations / target_chunks (at least 1)."""
    cap = max(1, n_iterations // target_chunks)
    return max(d for d in range(1, cap + 1) if n_iterations % d == 0)


def first_bad(metrics: dict) -> tuple[int, str] | None:
    """(index in the chunk, quantity) of the earliest non-finite iteration, or None if all are finite.

    A non-finite metric (a loss, a reward mean) is named; where only the in-step `finite` flag is
    False, the non-finite values are in the parameters or the rewards themselves.
    """
    found = []
    for k, v in metrics.items():
        v = np.asarray(v)
        if k != "finite" and np.issubdtype(v.dtype, np.floating):
            nonfinite = np.flatnonzero(~np.isfinite(v))
            if nonfinite.size:
                found.append((int(nonfinite[0]), k))
    bad = np.flatnonzero(~np.asarray(metrics["finite"], bool))
    if bad.size:
        found.append((int(bad[0]), "parameters or rewards"))
    return min(found, key=lambda f: f[0]) if found else None  # ties: the named metric first


def _strong_types(tree):
    """The tree with weak-typed arrays made strong: a restored checkpoint has no weak types, and with
    none in a fresh runner either, a fresh and a resumed run compile exactly the same program."""
    return jax.tree.map(lambda x: jnp.asarray(x, x.dtype) if getattr(x, "weak_type", False) else x, tree)


def _signature(tree) -> tuple:
    """Structure, shapes and dtypes of a tree: what decides whether a compiled program fits it."""
    leaves, treedef = jax.tree.flatten(tree)
    return (treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves))


def _compiled(programs: dict, name: str, fn, *args):
    """`fn` jitted and compiled for args, kept in `programs` (a run's batch-mates reuse it)."""
    sig = (name, _signature(args))
    if sig not in programs:
        programs[sig] = jax.jit(fn).lower(*args).compile()
    return programs[sig]


def divergence_message(metrics, first_iteration: int, n_iter: int, label: str = "") -> tuple[int, str] | None:
    """(iteration, message) of a chunk's first non-finite iteration (`first_bad`; metrics {name:
    [chunk]} of one run, trained from first_iteration), or None when the chunk is finite."""
    bad = first_bad(metrics)
    if bad is None:
        return None
    i, what = bad
    it = first_iteration + i + 1
    return it, f"training diverged{label}: non-finite {what} at iteration {it} of {n_iter}"


def _raise_divergence(metrics, first_iteration: int, n_iter: int, ckpt, ckpt_dir, label: str) -> None:
    bad = divergence_message(metrics, first_iteration, n_iter, label)
    if bad is None:
        return
    where = ""
    if ckpt is not None:
        last = ckpt.latest_step()
        ckpt.close()
        where = (
            f"; the last good checkpoint (iteration {last}) is kept in {ckpt_dir}"
            if last is not None
            else "; no checkpoint had been written yet"
        )
    raise DivergenceError(bad[1] + where)


def train_run(
    trainer: Trainer,
    key,
    hp: HParams | None = None,
    expert=None,
    *,
    disc_params=None,
    chunk: int | None = None,
    programs: dict | None = None,
    ckpt_dir: str | None = None,
    resume: bool = False,
    log_path: str | None = None,
    checkpoint_every: int = 1,
    on_chunk=None,
    on_start=None,
    label: str = "",
    guard: bool = True,
) -> tuple[RunnerState, dict, list[dict], dict]:
    """The host loop of one run, for `run` (through `fit`) and for every run of a batch
    (`psairl_jax.engine.runs`): initialise, train `config.n_iterations` in chunks of `chunk` iterations
    (one compiled program), check for divergence after each chunk, log and checkpoint.

    disc_params, when given, replace the initial discriminator parameters (a frozen learned reward);
    programs: a dict of compiled programs to reuse (runs of one config compile once). on_start(
    iteration) is called once training starts (a resumed run: at its checkpoint), on_chunk(
    iteration, seconds, history row) after each chunk. A non-finite loss, parameter or
    reward raises DivergenceError naming it, the iteration and `label` (which run of a batch);
    with guard=False training goes on (a sweep records the run's `finite` flag instead).
    Returns (runner, metrics {name: numpy [iterations trained here]}, history rows, timings:
    compile_s, run_s, agent_steps_per_s (None when a finished checkpoint left nothing to train)).
    """
    cfg: TrainConfig = trainer.config
    hp = cfg.hparams if hp is None else hp
    n_iter = cfg.n_iterations
    chunk = chunk or chunk_length(n_iter)
    if n_iter % chunk:
        raise ValueError(f"chunk {chunk} does not divide {n_iter} iterations")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be an integer >= 1, got {checkpoint_every!r}")
    programs = {} if programs is None else programs
    t0 = time.perf_counter()
    runner = _strong_types(_compiled(programs, "init", trainer.init, key, hp, expert)(key, hp, expert))
    if disc_params is not None:
        runner = runner.replace(disc_params=jax.tree.map(jnp.asarray, disc_params))
    history: list[dict] = []
    ckpt = Checkpointer(ckpt_dir, max_to_keep=2) if ckpt_dir else None
    if ckpt is not None and resume and ckpt.latest_step() is not None:
        saved = ckpt.read_config()
        if saved.get("train") != cfg.to_dict():
            ckpt.close()
            raise ResumeError(f"the checkpoint in {ckpt_dir} was made with a different training configuration")
        runner, _, extra = ckpt.restore(runner)
        history = list(extra.get("history", []))
    if int(runner.iteration) >= n_iter:  # a finished run: nothing to compile or train
        if ckpt is not None:
            ckpt.close()
        if log_path:
            write_jsonl(log_path, history)
        # nothing was trained, so there is no rate to report (None, which JSON writes as null)
        return runner, {}, history, {"compile_s": 0.0, "run_s": 0.0, "agent_steps_per_s": None}
    run = _compiled(programs, f"run{chunk}", lambda r, h, e: trainer.run(r, h, e, chunk), runner, hp, expert)
    compile_s = time.perf_counter() - t0
    if log_path:
        write_jsonl(log_path, history)  # drops rows a killed run logged after its last checkpoint

    start_iter = int(runner.iteration)
    if on_start is not None:
        on_start(start_iter)
    trained: list[dict] = []
    t_run = time.perf_counter()
    try:
        while int(runner.iteration) < n_iter:
            t_chunk = time.perf_counter()
            new_runner, metrics = run(runner, hp, expert)
            metrics = jax.device_get(metrics)
            if guard:
                _raise_divergence(metrics, int(runner.iteration), n_iter, ckpt, ckpt_dir, label)
            runner = new_runner
            trained.append(metrics)
            first = int(runner.iteration) - chunk
            for j in range(chunk):
                row = {"iteration": first + j + 1, "agent_steps": (first + j + 1) * cfg.agent_steps_per_iteration}
                row.update({k: float(metrics[k][j]) for k in HISTORY_KEYS if k in metrics})
                history.append(row)
            if log_path:
                with open(log_path, "a") as f:
                    f.write(jsonl(history[-chunk:]))
            # counted from iteration 0, so a resumed run checkpoints at the same iterations
            if ckpt is not None and (
                (int(runner.iteration) // chunk) % checkpoint_every == 0 or int(runner.iteration) >= n_iter
            ):
                ckpt.save(int(runner.iteration), runner, {"train": cfg.to_dict()}, {"history": history})
            if on_chunk is not None:
                on_chunk(int(runner.iteration), time.perf_counter() - t_chunk, history[-1])
    except DivergenceError:
        raise  # its checkpointer is already closed
    except BaseException:
        # a failed save (a full disk) or an interrupt: release orbax's threads, keep what is on disk
        if ckpt is not None:
            with contextlib.suppress(Exception):
                ckpt.close()
        raise
    if ckpt is not None:
        ckpt.close()
    run_s = time.perf_counter() - t_run
    done = int(runner.iteration) - start_iter
    timings = {
        "compile_s": compile_s,
        "run_s": run_s,
        "agent_steps_per_s": done * cfg.agent_steps_per_iteration / max(run_s, 1e-9),
    }
    metrics = {k: np.concatenate([np.asarray(m[k]) for m in trained]) for k in trained[0]}
    return runner, metrics, history, timings


def load_policy(ckpt_dir: str, deterministic: bool = False):
    """Restore a trained policy: returns (act(key, obs [N, D], state=None) -> action [N, 2], trainer, runner)."""
    with Checkpointer(ckpt_dir) as ckpt:
        cfg = TrainConfig.from_dict(ckpt.read_config()["train"])
        trainer = Trainer(cfg)
        template = jax.eval_shape(lambda k: trainer.init(k), jax.random.key(0))
        runner, _, _ = ckpt.restore(template)
    act = trainer.act_fn(runner.params, runner.norm, deterministic)
    return (lambda key, obs, state=None: act(key, obs, state)), trainer, runner
