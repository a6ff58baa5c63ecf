"""`python -m psairl_jax.run`: the main command.

    python -m psairl_jax.run --scenario rendezvous            # the whole job on embedded defaults
    python -m psairl_jax.run --scenario vicsek --agents 20 --demos 50 --algos ps-airl,bc --out DIR
    python -m psairl_jax.run --scenario rendezvous --algo expert --agents 10 --out DIR
    python -m psairl_jax.run --scenario tracks --data trajectories.npy --out DIR

Every flag, config value and input file is checked before anything compiles: bad input gets one
sentence on stderr and exit status 2, and nothing in --out is touched. An unexpected failure during
the run exits with status 1: one line on stderr names it and the log file holding its traceback
(OUT/error.log), and the checkpoints are kept. A run that diverges (a non-finite loss, parameter or
reward) stops with exit status 3 and keeps its last good checkpoint. Ctrl-C (status 130) and
SIGTERM (143, what `timeout` and schedulers send) stop any stage with one line, keeping the
checkpoints. A killed, stopped or failed run continues bit for bit with --resume (past a damaged
newest checkpoint, from the newest readable one); on a finished run --resume only reports.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import shutil
import sys

from psairl_jax import compile_cache
from psairl_jax.cli import Parser, bool_value, int_value, real_value
from psairl_jax.errors import (  # noqa: F401  (EXIT_* re-exported: the tests and scripts read them here)
    EXIT_BAD_INPUT,
    EXIT_DIVERGED,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    UsageError,
    bad_input_errors,
    failure_message,
    interrupted,
    library_noise_to,
    one_line,
    sigterm_as_interrupt,
    write_error_log,
)

SCENARIOS = ("rendezvous", "vicsek", "tracks")
MAX_SEED = 2**32 - 1  # larger seeds alias smaller ones in a 32-bit PRNG key
MAX_ITERATIONS = 2**31 - 1  # the iteration counter is int32
# Job fields a run may change on --resume (they do not change any result).
RESUMABLE_CHANGES = ("checkpoint_every",)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m psairl_jax.run", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", required=True, help=f"one of {', '.join(SCENARIOS)}")
    p.add_argument("--agents", type=int, default=None, help="swarm size N (default 10)")
    p.add_argument(
        "--neighbours",
        type=int,
        default=None,
        help="neighbours K in each observation (default 10; K > N - 1 pads with zero rows)",
    )
    p.add_argument("--demos", type=int, default=None, help="expert episodes to learn from (default 100)")
    p.add_argument("--seed", type=int, default=None, help=f"PRNG seed, 0 to {MAX_SEED} (default 0)")
    p.add_argument("--algos", default=None, help="comma-separated learners: ps-airl,bc (default both)")
    p.add_argument("--algo", default=None, help="'expert': only train and evaluate the expert")
    p.add_argument("--budget", type=int, default=None, help="PS-AIRL training agent-steps")
    p.add_argument("--expert-budget", type=int, default=None, help="PS-PPO expert training agent-steps")
    p.add_argument("--demos-file", default=None, help="learn from this demonstrations .npz instead of an expert")
    p.add_argument(
        "--accept-env-mismatch",
        action="store_true",
        help="use a --demos-file recorded with other environment parameters (radius, noise, ...)",
    )
    p.add_argument("--data", default=None, help="tracking data for --scenario tracks (.npy or .csv)")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate of --data (needed for CSV and plain [T, N, 2] arrays; overrides the file's)",
    )
    from psairl_jax.tracks.options import add_tracks_flags  # numpy only: flags are still checked before jax

    add_tracks_flags(p)  # --episode-steps, --max-gap, --subsample, --holdout, --min-tracked, --seeds, ...
    p.add_argument("--config", default=None, help="JSON config file (e.g. the best config of a sweep)")
    p.add_argument("--out", default=None, help="output directory (default runs/<scenario>_N<agents>_seed<seed>)")
    p.add_argument("--expert-dir", default=None, help="where the trained expert is cached and reused")
    p.add_argument("--eval-seeds", type=int, default=None, help="evaluation seeds (default 5)")
    p.add_argument("--eval-episodes", type=int, default=None, help="evaluation episodes per seed (default 10)")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="CHUNKS",
        help="checkpoint every CHUNKS chunks of training (default 1; a run has ~20 chunks)",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoints")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-compile-cache", action="store_true", help=compile_cache.FLAG_HELP)
    p.add_argument("--json", action="store_true", help="print the results JSON to stdout instead of the summary")
    p.add_argument(
        "--reward-from",
        default=None,
        metavar="RUN_DIR",
        help="train PS-PPO from scratch on the learned reward g of this finished PS-AIRL run (vicsek or "
        "rendezvous) at --agents N and --density, and score it; g rather than f = g + gamma h(o') - h(o), "
        "whose shaping term h is fitted to the training swarm and changes no optimal policy; with --scenario "
        "tracks, a tracks run's: the fish's g in the recording's arena at --agents N (docs/reward.md)",
    )
    p.add_argument(
        "--density",
        type=float,
        default=None,
        help="with --reward-from: k times the training run's agents per area (the square world's side "
        "grown as sqrt(N / (k N0)); default 1)",
    )
    return p


# --- value checks ----------------------------------------------------------------------------------


def _widths(name: str, v) -> tuple:
    if not isinstance(v, list | tuple):
        raise UsageError(f"{name} must be a list of layer widths, got {v!r}")
    return tuple(int_value(f"{name}[{i}]", w, 1) for i, w in enumerate(v))


def _algos(name: str, v) -> tuple:
    from psairl_jax.pipeline import LEARNERS as ALGOS

    if isinstance(v, str):
        v = [a.strip() for a in v.split(",") if a.strip()]
    if not isinstance(v, list | tuple) or not all(isinstance(a, str) for a in v):
        raise UsageError(f"{name} must be a list of algorithm names from {', '.join(ALGOS)}, got {v!r}")
    bad = [a for a in v if a not in ALGOS]
    if bad or not v:
        raise UsageError(f"unknown algorithm(s) {', '.join(bad) or '(none)'} in {name}; choose from {', '.join(ALGOS)}")
    return tuple(dict.fromkeys(v))


# JobConfig field -> checker(name, value) returning the value to use.
JOB_FIELDS = {
    "scenario": lambda n, v: v if isinstance(v, str) else _raise(f"{n} must be a string, got {v!r}"),
    "agents": lambda n, v: int_value(n, v, 2),
    "neighbours": lambda n, v: int_value(n, v, 1),
    "demos": lambda n, v: int_value(n, v, 1),
    "seed": lambda n, v: int_value(n, v, 0, MAX_SEED),
    "algos": _algos,
    "budget": lambda n, v: None if v is None else int_value(n, v, 1),
    "expert_budget": lambda n, v: None if v is None else int_value(n, v, 1),
    "demos_file": lambda n, v: v if v is None or isinstance(v, str) else _raise(f"{n} must be a path, got {v!r}"),
    "eval_seeds": lambda n, v: int_value(n, v, 1),
    "eval_episodes": lambda n, v: int_value(n, v, 1),
    "eval_deterministic": bool_value,
    "checkpoint_every": lambda n, v: int_value(n, v, 1),
}
FLAG_FIELDS = (
    "agents",
    "neighbours",
    "demos",
    "seed",
    "budget",
    "expert_budget",
    "demos_file",
    "eval_seeds",
    "eval_episodes",
    "checkpoint_every",
)


def _raise(message: str):
    raise UsageError(message)


def _training_overrides(where: str, overrides: dict) -> dict:
    """Check the types of PS-AIRL training overrides (TrainConfig / HParams fields); ranges come later."""
    from psairl_jax.envs import PARAM_FIELDS, STATIC_FIELDS
    from psairl_jax.train import FLAT_FIELDS, HPARAM_FIELDS

    fixed = {"scenario", "n_agents", "n_neighbours", "algo"}
    settable = [k for k in FLAT_FIELDS if k not in fixed] + list(HPARAM_FIELDS)
    unknown = sorted(set(overrides) - set(settable))
    if unknown:
        raise UsageError(
            f"{where} has unknown training setting(s) {', '.join(unknown)}; valid ones are "
            f"{', '.join(settable)} (set scenario, agents and neighbours with their flags)"
        )
    out = {}
    for k, v in overrides.items():
        name = f"{where} field {k}"
        if k in HPARAM_FIELDS or k in ("init_log_std", "bc_lr", "disc_uniform_frac"):
            out[k] = real_value(name, v)
        elif k == "action_likelihood":
            from psairl_jax.networks import ACTION_LIKELIHOODS

            if v not in ACTION_LIKELIHOODS:
                raise UsageError(f"{name} must be one of {', '.join(ACTION_LIKELIHOODS)}, got {v!r}")
            out[k] = v
        elif k in ("bc_warm_start", "policy_freeze"):
            out[k] = int_value(name, v, 0)
        elif k in ("hidden", "g_hidden", "h_hidden"):
            out[k] = _widths(name, v)
        elif k in ("normalize_obs", "normalize_reward", "anneal_lr", "g_state_only"):
            out[k] = bool_value(name, v)
        elif k == "env_overrides":
            if isinstance(v, list | tuple):  # the stored form: [[name, value], ...]
                try:
                    v = dict(v)
                except (TypeError, ValueError):
                    raise UsageError(f"{name} must be an object of environment settings, got {v!r}") from None
            if not isinstance(v, dict):
                raise UsageError(f"{name} must be an object of environment settings, got {v!r}")
            settable = set(STATIC_FIELDS) | set(PARAM_FIELDS) | {"reward_split"}
            unknown = sorted(set(v) - settable - {"n_agents", "n_neighbours"})
            if unknown or {"n_agents", "n_neighbours"} & set(v):
                bad = unknown or sorted({"n_agents", "n_neighbours"} & set(v))
                valid = [f for f in STATIC_FIELDS + PARAM_FIELDS if f not in ("n_agents", "n_neighbours")]
                raise UsageError(
                    f"{name} has unknown or fixed setting(s) {', '.join(bad)}; valid ones are {', '.join(valid)}"
                )
            env = {}
            for ek, ev in v.items():
                if ek in ("neighbour_method", "reward_split"):
                    env[ek] = ev if isinstance(ev, str) else _raise(f"{name}.{ek} must be a string, got {ev!r}")
                elif ek in STATIC_FIELDS:
                    env[ek] = int_value(f"{name}.{ek}", ev, 1)
                else:
                    env[ek] = real_value(f"{name}.{ek}", ev)
            out[k] = tuple(sorted(env.items()))
        else:  # the integer counts of TrainConfig
            out[k] = int_value(name, v, 1)
    return out


def load_config_file(path: str) -> dict:
    """Read a --config JSON file: {"job": {JobConfig fields}, "ps_airl": {training overrides}}."""
    if not os.path.exists(path):
        raise UsageError(f"config file {path} does not exist")
    if not os.path.isfile(path):
        raise UsageError(f"config file {path} is not a regular file")
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as e:
        raise UsageError(f"config file {path} could not be read ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise UsageError(f"config file {path} is not valid JSON ({' '.join(str(e).split())})") from None
    if not isinstance(data, dict) or not set(data) <= {"job", "ps_airl"}:
        extra = sorted(set(data) - {"job", "ps_airl"}) if isinstance(data, dict) else []
        got = f"unknown key(s) {', '.join(map(repr, extra))}" if extra else f"a JSON {type(data).__name__}"
        raise UsageError(f"config file {path} must be a JSON object with keys 'job' and/or 'ps_airl', got {got}")
    for part in ("job", "ps_airl"):
        if part in data and not isinstance(data[part], dict):
            raise UsageError(f"config file {path}: '{part}' must be a JSON object, got {data[part]!r}")
    return data


def job_from_args(args) -> tuple:
    """Check every flag and config value (types and ranges); returns (JobConfig, out dir)."""
    from psairl_jax.pipeline import JobConfig

    if args.reward_from is not None:
        from psairl_jax.reward_from import job_from_args as reward_from_job

        return reward_from_job(args, JOB_FIELDS)
    if args.density is not None:
        raise UsageError("--density applies only to --reward-from (k times the training run's density)")
    if args.scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {args.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    env_scenario = args.scenario if args.scenario != "tracks" else "vicsek"
    fields = {f.name for f in dataclasses.fields(JobConfig)}
    base: dict = {}
    overrides: dict = {}
    if args.config:
        data = load_config_file(args.config)
        job_part = dict(data.get("job", {}))
        unknown = sorted(set(job_part) - fields)
        if unknown:
            raise UsageError(
                f"config file {args.config} has unknown job field(s) {', '.join(unknown)}; "
                f"valid ones are {', '.join(sorted(fields))}"
            )
        airl = job_part.pop("airl_overrides", None) or {}
        if not isinstance(airl, dict | list):
            raise UsageError(f"config file {args.config}: job.airl_overrides must be an object, got {airl!r}")
        try:
            airl = dict(airl)
        except (TypeError, ValueError):
            raise UsageError(f"config file {args.config}: job.airl_overrides must be an object") from None
        for k, v in job_part.items():
            base[k] = JOB_FIELDS[k](f"job.{k} in config file {args.config}", v)
        if base.get("scenario", env_scenario) not in (env_scenario, args.scenario):
            raise UsageError(
                f"config file {args.config} is for scenario {base['scenario']!r} but --scenario is {args.scenario!r}"
            )
        overrides.update(_training_overrides(f"job.airl_overrides in config file {args.config}", airl))
        overrides.update(_training_overrides(f"ps_airl in config file {args.config}", data.get("ps_airl", {})))
    for field in FLAG_FIELDS:
        v = getattr(args, field)
        if v is not None:
            base[field] = JOB_FIELDS[field]("--" + field.replace("_", "-"), v)
    if args.algos is not None:
        base["algos"] = _algos("--algos", args.algos)
    base["scenario"] = env_scenario
    if args.algo is not None and args.algo != "expert":
        from psairl_jax.pipeline import LEARNERS as ALGOS

        raise UsageError(f"--algo accepts only 'expert' (use --algos for {', '.join(ALGOS)}), got {args.algo!r}")
    if args.algo == "expert" and args.scenario != "rendezvous":
        raise UsageError("--algo expert trains the PS-PPO expert, which only the rendezvous scenario has")
    if args.algo == "expert" and base.get("demos_file"):
        raise UsageError("--demos-file is not used by --algo expert, which trains the expert on the true reward")
    if args.data is not None and args.scenario != "tracks":
        raise UsageError(f"--data is read only by --scenario tracks, not by --scenario {args.scenario}")
    from psairl_jax.tracks.options import given_tracks_flags

    if (flags := given_tracks_flags(args)) and args.scenario != "tracks":
        raise UsageError(
            f"{', '.join(flags)} {'is' if len(flags) == 1 else 'are'} read only by --scenario tracks, "
            f"not by --scenario {args.scenario}"
        )
    if base.get("demos_file") and args.scenario == "tracks":
        raise UsageError("--scenario tracks learns from --data, so --demos-file cannot be used with it")
    if args.accept_env_mismatch and not base.get("demos_file"):
        raise UsageError("--accept-env-mismatch applies only to a --demos-file, and none is given")
    if overrides:
        base["airl_overrides"] = tuple(sorted(overrides.items()))
    job = JobConfig(**base)
    out = args.out or os.path.join("runs", f"{args.scenario}_N{job.agents}_seed{job.seed}")
    return job, out


def check_job(job, args, out: str) -> None:
    """Build (without compiling) every training config and environment and read every input file.

    Range errors of the configs (gamma 1.5, a negative rate, minibatches that do not split the
    batch, a non-positive radius) and every problem with --demos-file or --data are found here,
    before the output directory is touched and before anything is trained.
    """
    from psairl_jax.envs import make
    from psairl_jax.pipeline import airl_config, default_expert_config

    if args.reward_from is not None:
        from psairl_jax.reward_from import check_args

        return check_args(job, args, out, MAX_ITERATIONS)
    try:
        cfg = airl_config(job)
        cfg.validate()
        env, env_params = make(
            cfg.scenario, n_agents=cfg.n_agents, n_neighbours=cfg.n_neighbours, **dict(cfg.env_overrides)
        )
        configs = [cfg]
        if job.scenario == "rendezvous" and (args.algo == "expert" or not job.demos_file):
            expert = default_expert_config(job.agents, job.neighbours, job.expert_budget)
            expert.validate()
            configs.append(expert)
    except (TypeError, ValueError) as e:
        where = f" (check {args.config})" if args.config else ""
        raise UsageError(f"invalid training settings: {e}{where}") from None
    for c in configs:
        if c.n_iterations > MAX_ITERATIONS:
            raise UsageError(f"the budget asks for {c.n_iterations} iterations, more than {MAX_ITERATIONS}")

    if job.demos_file and args.algo != "expert":
        from psairl_jax import demos as demos_io
        from psairl_jax.envs import param_dict

        expected = None if args.accept_env_mismatch else param_dict(env_params)
        try:
            demos = demos_io.load_demos(
                job.demos_file,
                scenario=job.scenario,
                n_agents=job.agents,
                n_neighbours=job.neighbours,
                obs_size=env.obs_size,
                env_params=expected,
            )
        except demos_io.EnvMismatchError as e:
            raise UsageError(f"{str(e).rstrip('.')}; pass --accept-env-mismatch to learn from them anyway") from None
        if demos.n_episodes < job.demos:
            raise UsageError(
                f"demonstrations file {job.demos_file} holds {demos.n_episodes} episodes "
                f"but --demos asks for {job.demos}"
            )
    if args.scenario == "tracks":
        if not args.data:
            raise UsageError("--scenario tracks needs --data PATH (idtracker.ai .npy, [T, N, 2] .npy or CSV)")
        if importlib.util.find_spec("psairl_jax.tracks_pipeline") is None:
            from psairl_jax.tracks import load_tracks

            load_tracks(args.data, fps=1.0)  # the file's format and contents; the frame rate does not matter
            raise UsageError("--scenario tracks is not available in this installation (no psairl_jax.tracks_pipeline)")
        from psairl_jax import tracks_pipeline
        from psairl_jax.tracks.options import tracks_options

        options = tracks_options(args)  # --fps and the tracks flags, each checked by name
        data = tracks_pipeline.prepare_tracks(args.data, options)  # the job's own checks, minus training
        try:
            tracks_pipeline.airl_config_for(job, data.n_agents, job.neighbours).validate()
        except (TypeError, ValueError) as e:
            raise UsageError(f"invalid training settings for the tracks: {e}") from None
    if args.expert_dir and os.path.exists(args.expert_dir) and not os.path.isdir(args.expert_dir):
        raise UsageError(f"--expert-dir {args.expert_dir} exists and is not a directory")
    if args.resume:
        _check_resumable(job, out)


def _check_resumable(job, out: str) -> None:
    """--resume must continue the same job: compare with the config.json the run wrote when it started."""
    path = os.path.join(out, "config.json")
    if not os.path.isfile(path):
        return  # nothing written yet (or --algo expert, whose checkpoints carry their own config)
    try:
        with open(path, encoding="utf-8") as f:
            saved = json.load(f)["job"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UsageError(f"cannot resume {out}: its config.json is unreadable ({type(e).__name__})") from None
    now = json.loads(json.dumps(job.to_dict()))
    differ = sorted(k for k in set(saved) | set(now) if k not in RESUMABLE_CHANGES and saved.get(k) != now.get(k))
    if differ:
        detail = ", ".join(f"{k} {saved.get(k)!r} -> {now.get(k)!r}" for k in differ[:4])
        raise UsageError(
            f"cannot resume {out} with different settings ({detail}); "
            "rerun with the original flags, or use --force to start over"
        )


def check_out(out: str, resume: bool, force: bool) -> None:
    """Refuse to overwrite an existing run unless --resume or --force (writes nothing)."""
    if resume and force:
        raise UsageError("--resume and --force contradict each other; pass one of them")
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"output path {out} exists and is not a directory")
    if resume and not os.path.isdir(out):
        raise UsageError(f"nothing to resume: output directory {out} does not exist (drop --resume to start a run)")
    if os.path.isdir(out) and os.listdir(out) and not resume and not force:
        raise UsageError(
            f"output directory {out} already exists; pass --resume to continue it or --force to overwrite it"
        )


def prepare_out(out: str, resume: bool, force: bool) -> None:
    """check_out, then empty the directory for --force."""
    check_out(out, resume, force)
    if force and os.path.isdir(out) and os.listdir(out):
        shutil.rmtree(out)


def main(argv=None) -> int:
    with sigterm_as_interrupt():  # SIGTERM (timeout, a scheduler) stops every stage as Ctrl-C does
        return _main(argv)


def _main(argv) -> int:
    try:  # validation: exit status 2, and nothing has run
        args = build_parser().parse_args(argv)
        job, out = job_from_args(args)
        check_out(out, args.resume, args.force)
        check_job(job, args, out)
        prepare_out(out, args.resume, args.force)  # the only step before training that writes anything
        compile_cache.use(not args.no_compile_cache)
    except bad_input_errors() as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as e:
        return interrupted(e, None)

    from psairl_jax.loop import DivergenceError

    notes: list[str] = []
    try:
        with library_noise_to(notes):
            results = finished_results(out) if args.resume else None
            if results is None:
                results = run(job, args, out)
    except DivergenceError as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return EXIT_DIVERGED
    except KeyboardInterrupt as e:
        return interrupted(e)
    except Exception as e:  # a failure during the run, not bad input: the log keeps what a person needs
        print(failure_message(e, write_error_log(out, e, notes)), file=sys.stderr)
        return EXIT_FAILED
    report(results, out, args.json)
    return 0


def run(job, args, out: str) -> dict:
    """The job's pipeline (tracks, the expert alone, or the whole job) into `out`; returns its results."""
    log = (lambda *a, **k: None) if args.no_progress else (lambda m: print(m, file=sys.stderr))
    progress = not args.no_progress
    if args.reward_from is not None:
        from psairl_jax.reward_from import run_from_args

        return run_from_args(job, args, out)
    if args.scenario == "tracks":
        from psairl_jax.tracks.options import tracks_options
        from psairl_jax.tracks_pipeline import run_tracks

        return run_tracks(
            args.data, out, job, resume=args.resume, progress=progress, log=log, options=tracks_options(args)
        )
    if args.algo == "expert":
        from psairl_jax.pipeline import run_expert_job

        return run_expert_job(job, out, resume=args.resume, progress=progress, log=log, expert_dir=args.expert_dir)
    from psairl_jax.pipeline import run_job

    return run_job(
        job,
        out,
        resume=args.resume,
        progress=progress,
        log=log,
        expert_dir=args.expert_dir,
        accept_env_mismatch=args.accept_env_mismatch,
    )


def finished_results(out: str) -> dict | None:
    """The results of a run that already finished (results.json is written last), else None."""
    try:
        with open(os.path.join(out, "results.json"), encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None  # not finished (or unreadable): --resume runs the remaining stages


def report(results: dict, out: str, as_json: bool) -> None:
    """The summary table (summary.md) and where the files are; with --json, the results JSON on stdout."""
    from psairl_jax.io import dumps

    where = f"results in {os.path.join(out, 'results.json')} (all files in {out})"
    if as_json:
        print(dumps(results, indent=2))
        print(where, file=sys.stderr)
        return
    try:
        with open(os.path.join(out, "summary.md"), encoding="utf-8") as f:
            print(f.read().rstrip("\n"))
    except OSError:
        pass  # the table is a convenience; results.json holds everything
    print()
    print(where)


if __name__ == "__main__":
    sys.exit(main())
