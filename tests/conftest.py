"""Helpers shared by the test files: strict JSON, and the command-line runs several files share."""

import json
import os
import subprocess
import sys
from types import SimpleNamespace

import pytest

# Measured CPU seconds of the heaviest files (2 cores, under load, 2026-12-15); the rest take under 20 s each.
# Heaviest first: with `pytest -n 2 --dist loadfile` each file goes whole to the next free worker, and xdist's
# default order (most tests first) would start these few-test files last, leaving one worker alone at the end.
HEAVY_FILES = {
    "test_experiments.py": 410,
    "test_resume_stages.py": 280,
    "test_robust_airl.py": 230,
    "test_train.py": 130,
    "test_sweep.py": 108,
    "test_reliability.py": 80,
    "test_cli.py": 70,
    "test_tracks_job.py": 65,
    "test_tracks_pipeline.py": 64,
    "test_loop.py": 50,
    "test_envs.py": 40,
    "test_composition.py": 35,
    "test_knn.py": 30,
    "test_reward_options.py": 25,
    "test_batch.py": 100,
    "test_distributed.py": 30,
    "test_policy_step.py": 45,
    "test_vmap_loop.py": 46,
}


def pytest_collection_modifyitems(config, items):
    """The heaviest files first (HEAVY_FILES), each file's tests in their own order, the others after them."""
    cost = {}
    for item in items:
        cost.setdefault(item.path, HEAVY_FILES.get(item.path.name, 0))
    items.sort(key=lambda item: -cost[item.path])  # stable: files stay contiguous and in order


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """Under --dist loadfile, hand out the files in the collection order above instead of by test count."""
    if config.getvalue("dist") == "loadfile":
        config.option.loadscopereorder = False
    return None  # xdist's own scheduler, with that order


def _refuse(token):
    raise ValueError(f"{token} is not JSON")


def strict_json_files(root) -> list[str]:
    """Parse every JSON file under `root` with a strict parser (NaN and Infinity refused).

    JSON files are *.json, *.jsonl (each line) and the extension-less metadata files orbax writes
    into checkpoints (any text file that starts with '{' or '['). Returns the paths parsed, relative
    to root; an assertion names the first file that is not strict JSON.
    """
    parsed = []
    for directory, _, names in os.walk(root):
        for name in names:
            path = os.path.join(directory, name)
            try:
                with open(path, encoding="utf-8") as f:
                    text = f.read()
            except (UnicodeDecodeError, OSError):
                continue  # binary: arrays, images, OCDBT data
            is_jsonl = name.endswith(".jsonl")
            if not (is_jsonl or name.endswith(".json") or text.lstrip()[:1] in ("{", "[")):
                continue
            docs = [line for line in text.splitlines() if line.strip()] if is_jsonl else [text]
            for doc in docs:
                try:
                    json.loads(doc, parse_constant=_refuse)
                except ValueError as e:
                    raise AssertionError(f"{path} is not strict JSON: {e}") from None
            parsed.append(os.path.relpath(path, root))
    return sorted(parsed)


@pytest.fixture
def strict_json():
    """strict_json(root) -> the JSON files under root, each parsed strictly (see strict_json_files)."""
    return strict_json_files


# The tiny Vicsek job of the command-line tests (test_cli, test_reliability, test_resume_stages): PS-AIRL and BC,
# 4 iterations of 8 envs x 100 steps x 5 agents, one iteration per chunk and a checkpoint after each.
VICSEK_RUN = [
    "--scenario",
    "vicsek",
    "--agents",
    "5",
    "--budget",
    "16000",
    "--demos",
    "2",
    "--eval-seeds",
    "1",
    "--eval-episodes",
    "2",
    "--checkpoint-every",
    "1",
    "--no-progress",
]


def _session_root(tmp_path_factory):
    """A directory of this test session shared by its pytest-xdist workers (each has its own basetemp below it)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session", autouse=True)
def xla_cache(tmp_path_factory):
    """One persistent XLA compilation cache for the whole session: the tests' own compiles, every worker's, and the
    command-line children's (cli_env), so a program built twice (a fresh Trainer, a resumed run, another file's
    identical job) compiles once. A cached executable is the same program; the bitwise comparisons of the resume
    and determinism tests would catch it if it were not."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    cache = _session_root(tmp_path_factory) / "xla_cache"
    cache.mkdir(exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    compilation_cache.reset_cache()  # in case something compiled before: the next compile opens this cache
    return cache


@pytest.fixture(scope="session")
def cli_env(xla_cache):
    """The environment of `python -m psairl_jax.run` children: CPU, and the session's XLA compilation cache."""
    return dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        JAX_COMPILATION_CACHE_DIR=str(xla_cache),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
        JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1",
    )


@pytest.fixture(scope="session")
def command(cli_env):
    """command(*args, timeout=600) -> CompletedProcess of `python -m psairl_jax.run ARGS` (text, captured)."""

    def run(*args, timeout=600):
        return subprocess.run(
            [sys.executable, "-m", "psairl_jax.run", *args],
            capture_output=True,
            text=True,
            env=cli_env,
            timeout=timeout,
        )

    return run


@pytest.fixture(scope="session")
def vicsek_run(command, tmp_path_factory):
    """One uninterrupted run of VICSEK_RUN, shared read-only by the files that need a finished run:
    .args (the flags, without --out), .out (its directory), .stdout and .stderr of the command."""
    out = tmp_path_factory.mktemp("vicsek_run") / "run"
    proc = command(*VICSEK_RUN, "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return SimpleNamespace(args=list(VICSEK_RUN), out=out, stdout=proc.stdout, stderr=proc.stderr)
