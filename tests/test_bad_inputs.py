"""Bad input to `python -m psairl_jax.run`: one sentence on stderr, exit status 2, nothing written.

Most cases call `psairl_jax.run.main` in-process (no training is reachable: the pipeline entry points
are replaced by functions that fail the test), and a few run the command as a subprocess to show
that the real process prints no traceback either. The parametrised list below is the count of
distinct bad inputs reported in the README (BAD_INPUT_COUNT). The last tests show the other side:
a failure during the run is not bad input (exit status 1 and a log, not 2).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from psairl_jax import demos as demos_io
from psairl_jax import run as cli
from psairl_jax.envs import make, param_dict
from psairl_jax.pipeline import JobConfig

N, K, M, T = 5, 10, 2, 3  # agents, neighbours, episodes and steps of the test demonstrations
BASE = ["--scenario", "vicsek", "--agents", str(N), "--no-progress"]


def _arrays(d: int) -> dict:
    rng = np.random.default_rng(0)
    return {
        "obs": rng.normal(size=(M, T, N, d)).astype(np.float32),
        "actions": rng.normal(size=(M, T, N, 2)).astype(np.float32),
        "next_obs": rng.normal(size=(M, T, N, d)).astype(np.float32),
        "states": rng.normal(size=(M, T, N, 4)).astype(np.float32),
        "truncated": np.zeros((M, T), bool),
    }


def _write_npz(path, *, drop=(), meta_changes=None, **array_changes):
    """A demonstrations archive for vicsek with N agents and K neighbours, optionally broken."""
    env, params = make("vicsek", n_agents=N, n_neighbours=K)
    d = env.obs_size
    arrays = {**_arrays(d), **array_changes}
    meta = demos_io.make_meta("vicsek", N, K, d, param_dict(params), 0, None, "test")
    meta.update(meta_changes or {})
    arrays = {k: v for k, v in arrays.items() if k not in drop}
    np.savez(path, **arrays, meta=np.array(json.dumps(meta)))
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Input files, good and bad, shared by the cases ({name} placeholders in their argv)."""
    root = tmp_path_factory.mktemp("inputs")
    f = {"dir": str(root)}

    def put(name, content):
        path = root / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content if isinstance(content, str) else json.dumps(content))
        f[name.split(".")[0]] = str(path)

    good = _write_npz(root / "good.npz")
    f["good"] = str(good)
    f["adir"] = str(root / "adir")
    os.mkdir(f["adir"])
    raw = good.read_bytes()
    put("truncated.npz", raw[: len(raw) // 2])
    put("text.npz", "these are not demonstrations\n")
    f["no_states"] = str(_write_npz(root / "no_states.npz", drop=("states",)))
    f["future"] = str(_write_npz(root / "future.npz", meta_changes={"format_version": demos_io.FORMAT_VERSION + 1}))
    nan_obs = _arrays(make("vicsek", n_agents=N, n_neighbours=K)[0].obs_size)["obs"]
    nan_obs[0, 1, 2, 3] = np.nan
    f["nan"] = str(_write_npz(root / "nan.npz", obs=nan_obs))
    f["pickled"] = str(_write_npz(root / "pickled.npz", truncated=np.array([[{"os": "system"}] * T] * M, object)))
    f["rendezvous"] = str(_write_npz(root / "rendezvous.npz", meta_changes={"scenario": "rendezvous"}))
    other = dict(param_dict(make("vicsek")[1]), noise=0.6)
    f["other_env"] = str(_write_npz(root / "other_env.npz", meta_changes={"env_params": other}))
    f["fifo"] = str(root / "fifo.npz")
    os.mkfifo(f["fifo"])  # opening it would block: it must be refused before that
    put("not_json.json", "{'job': {'agents': 5}}")
    put("binary.json", b"\xff\xfe\x00garbage")
    put("list.json", "[1, 2, 3]")
    put("tracks_text.npy", "frame,id,x,y\n")
    put("tracks_bad.csv", "when,who\n1,a\n")
    put("tracks_nan.csv", "frame,id,x,y\n0,a,1.0,2.0\n1,a,zzz,2.0\n")
    put("tracks_no_fps.csv", "frame,id,x,y\n0,a,1.0,2.0\n1,a,1.5,2.0\n0,b,3.0,2.0\n1,b,3.5,2.5\n")
    put("afile", "not a directory\n")
    return f


def _config(files, name, data):
    path = os.path.join(files["dir"], f"cfg_{name}.json")
    with open(path, "w") as fh:
        fh.write(data if isinstance(data, str) else json.dumps(data))
    return path


def cfg(**sections):
    """A --config case: the JSON object to write."""
    return ("config", sections)


# (id, extra argv with {placeholders} or a cfg(...) object, fragment expected in the message)
CASES = [
    # flags: types, ranges and names
    ("agents-1", ["--agents", "1"], "--agents must be at least 2"),
    ("agents-not-int", ["--agents", "ten"], "invalid int value"),
    ("neighbours-0", ["--neighbours", "0"], "--neighbours must be at least 1"),
    ("demos-0", ["--demos", "0"], "--demos must be at least 1"),
    ("seed-negative", ["--seed", "-1"], "--seed must be at least 0"),
    ("seed-too-big", ["--seed", str(2**32)], "--seed must be at most"),
    ("budget-0", ["--budget", "0"], "--budget must be at least 1"),
    ("budget-float", ["--budget", "1e6"], "invalid int value"),
    ("budget-too-many-iterations", ["--budget", str(10**17)], "iterations, more than"),
    ("expert-budget-0", ["--expert-budget", "0"], "--expert-budget must be at least 1"),
    ("eval-seeds-0", ["--eval-seeds", "0"], "--eval-seeds must be at least 1"),
    ("eval-episodes-0", ["--eval-episodes", "0"], "--eval-episodes must be at least 1"),
    ("checkpoint-every-0", ["--checkpoint-every", "0"], "--checkpoint-every must be at least 1"),
    ("checkpoint-every-not-int", ["--checkpoint-every", "1.5"], "invalid int value"),
    ("unknown-scenario", ["--scenario", "flocking"], "choose one of rendezvous, vicsek, tracks"),
    ("unknown-algorithm", ["--algos", "ps-airl,gail"], "gail"),
    ("no-algorithm", ["--algos", ","], "choose from ps-airl, bc"),
    ("algo-not-expert", ["--algo", "bc"], "--algo accepts only 'expert'"),
    ("expert-without-ppo-expert", ["--algo", "expert"], "only the rendezvous scenario"),
    (
        "expert-with-demos-file",
        ["--scenario", "rendezvous", "--algo", "expert", "--demos-file", "{good}"],
        "not used by --algo expert",
    ),
    ("unknown-flag", ["--agnets", "5"], "unrecognized arguments"),
    ("missing-value", ["--agents"], "expected one argument"),
    ("data-without-tracks", ["--data", "{good}"], "only by --scenario tracks"),
    (
        "demos-file-with-tracks",
        ["--scenario", "tracks", "--demos-file", "{good}", "--data", "{good}"],
        "cannot be used",
    ),
    # output directory
    ("resume-and-force", ["--resume", "--force"], "contradict"),
    ("resume-nothing", ["--resume", "--out", "{dir}/never_created"], "nothing to resume"),
    ("out-is-a-file", ["--out", "{afile}"], "not a directory"),
    ("expert-dir-is-a-file", ["--scenario", "rendezvous", "--expert-dir", "{afile}"], "not a directory"),
    # --config files
    ("config-missing", ["--config", "{dir}/absent.json"], "does not exist"),
    ("config-directory", ["--config", "{adir}"], "not a regular file"),
    ("config-not-json", ["--config", "{not_json}"], "not valid JSON"),
    ("config-not-utf8", ["--config", "{binary}"], "not valid JSON"),
    ("config-a-list", ["--config", "{list}"], "must be a JSON object"),
    ("config-unknown-section", cfg(job={}, ppo={"lr": 1e-3}), "unknown key(s) 'ppo'"),
    ("config-section-not-object", cfg(job=[1]), "'job' must be a JSON object"),
    ("config-unknown-job-field", cfg(job={"agent": 5}), "unknown job field(s) agent"),
    ("config-unknown-training-field", cfg(ps_airl={"learning_rate": 1e-3}), "unknown training setting(s)"),
    ("config-fixed-training-field", cfg(ps_airl={"n_neighbours": 3}), "n_neighbours"),
    ("config-agents-string", cfg(job={"agents": "ten"}), "must be an integer"),
    ("config-agents-1", cfg(job={"agents": 1}), "must be at least 2"),
    ("config-seed-bool", cfg(job={"seed": True}), "must be an integer"),
    ("config-algos-unknown", cfg(job={"algos": ["gail"]}), "unknown algorithm(s) gail"),
    ("config-algos-not-list", cfg(job={"algos": 3}), "list of algorithm names"),
    ("config-eval-deterministic-string", cfg(job={"eval_deterministic": "yes"}), "true or false"),
    ("config-checkpoint-every-0", cfg(job={"checkpoint_every": 0}), "must be at least 1"),
    ("config-budget-negative", cfg(job={"budget": -5}), "must be at least 1"),
    ("config-demos-file-number", cfg(job={"demos_file": 3}), "must be a path"),
    ("config-other-scenario", cfg(job={"scenario": "rendezvous"}), "is for scenario 'rendezvous'"),
    ("config-airl-overrides-not-object", cfg(job={"airl_overrides": 3}), "must be an object"),
    ("config-gamma-1.5", cfg(ps_airl={"gamma": 1.5}), "gamma must be <= 1"),
    ("config-lam-negative", cfg(ps_airl={"lam": -0.1}), "lam must be > 0"),
    ("config-lr-negative", cfg(ps_airl={"lr": -1e-3}), "lr must be > 0"),
    ("config-lr-zero", cfg(ps_airl={"lr": 0}), "lr must be > 0"),
    ("config-lr-1e6", cfg(ps_airl={"lr": 1e6}), "lr must be < 1"),
    ("config-lr-string", cfg(ps_airl={"lr": "fast"}), "must be a finite number"),
    ("config-lr-nan", ("config-text", '{"ps_airl": {"lr": NaN}}'), "must be a finite number"),
    ("config-disc-lr-infinite", ("config-text", '{"ps_airl": {"disc_lr": Infinity}}'), "must be a finite number"),
    ("config-reward-scale-overflows-float32", cfg(ps_airl={"reward_scale": 1e300}), "float32 range"),
    ("config-reward-scale-negative", cfg(ps_airl={"reward_scale": -1}), "reward_scale must be >= 0"),
    ("config-clip-eps-1.5", cfg(ps_airl={"clip_eps": 1.5}), "clip_eps must be < 1"),
    ("config-max-grad-norm-0", cfg(ps_airl={"max_grad_norm": 0}), "max_grad_norm must be > 0"),
    ("config-ent-coef-negative", cfg(ps_airl={"ent_coef": -0.01}), "ent_coef must be >= 0"),
    ("config-minibatches-do-not-divide", cfg(ps_airl={"n_minibatches": 7}), "does not split into 7 minibatches"),
    ("config-n-envs-0", cfg(ps_airl={"n_envs": 0}), "must be at least 1"),
    ("config-n-steps-fraction", cfg(ps_airl={"n_steps": 2.5}), "must be an integer"),
    ("config-n-iterations-0", cfg(ps_airl={"n_iterations": 0}), "must be at least 1"),
    ("config-disc-batch-0", cfg(ps_airl={"disc_batch": 0}), "must be at least 1"),
    ("config-hidden-zero-width", cfg(ps_airl={"hidden": [64, 0]}), "hidden[1] must be at least 1"),
    ("config-hidden-not-list", cfg(ps_airl={"hidden": "64"}), "list of layer widths"),
    ("config-normalize-obs-string", cfg(ps_airl={"normalize_obs": "yes"}), "true or false"),
    ("config-init-log-std-string", cfg(ps_airl={"init_log_std": "-1"}), "must be a finite number"),
    ("config-env-unknown-setting", cfg(ps_airl={"env_overrides": {"gravity": 9.8}}), "gravity"),
    ("config-env-fixed-setting", cfg(ps_airl={"env_overrides": {"n_agents": 7}}), "n_agents"),
    ("config-env-not-object", cfg(ps_airl={"env_overrides": 3}), "object of environment settings"),
    ("config-env-radius-0", cfg(ps_airl={"env_overrides": {"radius": 0}}), "radius must be a finite number > 0"),
    ("config-env-noise-negative", cfg(ps_airl={"env_overrides": {"noise": -0.1}}), "noise must be a finite number"),
    ("config-env-dt-string", cfg(ps_airl={"env_overrides": {"dt": "fast"}}), "must be a finite number"),
    ("config-env-max-steps-0", cfg(ps_airl={"env_overrides": {"max_steps": 0}}), "max_steps must be at least 1"),
    ("config-env-neighbour-method", cfg(ps_airl={"env_overrides": {"neighbour_method": 3}}), "must be a string"),
    # --demos-file
    ("demos-missing", ["--demos-file", "{dir}/absent.npz"], "does not exist"),
    ("demos-directory", ["--demos-file", "{adir}"], "is a directory"),
    ("demos-truncated", ["--demos-file", "{truncated}"], "corrupt or truncated"),
    ("demos-not-an-archive", ["--demos-file", "{text}"], "not an .npz archive"),
    ("demos-wrong-schema", ["--demos-file", "{no_states}"], "missing 'states'"),
    ("demos-wrong-version", ["--demos-file", "{future}"], "but this version of psairl_jax reads versions 1 to"),
    ("demos-nan", ["--demos-file", "{nan}"], "NaN"),
    ("demos-pickled", ["--demos-file", "{pickled}"], "pickled object array"),
    ("demos-other-n", ["--demos-file", "{good}", "--agents", "6"], "n_agents=5 but 6 is expected"),
    ("demos-other-k", ["--demos-file", "{good}", "--neighbours", "3"], "n_neighbours=10 but 3 is expected"),
    ("demos-other-scenario", ["--demos-file", "{rendezvous}"], "scenario='rendezvous' but 'vicsek'"),
    ("demos-too-few-episodes", ["--demos-file", "{good}", "--demos", "3"], "holds 2 episodes"),
    ("demos-other-env-params", ["--demos-file", "{other_env}"], "noise 0.6 in the file but 0.3 in this run"),
    ("demos-not-a-regular-file", ["--demos-file", "{fifo}"], "not a regular file"),
    ("accept-env-mismatch-without-demos-file", ["--accept-env-mismatch"], "applies only to a --demos-file"),
    # --data for --scenario tracks
    ("tracks-without-data", ["--scenario", "tracks"], "needs --data"),
    ("tracks-data-missing", ["--scenario", "tracks", "--data", "{dir}/absent.csv"], "does not exist"),
    ("tracks-data-directory", ["--scenario", "tracks", "--data", "{adir}"], "not a regular file"),
    ("tracks-data-npy-not-npy", ["--scenario", "tracks", "--data", "{tracks_text}"], "not a NumPy .npy"),
    ("tracks-data-csv-columns", ["--scenario", "tracks", "--data", "{tracks_bad}"], "lacks column"),
    ("tracks-data-csv-cell", ["--scenario", "tracks", "--data", "{tracks_nan}"], "Cannot load tracks"),
    ("tracks-data-csv-without-frame-rate", ["--scenario", "tracks", "--data", "{tracks_no_fps}"], "frame rate"),
    ("tracks-fps-zero", ["--scenario", "tracks", "--data", "{tracks_no_fps}", "--fps", "0"], "--fps"),
    ("tracks-fps-nan", ["--scenario", "tracks", "--data", "{tracks_no_fps}", "--fps", "nan"], "--fps"),
]
BAD_INPUT_COUNT = len(CASES) + 3  # + the three cases of the tests below the parametrised one


@pytest.fixture
def no_training(monkeypatch):
    """Any path that reaches the pipeline fails the test: validation must come first."""
    import psairl_jax.pipeline as pipeline

    def refuse(*args, **kwargs):
        raise AssertionError("bad input reached the pipeline")

    monkeypatch.setattr(pipeline, "run_job", refuse)
    monkeypatch.setattr(pipeline, "run_expert_job", refuse)
    monkeypatch.setattr(pipeline, "fit", refuse)


def _argv(files, extra, tmp_path):
    if isinstance(extra, tuple):  # a --config case: ("config", object) or ("config-text", raw text)
        path = tmp_path / "config.json"
        path.write_text(extra[1] if isinstance(extra[1], str) else json.dumps(extra[1]))
        extra = ["--config", str(path)]
    argv = [a.format(**files) for a in extra]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    # later flags win in argparse, so a case's --scenario / --agents override BASE
    return BASE + argv


def assert_one_sentence(capsys, fragment):
    cap = capsys.readouterr()
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("error: ") and "Traceback" not in cap.err
    assert fragment.lower() in lines[0].lower(), lines[0]
    return lines[0]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_each_bad_input_is_one_sentence_with_exit_status_2_and_writes_nothing(
    case, files, tmp_path, capsys, no_training
):
    _, extra, fragment = case
    before = sorted(os.listdir(files["dir"]))
    assert cli.main(_argv(files, extra, tmp_path)) == cli.EXIT_BAD_INPUT
    assert_one_sentence(capsys, fragment)
    assert not (tmp_path / "out").exists()
    assert sorted(os.listdir(files["dir"])) == before


def test_an_existing_run_is_kept_without_force_and_even_with_force_when_input_is_bad(
    files, tmp_path, capsys, no_training
):
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.json").write_text('{"kept": true}')
    assert cli.main(BASE + ["--out", str(out)]) == 2
    assert_one_sentence(capsys, "already exists")
    bad = _config(files, "force_gamma", {"ps_airl": {"gamma": 1.5}})
    assert cli.main(BASE + ["--out", str(out), "--force", "--config", bad]) == 2
    assert_one_sentence(capsys, "gamma")
    assert (out / "results.json").read_text() == '{"kept": true}'


def test_resume_with_other_settings_than_the_run_was_started_with_is_refused(files, tmp_path, capsys, no_training):
    out = tmp_path / "run"
    out.mkdir()
    job = JobConfig(scenario="vicsek", agents=N, demos=7)
    (out / "config.json").write_text(json.dumps({"job": job.to_dict()}))
    assert cli.main(BASE + ["--out", str(out), "--resume", "--demos", "3"]) == 2
    assert_one_sentence(capsys, "demos 7 -> 3")
    assert sorted(os.listdir(out)) == ["config.json"]


def test_an_unreadable_demonstrations_file_is_refused(files, tmp_path, capsys, monkeypatch, no_training):
    """open() refusing the file; as root (CI) chmod 000 would not stop reading, so open itself is replaced."""

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(demos_io, "open", denied, raising=False)
    assert cli.main(BASE + ["--demos-file", files["good"], "--out", str(tmp_path / "out")]) == 2
    assert "could not be read: Permission denied" in assert_one_sentence(capsys, "could not be read")
    assert not (tmp_path / "out").exists()


def test_good_edge_values_pass_validation_including_more_neighbours_than_agents(files, tmp_path, no_training):
    """K > N - 1 is allowed (zero-padded rows keep the observation size fixed), as are the range ends."""
    good = _config(
        files,
        "edges",
        {
            "job": {"budget": 1e6, "eval_deterministic": True},
            "ps_airl": {"gamma": 1.0, "lam": 1.0, "vf_clip": -1, "hidden": [8], "env_overrides": {"noise": 0.0}},
        },
    )
    for extra in (
        ["--agents", "2", "--neighbours", "10", "--seed", "0"],
        ["--agents", "3", "--neighbours", "1", "--seed", str(2**32 - 1), "--config", good],
        ["--demos-file", files["other_env"], "--accept-env-mismatch", "--demos", "2"],
        ["--demos-file", files["good"], "--demos", "2", "--checkpoint-every", "5"],
    ):
        args = cli.build_parser().parse_args(BASE + extra + ["--out", str(tmp_path / "out")])
        job, out = cli.job_from_args(args)
        cli.check_out(out, args.resume, args.force)
        cli.check_job(job, args, out)
    assert job.checkpoint_every == 5 and job.demos_file == files["good"]


def run_cli(*args):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(
        [sys.executable, "-m", "psairl_jax.run", *args], capture_output=True, text=True, env=env, timeout=300
    )


@pytest.mark.parametrize(
    "extra, fragment",
    [(["--agents", "1"], "at least 2"), (["--config", "GAMMA"], "gamma"), (["--demos-file", "TRUNC"], "truncated")],
    ids=["flag", "config", "demos-file"],
)
def test_the_command_itself_prints_one_sentence_and_no_traceback(extra, fragment, files, tmp_path):
    subs = {"GAMMA": _config(files, "sub_gamma", {"ps_airl": {"gamma": 1.5}}), "TRUNC": files["truncated"]}
    proc = run_cli(*BASE, *[subs.get(a, a) for a in extra], "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert proc.stdout == "" and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


def test_the_count_of_distinct_bad_inputs_is_what_the_readme_reports():
    assert len({c[0] for c in CASES}) == len(CASES)
    assert BAD_INPUT_COUNT == 106


# --- not bad input: failures during the run ---------------------------------------------------------


def _failing_run(monkeypatch, error):
    """run_job writes a file into --out, as a real run does before it fails, then raises `error`."""
    import psairl_jax.pipeline as pipeline

    def run_job(job, out, **kwargs):
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "config.json").write_text("{}")
        raise error

    monkeypatch.setattr(pipeline, "run_job", run_job)


def test_an_internal_error_during_the_run_exits_1_with_the_traceback_in_a_log(tmp_path, capsys, monkeypatch):
    """A ValueError deep in training is a bug or an environment problem, not bad input (it was exit 2)."""
    out = tmp_path / "out"
    _failing_run(monkeypatch, ValueError("shapes (82, 64) and (1, 64) do not fit"))
    assert cli.main(BASE + ["--out", str(out)]) == cli.EXIT_FAILED == 1
    cap = capsys.readouterr()
    log = out / "error.log"
    assert cap.out == "" and cap.err == (
        f"error: the run failed (ValueError: shapes (82, 64) and (1, 64) do not fit); the traceback is in {log}; "
        "its checkpoints are kept, so --resume continues it once the cause is fixed\n"
    )
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "in run_job" in text and "do not fit" in text
    assert (out / "config.json").exists()  # what the run wrote is kept for --resume


def test_divergence_and_interrupts_keep_their_exit_statuses(tmp_path, capsys, monkeypatch):
    from psairl_jax.loop import DivergenceError

    _failing_run(monkeypatch, DivergenceError("training diverged: non-finite policy_loss at iteration 3 of 4"))
    assert cli.main(BASE + ["--out", str(tmp_path / "a")]) == 3
    assert capsys.readouterr().err == "error: training diverged: non-finite policy_loss at iteration 3 of 4\n"
    _failing_run(monkeypatch, KeyboardInterrupt())
    assert cli.main(BASE + ["--out", str(tmp_path / "b")]) == 130
    assert capsys.readouterr().err == "interrupted; continue with --resume\n"
    assert not (tmp_path / "a" / "error.log").exists() and not (tmp_path / "b" / "error.log").exists()


def test_background_library_noise_goes_to_the_log_not_the_terminal(capsys):
    """orbax's failed background saves log through asyncio and absl and raise in threads."""
    import logging
    import threading

    from psairl_jax.errors import library_noise_to

    asyncio_log = logging.getLogger("asyncio")
    # an earlier in-process failure in this worker may have silenced the logger for good (as a failed
    # command does): what a block that succeeds must restore is the state it found
    notes, hook, before = [], threading.excepthook, (asyncio_log.propagate, asyncio_log.handlers[:])
    with library_noise_to(notes):
        logging.getLogger("asyncio").error("Task exception was never retrieved")
        logging.getLogger("absl").error("Save Finalize thread (save_finalize) failed.")
        t = threading.Thread(target=lambda: (_ for _ in ()).throw(RuntimeError("Event loop is closed")))
        t.start()
        t.join()
    assert capsys.readouterr().err == ""
    assert len(notes) == 3 and "Event loop is closed" in notes[2] and notes[0].startswith("asyncio ERROR: Task")
    assert (asyncio_log.propagate, asyncio_log.handlers) == before and threading.excepthook is hook  # restored


def test_errors_and_run_do_not_import_each_other():
    """errors.py is imported by the commands; importing a command back would make a cycle."""
    import ast

    import psairl_jax.errors

    tree = ast.parse(Path(psairl_jax.errors.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in imported if m and m.split(".")[:2] == ["psairl_jax", "run"]}
