"""Helpers shared by the test files: strict JSON, and the command-line runs several files share."""

import json
import os
import subprocess
import sys
from types import SimpleNamespace

import pytest

# Measured seconds of the heaviest files (junit, `pytest -n 2 --dist loadfile`, 2 cores, 2026-12-22); the rest take
# under 30 s each. Heaviest first: with `--dist loadfile` each file goes whole to the next free worker, and xdist's
# default order (most tests first) would start these few-test files last, leaving one worker alone at the end.
HEAVY_FILES = {
    "test_benchmarks_quick.py": 536,
    "test_experiments.py": 482,
    "test_resume_stages.py": 412,
    "test_robust_airl.py": 350,
    "test_reliability.py": 291,
    "test_train.py": 176,
    "test_sweep.py": 139,
    "test_signals.py": 138,
    "test_tracks_pipeline.py": 91,
    "test_policy_step.py": 90,
    "test_tracks_job.py": 86,
    "test_envs.py": 74,
    "test_batch.py": 69,
    "test_knn.py": 63,
    "test_reward_from.py": 60,
    "test_pinned_cell.py": 55,
    "test_concurrency.py": 54,
    "test_vmap_loop.py": 51,
    "test_cli.py": 43,
    "test_loop.py": 40,
}

# The `slow` tier: every test that took 30 s or more in that run (train real policies, start several
# processes or compile whole benchmarks), by file and function (all its parameters). The README's test
# command leaves them out (`-m "not slow"`, within 12 minutes on 2 cores); `.ci/run` runs them after it
# (`-m slow`), so every bug they catch is still caught before anything lands. Two tests of 30 s or more stay
# in the fast tier on purpose: the cell pinned bit for bit, and the smallest PS-AIRL learning test.
SLOW = {
    "test_batch.py": {"test_a_run_alone_and_inside_a_batch_of_worker_processes_gets_the_same_result"},
    "test_benchmarks_quick.py": {"test_quick_run_writes_the_fields_the_tables_read"},
    "test_compile_cache.py": {  # 19-27 s each alone: three whole runs of the command
        "test_run_compiles_into_the_cache_by_default_and_a_second_run_compiles_nothing",
        "test_run_with_an_unwritable_cache_warns_once_and_succeeds",
        "test_run_with_no_compile_cache_writes_no_cache",
    },
    "test_concurrency.py": {
        "test_runs_started_at_once_in_one_folder_train_the_expert_once_and_match_runs_made_one_after_another"
    },
    "test_experiments.py": {
        "test_a_large_swarm_uses_the_grid_search_and_reports_its_wall_time",
        "test_grid_run_metrics_retrains_one_grid_run_and_writes_its_diagnostics",
        "test_reward_recovery_retrains_on_the_learned_reward_and_scores_agreement",
        "test_reward_transfer_writes_one_row_per_size_and_density_and_renders_them_all",
        "test_reward_transfer_on_rendezvous_scores_the_learned_reward_against_ppo_on_the_true_one",
        "test_the_learned_reward_trainer_trains_on_the_learned_reward_not_the_true_one",
        "test_the_paper_grid_writes_cells_tables_and_figures_and_resumes",
        "test_transfer_scores_the_learned_policy_at_other_swarm_sizes",
    },
    "test_policy_step.py": {
        "test_a_half_step_moves_the_policy_half_as_far_and_leaves_the_value_update_alone",
        "test_adam_through_freeze_lets_the_moments_follow_the_frozen_policys_gradients",
    },
    "test_reliability.py": {
        "test_a_killed_run_resumes_from_its_last_checkpoint_to_the_same_final_parameters",
        "test_a_write_failing_inside_orbax_is_one_line_naming_the_cause_and_resume_gives_the_same_results",
        "test_resume_with_every_checkpoint_of_both_learners_damaged_starts_them_over_to_the_same_results",
        "test_two_identical_runs_give_bitwise_identical_parameters_and_results",
    },
    "test_resume_stages.py": {
        "test_a_failure_mid_run_exits_1_with_a_log_and_resumes_to_the_same_results",
        "test_a_run_ended_abruptly_in_any_stage_resumes_to_the_same_results",
        "test_a_run_ended_during_expert_training_resumes_to_the_same_results",
    },
    "test_reward_from.py": {
        "test_reward_from_trains_on_the_learned_g_at_another_size_and_density_and_writes_the_usual_files"
    },
    "test_robust_airl.py": {
        "test_bc_warm_start_starts_ps_airl_at_the_score_of_behavioural_cloning",
        "test_ppo_is_trained_on_f_minus_log_pi_of_the_transitions_it_collected",
        "test_short_ps_airl_on_vicsek_n20_recovers_through_its_reward_on_three_seeds",
    },
    "test_signals.py": {
        "test_sigterm_from_outside_during_ps_airl_keeps_the_last_checkpoint_and_resume_gives_the_same_results",
        "test_sigterm_in_a_stage_prints_one_line_exits_143_and_resume_gives_the_same_results",
    },
    "test_sweep.py": {
        "test_the_command_shards_over_two_devices_and_matches_the_unsharded_sweep",
        "test_the_memory_guard_splits_the_batch_into_chunks",
    },
    "test_tracks_job.py": {"test_sixty_animals_with_missing_detections_run_end_to_end_over_two_seeds"},
    "test_tracks_pipeline.py": {"test_a_tiny_end_to_end_run_writes_the_comparison"},
    "test_tracks_reward_from.py": {  # 140 s together: they share one tiny tracks run (its fixture)
        "test_another_group_size_trains_on_the_fish_reward_and_reports_statistics_without_distances",
        "test_the_recorded_group_size_is_scored_by_its_distance_to_the_held_out_recording",
        "test_mismatched_inputs_for_a_tracks_source_are_refused",
    },
    "test_tracks_scaling.py": {"test_a_quick_cell_scores_every_method_and_the_generating_rule_then_is_skipped"},
    "test_train.py": {
        "test_short_rendezvous_ps_ppo_training_beats_the_random_policy_by_a_clear_margin",
        "test_vmap_over_two_keys_equals_two_single_runs",
    },
    "test_vmap_loop.py": {"test_the_sweep_and_train_many_give_bit_identical_metrics_for_the_same_keys"},
}


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(config, items):
    """Mark the SLOW tests; the heaviest files first (HEAVY_FILES), each file's tests in their own order."""
    cost, seen = {}, set()
    for item in items:
        cost.setdefault(item.path, HEAVY_FILES.get(item.path.name, 0))
        name = getattr(item, "originalname", item.name)
        if name in SLOW.get(item.path.name, ()):
            item.add_marker(pytest.mark.slow)
            seen.add((item.path.name, name))
    collected = {item.path.name for item in items}
    stale = [f"{f}::{n}" for f, names in SLOW.items() if f in collected for n in names if (f, n) not in seen]
    if stale and not config.getoption("keyword") and not any("::" in a for a in config.args):
        raise pytest.UsageError("tests/conftest.py SLOW names tests that do not exist: " + ", ".join(stale))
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
    and determinism tests would catch it if it were not. $PSAIRL_XLA_CACHE names it too, so the commands, which
    turn the cache on by default (psairl_jax.compile_cache), never write into the user's ~/.cache."""
    from psairl_jax import compile_cache

    cache = _session_root(tmp_path_factory) / "xla_cache"
    cache.mkdir(exist_ok=True)
    os.environ["PSAIRL_XLA_CACHE"] = str(cache)
    # the commands' own settings (every program cached, jax's size bound and lock), so the tests, the
    # workers and the command-line children write one kind of entry; the next compile opens this cache
    assert compile_cache.enable(str(cache)) == str(cache)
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
