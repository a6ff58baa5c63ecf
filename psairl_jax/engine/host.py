"""The engine's one host loop: a compiled step called chunk after chunk, for one run
(`loop.train_run`, its program `Trainer.run`) and for a vmapped batch of runs
(`vmapped.train_chunks`, its program `vmapped.step_program`).

A step advances the state it is given by `chunk` iterations and returns its metrics {name: [...,
chunk]} (one run: [chunk]; a batch of B runs: [B, chunk]). After each call `host_loop` fetches the
metrics to the host, runs the divergence guard on them (a non-finite value stops the loop with
DivergenceError naming the run and the iteration: `run_guard`, `batch_guard`) and then the
callbacks, in the order given, with a `Chunk` record (history rows, a JSON-lines log, a checkpoint,
progress: whatever the caller needs). The chunk boundaries are first_iteration + k * chunk, so a
run resumed from a checkpoint at a boundary follows the same sequence as an uninterrupted one.

Axes: B runs, C iterations of a chunk, I iterations of the loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "Chunk",
    "DivergenceError",
    "batch_divergence",
    "batch_guard",
    "chunk_length",
    "divergence_message",
    "first_bad",
    "host_loop",
    "run_guard",
]


class DivergenceError(RuntimeError):
    """A non-finite loss, parameter or reward; the message names it and the iteration."""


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


def divergence_message(metrics, first_iteration: int, n_iter: int, label: str = "") -> tuple[int, str] | None:
    """(iteration, message) of a chunk's first non-finite iteration (`first_bad`; metrics {name:
    [chunk]} of one run, trained from first_iteration), or None when the chunk is finite."""
    bad = first_bad(metrics)
    if bad is None:
        return None
    i, what = bad
    it = first_iteration + i + 1
    return it, f"training diverged{label}: non-finite {what} at iteration {it} of {n_iter}"


def batch_divergence(
    metrics: dict, first_iteration: int, n_iterations: int, n_runs: int, first_run: int = 0
) -> tuple[int, str] | None:
    """(iteration, message) of the run of a batch's chunk (metrics {name: numpy [B, chunk]}; rows
    from n_runs on are padding, never checked) that went non-finite first (ties: the lowest row),
    named by its index in the whole batch, first_run + row; None when every run is finite."""
    found = []
    for b in range(n_runs):
        one = {k: v[b] for k, v in metrics.items()}
        msg = divergence_message(one, first_iteration, n_iterations, f" (run {first_run + b} of the batch)")
        if msg is not None:
            found.append((msg[0], b, msg[1]))
    if not found:
        return None
    it, _, message = min(found)
    return it, message


# A guard: (fetched metrics of one chunk, iterations trained before it) -> (iteration, message) | None.
Guard = Callable[[dict, int], "tuple[int, str] | None"]


def run_guard(n_iterations: int, label: str = "") -> Guard:
    """The guard of one run (metrics {name: [C]}); label says which run it is in messages."""
    return lambda metrics, first_iteration: divergence_message(metrics, first_iteration, n_iterations, label)


def batch_guard(n_iterations: int, n_runs: int | None = None, first_run: int = 0) -> Guard:
    """The guard of a batch (metrics {name: [B, C]}): its first n_runs rows are runs (None: all B),
    named first_run + row (`batch_divergence`)."""

    def guard(metrics, first_iteration):
        rows = n_runs if n_runs is not None else next(iter(metrics.values())).shape[0]
        return batch_divergence(metrics, first_iteration, n_iterations, rows, first_run)

    return guard


class Chunk(NamedTuple):
    """What a callback of `host_loop` is given after each chunk (the guard passed)."""

    index: int  # calls made before this one
    n_calls: int  # calls of this loop
    first_iteration: int  # iterations trained before this chunk
    iteration: int  # iterations trained after it
    state: Any  # the step's state after it (one runner; a batch's runners)
    metrics: dict  # {name: numpy [..., C]} of this chunk, fetched
    started: float  # time.perf_counter() when its call began: a callback's wall time is measured to it
    loop_started: float  # time.perf_counter() when the loop began


def host_loop(
    step: Callable,
    state,
    *,
    n_iterations: int,
    chunk: int,
    first_iteration: int = 0,
    fetch: Callable | None = None,
    guard: Guard | None = None,
    on_start: Callable[[int], None] | None = None,
    on_chunk: Sequence[Callable[[Chunk], None]] = (),
    iteration_axis: int = 0,
):
    """Train from first_iteration to n_iterations: (n_iterations - first_iteration) / chunk calls of
    `step(state) -> (state, metrics {name: [..., C]})`.

    After each call: the metrics are fetched (`fetch`, default `jax.device_get`); `guard` (None: no
    check) gives a non-finite chunk's (iteration, message) and the loop raises DivergenceError(
    message) before any callback sees that chunk; then each of `on_chunk` is called, in order, with
    the `Chunk`. on_start(first_iteration) is called once, before the first call.
    Returns (state, metrics: the chunks joined on `iteration_axis` (one run: 0, {name: [I]}; a
    batch: 1, {name: [B, I]}; {} when there was nothing to train), seconds from the first call to
    the end of the last callback).
    """
    left = n_iterations - first_iteration
    if chunk < 1 or left % chunk:
        raise ValueError(
            f"chunk {chunk} does not divide the {left} iterations from {first_iteration} to {n_iterations}"
        )
    if fetch is None:
        import jax

        fetch = jax.device_get
    n_calls = left // chunk
    if on_start is not None:
        on_start(first_iteration)
    parts = []
    loop_started = time.perf_counter()
    for index in range(n_calls):
        started = time.perf_counter()
        before = first_iteration + index * chunk
        state, metrics = step(state)
        metrics = fetch(metrics)
        if guard is not None:
            bad = guard(metrics, before)
            if bad is not None:
                raise DivergenceError(bad[1])
        parts.append(metrics)
        done = Chunk(index, n_calls, before, before + chunk, state, metrics, started, loop_started)
        for callback in on_chunk:
            callback(done)
    joined = (
        {k: np.concatenate([np.asarray(p[k]) for p in parts], axis=iteration_axis) for k in parts[0]} if parts else {}
    )
    return state, joined, time.perf_counter() - loop_started
