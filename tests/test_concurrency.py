"""Caches filled by several processes at once: one build, the others wait and reuse; a dead holder.

The lock logic is tested with small Python children that import only psairl_jax.cache (no jax, so
four of them start in a second), doing what `pipeline.get_expert` does: take the entry's lock, build
it aside unless it exists, publish it. One real pair of `python -m psairl_jax.run` commands started at
once in one folder, differing only in --demos, then shares the expert cache the same way.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from psairl_jax.cache import building, entry_lock, holder, lock_path, partial_path, try_claim

# A child: wait for the start signal, then fill cache entry TARGET as get_expert does (two parts,
# a pause between them, so that a reader of a half-built entry would see one part only).
CHILD = r"""
import os, sys, time
from psairl_jax.cache import building, entry_lock

target, name, go, pause = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
while not os.path.exists(go):
    time.sleep(0.01)
with entry_lock(target, f"worker {name}", log=lambda m: print(m, flush=True)):
    if not os.path.exists(target):
        with building(target) as d:
            if not os.path.exists(os.path.join(d, "part1")):
                with open(os.path.join(d, "part1"), "w") as f:
                    f.write(name)
            print("building", flush=True)
            time.sleep(pause)
            with open(os.path.join(d, "part2"), "w") as f:
                f.write(name)
        print("built", flush=True)
    parts = [open(os.path.join(target, p)).read() for p in ("part1", "part2")]
print("read", *parts, flush=True)
"""


def _start(target, name, go, pause=1.0):
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(target), name, str(go), str(pause)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_four_processes_filling_one_entry_at_once_build_it_once_and_the_others_wait_naming_the_builder(tmp_path):
    target, go = tmp_path / "experts" / "entry", tmp_path / "go"
    procs = {name: _start(target, name, go) for name in "abcd"}
    time.sleep(0.5)  # all four import and reach the start line
    go.touch()
    outs = {}
    for name, p in procs.items():
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        outs[name] = out.splitlines()
    builders = [n for n, lines in outs.items() if "built" in lines]
    assert len(builders) == 1, outs
    b = builders[0]
    # every process read the whole entry, both parts by the one builder
    assert all(lines[-1] == f"read {b} {b}" for lines in outs.values()), outs
    waited = [n for n, lines in outs.items() if n != b and any(x.startswith("[cache] waiting") for x in lines)]
    assert waited, outs  # the builder pauses a second: the others arrive while it holds the lock
    for n in waited:
        line = next(x for x in outs[n] if x.startswith("[cache] waiting"))
        assert line.startswith(f"[cache] waiting for worker {b} (pid {procs[b].pid} on ")
        assert line.endswith(f"to finish {target}")
    assert sorted(os.listdir(target)) == ["part1", "part2"]
    assert not os.path.exists(partial_path(target)) and holder(target) is None  # nothing left behind


def test_a_holder_killed_with_sigkill_frees_the_lock_and_the_next_process_finishes_its_entry(tmp_path):
    target, go = tmp_path / "entry", tmp_path / "go"
    go.touch()
    first = _start(target, "killed", go, pause=600)
    assert first.stdout.readline() == "building\n"  # holds the lock, part1 written
    second = _start(target, "next", go, pause=0)
    waiting = second.stdout.readline()
    assert waiting.startswith(f"[cache] waiting for worker killed (pid {first.pid} on "), waiting
    first.send_signal(signal.SIGKILL)
    first.wait()
    out, err = second.communicate(timeout=30)  # the target: it takes the lock over within 30 s
    assert second.returncode == 0, err
    # it continued the dead holder's build (part1 was there) and published the entry
    assert out.splitlines() == ["building", "built", "read killed next"], out


def test_a_build_that_raises_publishes_nothing_and_the_next_build_continues_it(tmp_path):
    target = tmp_path / "entry"
    with pytest.raises(RuntimeError), entry_lock(target, "test"), building(target) as d:
        (tmp_path / d / "part1").write_text("first")  # d is absolute
        raise RuntimeError("killed midway")
    assert not target.exists() and (tmp_path / ".entry.partial" / "part1").read_text() == "first"
    with entry_lock(target, "test"), building(target) as d:
        assert os.listdir(d) == ["part1"]
        (tmp_path / d / "part2").write_text("second")
    assert sorted(os.listdir(target)) == ["part1", "part2"]
    with pytest.raises(FileExistsError):
        with building(target):
            pass


def test_a_claimed_cell_is_left_to_its_claimant(tmp_path):
    cell, go = tmp_path / "cell", tmp_path / "go"
    go.touch()
    other = _start(cell, "other", go, pause=600)
    try:
        assert other.stdout.readline() == "building\n"
        with try_claim(cell, "me") as mine:
            assert mine is False
        note = json.loads(open(lock_path(cell) + ".holder").read())
        assert note["purpose"] == "worker other" and note["pid"] == other.pid
    finally:
        other.kill()
        other.wait()
    with try_claim(cell, "me") as mine:
        assert mine is True and holder(cell)["purpose"] == "me"
    assert holder(cell) is None


def test_a_sweep_into_a_folder_another_sweep_is_writing_stops_with_one_line_and_touches_nothing(tmp_path, capsys):
    from psairl_jax import sweep

    out, go = tmp_path / "o", tmp_path / "go"
    go.touch()
    other = _start(out, "sweep", go, pause=600)  # holds the claim of `out`, as a running sweep does
    try:
        assert other.stdout.readline() == "building\n"
        argv = ["--scenario", "vicsek", "--grid", "reward_scale=0.5,1", "--out", str(out), "--force"]
        assert sweep.main(argv) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: output directory {out} is being written by worker sweep")
        assert f"(pid {other.pid} on " in err[0]
        assert not out.exists()  # --force removed nothing
    finally:
        other.kill()
        other.wait()


# --- the command: runs side by side share the expert ------------------------------------------------

RUN = [
    "--scenario",
    "rendezvous",
    "--agents",
    "3",
    "--neighbours",
    "2",
    "--expert-budget",
    "4800",
    "--algos",
    "bc",
    "--eval-seeds",
    "1",
    "--eval-episodes",
    "2",
]
VOLATILE = ("timings_s", "ps_airl_agent_steps_per_s")
DEMOS = (2, 3)


def _results(out):
    r = json.loads((out / "results.json").read_text())
    return {k: v for k, v in r.items() if k not in VOLATILE}


def test_runs_started_at_once_in_one_folder_train_the_expert_once_and_match_runs_made_one_after_another(
    tmp_path, cli_env
):
    from psairl_jax.run import main

    together, alone = tmp_path / "together", tmp_path / "alone"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "psairl_jax.run", *RUN, "--demos", str(m), "--out", str(together / f"m{m}")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=cli_env,
        )
        for m in DEMOS
    ]
    errs = [p.communicate(timeout=600)[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * len(DEMOS), [e[-2000:] for e in errs]
    (entry,) = [n for n in os.listdir(together / "experts") if not n.startswith(".")]  # one entry, published
    trained = [e for e in errs if "[expert] PS-PPO on the true reward" in e]
    assert len(trained) == 1, errs  # one process trained it, the other waited or reused it
    assert all("[expert] reusing the expert cached in" in e for e in errs if e not in trained)
    rows = [json.loads(x) for x in (together / "experts" / entry / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]  # one training's rows, none twice
    for m in DEMOS:
        assert main([*RUN, "--no-progress", "--demos", str(m), "--out", str(alone / f"m{m}")]) == 0
    for m in DEMOS:
        assert _results(together / f"m{m}") == _results(alone / f"m{m}")
    assert (together / "experts" / entry / "metrics.jsonl").read_text() == (
        alone / "experts" / entry / "metrics.jsonl"
    ).read_text()
