"""The engine's one host loop (`engine.host.host_loop`) on fake steps (no training): how many calls
it makes, what each callback is given and in which order, the divergence guard of one run and of a
batch, and the two loops built on it (`loop.history_rows`, `vmapped.train_chunks`)."""

import re

import numpy as np
import pytest

from psairl_jax.engine import vmapped
from psairl_jax.engine.host import (
    Chunk,
    DivergenceError,
    batch_divergence,
    batch_guard,
    host_loop,
    run_guard,
)
from psairl_jax.engine.loop import history_rows


def counting_step(chunk: int, bad: dict | None = None, runs: int | None = None):
    """A fake step of `chunk` iterations: its state is the iteration count; metrics {"finite": bool,
    "policy_loss": float32} of one run [C] (runs None) or of `runs` runs [runs, C], the loss of
    iteration i (1-based) being i (+ 100 * run). bad {(run, iteration): "nan" | "flag"} makes that
    entry non-finite. Returns (step, calls: the states it was called with)."""
    calls = []

    def step(state):
        calls.append(state)
        its = np.arange(state + 1, state + chunk + 1)
        loss = np.stack([its + 100.0 * b for b in range(runs or 1)]).astype(np.float32)
        finite = np.ones(loss.shape, bool)
        for (b, it), kind in (bad or {}).items():
            if state < it <= state + chunk:
                if kind == "nan":
                    loss[b, it - state - 1] = np.nan
                else:
                    finite[b, it - state - 1] = False
        metrics = {"finite": finite, "policy_loss": loss}
        if runs is None:
            metrics = {k: v[0] for k, v in metrics.items()}
        return state + chunk, metrics

    return step, calls


def test_the_loop_calls_the_step_once_per_chunk_and_the_callbacks_in_order_with_each_chunk():
    step, calls = counting_step(2)
    events = []
    fetched = []

    def fetch(m):
        fetched.append(sorted(m))
        return m

    state, metrics, seconds = host_loop(
        step,
        0,
        n_iterations=6,
        chunk=2,
        fetch=fetch,
        on_start=lambda it: events.append(("start", it)),
        on_chunk=[
            lambda c: events.append(("a", c.index, c.n_calls, c.first_iteration, c.iteration, c.state)),
            lambda c: events.append(("b", c.index, list(c.metrics["policy_loss"]))),
        ],
    )
    assert calls == [0, 2, 4] and state == 6  # three calls of 2 iterations
    assert fetched == [["finite", "policy_loss"]] * 3  # every chunk's metrics fetched once
    assert events == [
        ("start", 0),
        ("a", 0, 3, 0, 2, 2),
        ("b", 0, [1.0, 2.0]),
        ("a", 1, 3, 2, 4, 4),
        ("b", 1, [3.0, 4.0]),
        ("a", 2, 3, 4, 6, 6),
        ("b", 2, [5.0, 6.0]),
    ]
    np.testing.assert_array_equal(metrics["policy_loss"], [1, 2, 3, 4, 5, 6])
    assert metrics["finite"].shape == (6,) and seconds >= 0


def test_a_resumed_loop_starts_at_its_iteration_and_a_finished_one_calls_nothing():
    step, calls = counting_step(2)
    seen = []
    state, metrics, _ = host_loop(
        step, 4, n_iterations=8, chunk=2, first_iteration=4, on_start=seen.append, on_chunk=[seen.append]
    )
    assert calls == [4, 6] and state == 8
    assert seen[0] == 4 and [(c.first_iteration, c.iteration) for c in seen[1:]] == [(4, 6), (6, 8)]
    assert all(isinstance(c, Chunk) and c.started >= c.loop_started for c in seen[1:])
    np.testing.assert_array_equal(metrics["policy_loss"], [5, 6, 7, 8])

    step, calls = counting_step(2)
    seen.clear()
    state, metrics, _ = host_loop(step, 8, n_iterations=8, chunk=2, first_iteration=8, on_chunk=[seen.append])
    assert calls == [] and seen == [] and metrics == {} and state == 8


def test_a_chunk_that_does_not_divide_the_iterations_left_is_refused():
    step, calls = counting_step(4)
    with pytest.raises(ValueError, match=r"chunk 4 does not divide the 6 iterations from 0 to 6"):
        host_loop(step, 0, n_iterations=6, chunk=4)
    with pytest.raises(ValueError, match=r"chunk 2 does not divide the 5 iterations from 3 to 8"):
        host_loop(step, 3, n_iterations=8, chunk=2, first_iteration=3)
    assert calls == []


def test_a_non_finite_metric_in_the_second_chunk_stops_the_loop_naming_the_iteration():
    step, calls = counting_step(2, bad={(0, 4): "nan"})  # iteration 4: the second of chunk 2 (iterations 3, 4)
    seen = []
    with pytest.raises(DivergenceError, match=r"^training diverged: non-finite policy_loss at iteration 4 of 6$"):
        host_loop(step, 0, n_iterations=6, chunk=2, guard=run_guard(6), on_chunk=[seen.append])
    assert calls == [0, 2]  # no third call
    assert [c.iteration for c in seen] == [2]  # the diverged chunk reaches no callback


def test_the_run_guard_names_its_label_and_a_lowered_finite_flag_as_the_parameters():
    step, _ = counting_step(3, bad={(0, 5): "flag"})
    with pytest.raises(
        DivergenceError,
        match=r"^training diverged \(run 3 of the batch\): non-finite parameters or rewards at iteration 5 of 9$",
    ):
        host_loop(step, 0, n_iterations=9, chunk=3, guard=run_guard(9, " (run 3 of the batch)"))


def test_without_a_guard_a_non_finite_run_trains_to_the_end():
    step, calls = counting_step(2, bad={(0, 1): "nan"})
    _, metrics, _ = host_loop(step, 0, n_iterations=4, chunk=2)
    assert calls == [0, 2] and np.isnan(metrics["policy_loss"][0]) and np.isfinite(metrics["policy_loss"][1:]).all()


def test_the_batch_guard_names_the_run_that_went_wrong_first_and_ignores_padding_rows():
    # three rows, the third padding (n_runs 2): it goes wrong at iteration 1, which must not count;
    # run 1 goes wrong at iteration 3 (chunk 2), run 0 at iteration 4: run 1 (first_run 10 + 1) is named
    bad = {(2, 1): "nan", (1, 3): "flag", (0, 4): "nan"}
    step, calls = counting_step(2, bad=bad, runs=3)
    seen = []
    with pytest.raises(
        DivergenceError,
        match=r"^training diverged \(run 11 of the batch\): non-finite parameters or rewards at iteration 3 of 4$",
    ):
        host_loop(
            step,
            0,
            n_iterations=4,
            chunk=2,
            guard=batch_guard(4, n_runs=2, first_run=10),
            on_chunk=[seen.append],
            iteration_axis=1,
        )
    assert calls == [0, 2] and [c.iteration for c in seen] == [2]
    # n_runs None: every row is a run, so the third row's iteration 1 stops the first chunk
    step, calls = counting_step(2, bad=bad, runs=3)
    with pytest.raises(DivergenceError, match=r"\(run 2 of the batch\): non-finite policy_loss at iteration 1 of 4"):
        host_loop(step, 0, n_iterations=4, chunk=2, guard=batch_guard(4), iteration_axis=1)
    assert calls == [0]


def test_batch_divergence_breaks_a_tie_by_the_lowest_run():
    loss = np.zeros((3, 2), np.float32)
    loss[2, 0] = loss[1, 0] = np.inf
    metrics = {"finite": np.ones((3, 2), bool), "policy_loss": loss}
    assert batch_divergence(metrics, 6, 8, 3) == (
        7,
        "training diverged (run 1 of the batch): non-finite policy_loss at iteration 7 of 8",
    )
    assert batch_divergence(metrics, 6, 8, 1) is None  # rows 1 and 2 are padding


def test_a_batch_joins_its_chunks_on_the_iteration_axis():
    step, _ = counting_step(2, runs=2)
    state, metrics, _ = host_loop(step, 0, n_iterations=4, chunk=2, guard=batch_guard(4), iteration_axis=1)
    np.testing.assert_array_equal(metrics["policy_loss"], [[1, 2, 3, 4], [101, 102, 103, 104]])
    assert state == 4 and metrics["finite"].shape == (2, 4)


def test_history_rows_give_one_row_per_iteration_with_its_agent_steps_and_known_metrics():
    metrics = {"finite": np.array([True, True]), "policy_loss": np.float32([0.5, 0.25]), "other": np.zeros(2)}
    assert history_rows(metrics, 4, 6, 30) == [
        {"iteration": 5, "agent_steps": 150, "policy_loss": 0.5},
        {"iteration": 6, "agent_steps": 180, "policy_loss": 0.25},
    ]


def test_train_chunks_runs_the_batched_step_through_the_loop_with_progress_lines_over_the_runs_only():
    """Three calls, every=2: lines after the second and the last; the mean return is over the two
    runs, not the padding row (its return 1000 would show)."""
    calls = []

    def step(state, offset):
        calls.append((state, offset))
        its = np.arange(state + 1, state + 3, dtype=np.float32)
        ret = np.stack([its, 3 * its, np.full(2, 1000.0, np.float32)])  # run 0, run 1, padding
        return state + 2, {"finite": np.ones((3, 2), bool), "mean_return": ret, "policy_loss": ret + offset}

    lines = []
    state, metrics, _ = vmapped.train_chunks(
        step,
        0,
        (0.5,),
        n_iterations=6,
        chunk=2,
        names=("finite", "mean_return"),
        n_runs=2,
        log=lines.append,
        desc="t",
        where="chunk 1/1: ",
        every=2,
    )
    assert calls == [(0, 0.5), (2, 0.5), (4, 0.5)] and state == 6
    assert sorted(metrics) == ["finite", "mean_return"] and metrics["mean_return"].shape == (3, 6)
    # iteration 4: runs' returns 4 and 12, mean 8; iteration 6: 6 and 18, mean 12
    assert len(lines) == 2
    assert re.fullmatch(r"\[t\]   chunk 1/1: iteration 4/6, \d+ s, mean training return 8\.00", lines[0])
    assert re.fullmatch(r"\[t\]   chunk 1/1: iteration 6/6, \d+ s, mean training return 12\.00", lines[1])


def test_check_batch_raises_what_the_batch_guard_names():
    finite = np.ones((2, 2), bool)
    finite[1, 1] = False
    metrics = {"finite": finite, "policy_loss": np.zeros((2, 2), np.float32)}
    with pytest.raises(
        DivergenceError,
        match=r"^training diverged \(run 1 of the batch\): non-finite parameters or rewards at iteration 4 of 4$",
    ):
        vmapped.check_batch(metrics, 2, 4, 2)
    vmapped.check_batch(metrics, 2, 4, 1)  # run 1 is padding: nothing raised
