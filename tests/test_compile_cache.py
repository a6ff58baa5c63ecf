"""The persistent compilation cache (psairl_jax.compile_cache): on by default in run and sweep, off with
--no-compile-cache, a second run of the same shapes served from it, an unusable directory only warned about.

Every child gets its own cache in tmp_path ($PSAIRL_XLA_CACHE), never the session's nor ~/.cache.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from psairl_jax import compile_cache

# Counts jax's cache events in the child, then prints them as the last line of stdout.
COUNTING = """
import json, sys
import jax.monitoring as m
counts = {"hits": 0, "writes": 0}
def on_event(name, **kw):
    if name == "/jax/compilation_cache/cache_hits":
        counts["hits"] += 1
    elif name == "/jax/compilation_cache/cache_misses":  # recorded when an entry is written
        counts["writes"] += 1
m.register_event_listener(on_event)
"""

# A tiny program of this package: the Vicsek expert's demonstrations, two episodes of 5 agents.
PROGRAM = """
import jax
from psairl_jax import compile_cache, envs
from psairl_jax.evaluate import expert_act
from psairl_jax.pipeline import collect_demos
compile_cache.use(sys.argv[1] == "on")
env, params = envs.make("vicsek", n_agents=5, n_neighbours=2, max_steps=7)
d = collect_demos(env, params, expert_act(env, params), jax.random.key(0), 2, seed=0, score=None, source="rule")
print(float(d.obs.sum()))
print(json.dumps(counts))
"""

TINY_RUN = ["--scenario", "vicsek", "--agents", "4", "--neighbours", "2", "--demos", "1", "--algos", "bc"]
TINY_RUN += ["--eval-seeds", "1", "--eval-episodes", "1", "--no-progress"]


def child_env(tmp_path, cache) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_PERSISTENT_CACHE")}
    env.update(JAX_PLATFORMS="cpu", PSAIRL_XLA_CACHE=str(cache), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return env


def entries(cache) -> set:
    return {p for p in os.listdir(cache) if p.endswith("-cache")} if os.path.isdir(cache) else set()


def program(tmp_path, cache, on: bool = True):
    """(return code, stderr, obs sum, {"hits", "writes"}) of PROGRAM in a fresh interpreter."""
    p = subprocess.run(
        [sys.executable, "-c", COUNTING + PROGRAM, "on" if on else "off"],
        capture_output=True,
        text=True,
        env=child_env(tmp_path, cache),
        timeout=300,
    )
    lines = p.stdout.splitlines()
    assert p.returncode == 0, p.stderr
    return p.returncode, p.stderr, float(lines[-2]), json.loads(lines[-1])


def test_the_directory_is_psairl_xla_cache_else_jax_s_own_else_the_user_cache_folder(tmp_path):
    home = os.path.expanduser("~")
    assert compile_cache.directory({}) == os.path.join(home, ".cache", "psairl_jax", "xla")
    assert compile_cache.directory({"XDG_CACHE_HOME": "/x"}) == os.path.join("/x", "psairl_jax", "xla")
    both = {"XDG_CACHE_HOME": "/x", "JAX_COMPILATION_CACHE_DIR": "/j"}
    assert compile_cache.directory(both) == "/j"
    assert compile_cache.directory({**both, "PSAIRL_XLA_CACHE": "/p"}) == "/p"


def test_a_process_split_into_several_host_devices_compiles_into_a_directory_of_its_own():
    # jax leaves --xla_force_host_platform_device_count out of its cache key: a sweep child run with it
    # must not share entries with one-device processes (a resumed run once differed in the last bits)
    two = {"PSAIRL_XLA_CACHE": "/p", "XLA_FLAGS": "--xla_cpu_foo=1 --xla_force_host_platform_device_count=2"}
    assert compile_cache.directory(two) == os.path.join("/p", "devices2")
    assert compile_cache.directory({**two, "PSAIRL_XLA_CACHE": "/p/devices2"}) == os.path.join("/p", "devices2")
    one = {"PSAIRL_XLA_CACHE": "/p", "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    assert compile_cache.directory(one) == "/p"
    assert compile_cache.directory({"PSAIRL_XLA_CACHE": "/p", "XLA_FLAGS": "--xla_cpu_foo=1"}) == "/p"


def test_a_second_process_with_the_same_shapes_reads_every_program_from_the_cache(tmp_path):
    cache = tmp_path / "cache"
    _, _, first_sum, first = program(tmp_path, cache)
    written = entries(cache)
    assert first["writes"] >= 1 and len(written) == first["writes"]
    _, _, second_sum, second = program(tmp_path, cache)
    assert second["writes"] == 0 and second["hits"] >= first["writes"]  # nothing compiled anew
    assert entries(cache) == written
    assert second_sum == first_sum  # a cached executable is the same program
    assert not (tmp_path / "xdg").exists()


def test_turned_off_nothing_is_written_even_where_jax_s_own_variable_points(tmp_path):
    cache = tmp_path / "cache"
    env = dict(child_env(tmp_path, cache), JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax"))
    p = subprocess.run(
        [sys.executable, "-c", COUNTING + PROGRAM, "off"], capture_output=True, text=True, env=env, timeout=300
    )
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.splitlines()[-1]) == {"hits": 0, "writes": 0}
    assert not cache.exists() and entries(tmp_path / "jax") == set()


def test_an_unwritable_directory_gives_one_warning_line_and_the_program_runs_uncached(tmp_path):
    (tmp_path / "file").write_text("not a directory")
    rc, err, total, counts = program(tmp_path, tmp_path / "file" / "xla")
    warnings = [line for line in err.splitlines() if "compilation cache" in line]
    assert rc == 0 and counts == {"hits": 0, "writes": 0}
    assert len(warnings) == 1 and warnings[0].startswith("warning: the XLA compilation cache")
    assert str(tmp_path / "file" / "xla") in warnings[0] and "running without it" in warnings[0]
    assert total == program(tmp_path, tmp_path / "cache")[2]


def test_an_entry_that_cannot_be_read_is_compiled_again_quietly_with_the_same_result(tmp_path):
    cache = tmp_path / "cache"
    _, _, first_sum, first = program(tmp_path, cache)
    for name in entries(cache):  # what a reader meets mid-write, or after a writer was killed
        path = cache / name
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    _, err, second_sum, second = program(tmp_path, cache)
    assert second_sum == first_sum
    assert second["hits"] == 0  # every entry was refused (zlib's checksum), so compiled again
    assert "Error reading persistent compilation cache" not in err, err


def run_command(tmp_path, cache, *flags, out="run"):
    """`python -m psairl_jax.run TINY_RUN FLAGS` with jax's cache events counted: (process, counts)."""
    script = COUNTING + "from psairl_jax.run import main\nrc = main(sys.argv[1:])\nprint(json.dumps(counts))\n"
    script += "sys.exit(rc)\n"
    args = [*TINY_RUN, *flags, "--out", str(tmp_path / out)]
    p = subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        env=child_env(tmp_path, cache),
        timeout=600,
    )
    counts = json.loads(p.stdout.splitlines()[-1]) if p.returncode == 0 else None
    return p, counts


def test_run_compiles_into_the_cache_by_default_and_a_second_run_compiles_nothing(tmp_path):
    cache = tmp_path / "cache"
    p, first = run_command(tmp_path, cache, out="a")
    assert p.returncode == 0, p.stderr
    written = entries(cache)
    assert first["writes"] >= 1 and len(written) == first["writes"]
    p, second = run_command(tmp_path, cache, out="b")
    assert p.returncode == 0, p.stderr
    assert second["writes"] == 0 and second["hits"] >= len(written) and entries(cache) == written
    results = [json.loads((tmp_path / d / "results.json").read_text()) for d in ("a", "b")]
    assert results[0]["bc"] == results[1]["bc"]


def test_run_with_no_compile_cache_writes_no_cache(tmp_path):
    cache = tmp_path / "cache"
    p, counts = run_command(tmp_path, cache, "--no-compile-cache")
    assert p.returncode == 0, p.stderr
    assert counts == {"hits": 0, "writes": 0} and not cache.exists()


def test_run_with_an_unwritable_cache_warns_once_and_succeeds(tmp_path):
    (tmp_path / "file").write_text("not a directory")
    p, counts = run_command(tmp_path, tmp_path / "file" / "xla")
    assert p.returncode == 0, p.stderr
    assert [line for line in p.stderr.splitlines() if "compilation cache" in line] == [
        f"warning: the XLA compilation cache {tmp_path / 'file' / 'xla'} is not writable (Not a directory); "
        "running without it"
    ]
    assert counts == {"hits": 0, "writes": 0}


def test_the_sweep_has_the_flag_too():
    from psairl_jax.sweep.plan import build_parser

    assert build_parser().parse_args(["--scenario", "vicsek", "--out", "x", "--no-compile-cache"]).no_compile_cache
    assert not build_parser().parse_args(["--scenario", "vicsek", "--out", "x"]).no_compile_cache
