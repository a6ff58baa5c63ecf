"""One run around the engine's one host loop (`host.host_loop`): initialisation, resume, the
history rows, the JSON-lines log and the checkpoints.

The program is compiled once for a fixed chunk length; between chunks the host loop checks the
divergence flag computed inside the jitted step, and `train_run`'s callbacks append the history,
log it and checkpoint the whole runner state (so a resumed run continues bit for bit). Chunk
boundaries depend only on the config, so an interrupted and resumed run follows the same sequence
as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.checkpoint import Checkpointer, start_over_if_unreadable
from psairl_jax.engine.host import (  # the divergence names stay importable from here, as before the one loop
    Chunk,
    DivergenceError,
    chunk_length,
    divergence_message,
    first_bad,
    host_loop,
    run_guard,
)
from psairl_jax.engine.program import HParams, RunnerState, TrainConfig, Trainer
from psairl_jax.io import jsonl, write_jsonl

__all__ = [
    "HISTORY_KEYS",
    "DivergenceError",
    "ResumeError",
    "chunk_length",
    "divergence_message",
    "first_bad",
    "history_rows",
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


class ResumeError(ValueError):
    """A checkpoint that cannot be resumed with the requested configuration."""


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


def _penalty_off(hp: HParams) -> bool:
    """Whether the gradient penalty is 0 in `hp` (a concrete value, of every run it holds)."""
    penalty = getattr(hp, "grad_penalty", None)  # None: a stand-in trainer's HParams without one
    return penalty is not None and bool(np.all(np.asarray(penalty) == 0))


def _no_penalty(hp: HParams) -> HParams:
    """hp with the gradient penalty a Python 0.0: known when tracing, so the training program has no
    penalty branch to compile (a traced coefficient compiles both sides of a cond: 2-4 s more)."""
    return hp.replace(grad_penalty=0.0)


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
    """One run, for `run` (through `fit`) and for every run of a batch trained run by run
    (`psairl_jax.engine.runs`): initialise (or resume), then train to `config.n_iterations` by the
    one host loop (`host.host_loop`) in chunks of `chunk` iterations (one compiled program), its
    guard checking each chunk for divergence and this run's callbacks, in this order, appending the
    history rows, logging them, checkpointing and calling on_chunk.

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
        with start_over_if_unreadable(ckpt.report):  # only damaged steps: the fresh runner trains from 0
            saved = ckpt.read_config()
            if saved.get("train") != cfg.to_dict():
                ckpt.close()
                raise ResumeError(f"the checkpoint in {ckpt_dir} was made with a different training configuration")
            runner, _, extra = ckpt.restore(runner)
            history = list(extra.get("history", []))
        at = int(runner.iteration)
        if at < n_iter and at % chunk:  # the loop's chunks start at 0: another chunk length would miss n_iter
            ckpt.close()
            raise ResumeError(f"the checkpoint in {ckpt_dir} is at iteration {at}, not a multiple of the chunk {chunk}")
    if int(runner.iteration) >= n_iter:  # a finished run: nothing to compile or train
        if ckpt is not None:
            ckpt.close()
        if log_path:
            write_jsonl(log_path, history)
        # nothing was trained, so there is no rate to report (None, which JSON writes as null)
        return runner, {}, history, {"compile_s": 0.0, "run_s": 0.0, "agent_steps_per_s": None}
    # with the penalty 0 it is compiled without the penalty's branch (airl.disc_loss skips it when tracing)
    off = _penalty_off(hp)
    at = _no_penalty if off else (lambda h: h)
    name = f"run{chunk}-nogp" if off else f"run{chunk}"
    run = _compiled(programs, name, lambda r, h, e: trainer.run(r, at(h), e, chunk), runner, hp, expert)
    compile_s = time.perf_counter() - t0
    if log_path:
        write_jsonl(log_path, history)  # drops rows a killed run logged after its last checkpoint

    start_iter = int(runner.iteration)

    def record(c: Chunk) -> None:
        history.extend(history_rows(c.metrics, c.first_iteration, c.iteration, cfg.agent_steps_per_iteration))

    def append_log(c: Chunk) -> None:
        with open(log_path, "a") as f:
            f.write(jsonl(history[-chunk:]))

    def save(c: Chunk) -> None:
        # counted from iteration 0, so a resumed run checkpoints at the same iterations
        if (c.iteration // chunk) % checkpoint_every == 0 or c.iteration >= n_iter:
            ckpt.save(c.iteration, c.state, {"train": cfg.to_dict()}, {"history": history})

    def progress(c: Chunk) -> None:  # measured to here: the chunk's wall time includes the host's work
        on_chunk(c.iteration, time.perf_counter() - c.started, history[-1])

    callbacks = [record]
    callbacks += [append_log] if log_path else []
    callbacks += [save] if ckpt is not None else []
    callbacks += [progress] if on_chunk is not None else []
    try:
        runner, metrics, run_s = host_loop(
            lambda r: run(r, hp, expert),
            runner,
            n_iterations=n_iter,
            chunk=chunk,
            first_iteration=start_iter,
            guard=run_guard(n_iter, label) if guard else None,
            on_start=on_start,
            on_chunk=callbacks,
        )
    except DivergenceError as err:
        if ckpt is None:
            raise
        raise DivergenceError(f"{err}{_kept_checkpoint(ckpt, ckpt_dir)}") from None
    except BaseException:
        # a failed save (a full disk) or an interrupt: release orbax's threads, keep what is on disk
        if ckpt is not None:
            with contextlib.suppress(Exception):
                ckpt.close()
        raise
    if ckpt is not None:
        t_close = time.perf_counter()
        ckpt.close()  # waits for the last checkpoint's asynchronous write: part of the run's time
        run_s += time.perf_counter() - t_close
    done = int(runner.iteration) - start_iter
    timings = {
        "compile_s": compile_s,
        "run_s": run_s,
        "agent_steps_per_s": done * cfg.agent_steps_per_iteration / max(run_s, 1e-9),
    }
    return runner, metrics, history, timings


def history_rows(
    metrics: dict, first_iteration: int, last_iteration: int, agent_steps_per_iteration: int
) -> list[dict]:
    """One row per iteration first_iteration + 1 .. last_iteration of a run's chunk (metrics {name:
    [C]}, C = last - first): its iteration, agent-steps so far and the HISTORY_KEYS it has, as floats."""
    rows = []
    for j, it in enumerate(range(first_iteration + 1, last_iteration + 1)):
        row = {"iteration": it, "agent_steps": it * agent_steps_per_iteration}
        row.update({k: float(metrics[k][j]) for k in HISTORY_KEYS if k in metrics})
        rows.append(row)
    return rows


def _kept_checkpoint(ckpt: Checkpointer, ckpt_dir: str) -> str:
    """Close the checkpointer of a diverged run; the end of its message: which checkpoint is kept."""
    last = ckpt.latest_step()
    ckpt.close()
    if last is None:
        return "; no checkpoint had been written yet"
    return f"; the last good checkpoint (iteration {last}) is kept in {ckpt_dir}"


def load_policy(ckpt_dir: str, deterministic: bool = False):
    """Restore a trained policy: returns (act(key, obs [N, D], state=None) -> action [N, 2], trainer, runner)."""
    with Checkpointer(ckpt_dir) as ckpt:
        cfg = TrainConfig.from_dict(ckpt.read_config()["train"])
        trainer = Trainer(cfg)
        template = jax.eval_shape(lambda k: trainer.init(k), jax.random.key(0))
        runner, _, _ = ckpt.restore(template)
    act = trainer.act_fn(runner.params, runner.norm, deterministic)
    return (lambda key, obs, state=None: act(key, obs, state)), trainer, runner
