"""`python -m psairl_jax.run`: the main command.

    python -m psairl_jax.run --scenario rendezvous            # the whole job on embedded defaults
    python -m psairl_jax.run --scenario vicsek --agents 20 --demos 50 --algos ps-airl,bc --out DIR
    python -m psairl_jax.run --scenario rendezvous --algo expert --agents 10 --out DIR
    python -m psairl_jax.run --scenario tracks --data trajectories.npy --out DIR

Bad input gets one sentence on stderr and exit status 2; a diverging run exits with status 3.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys

SCENARIOS = ("rendezvous", "vicsek", "tracks")
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3


class UsageError(ValueError):
    """A bad flag or value, reported in one sentence with exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one sentence, exit 2, no usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m psairl_jax.run", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", required=True, help=f"one of {', '.join(SCENARIOS)}")
    p.add_argument("--agents", type=int, default=None, help="swarm size N (default 10)")
    p.add_argument("--neighbours", type=int, default=None, help="neighbours K in each observation (default 10)")
    p.add_argument("--demos", type=int, default=None, help="expert episodes to learn from (default 100)")
    p.add_argument("--seed", type=int, default=None, help="PRNG seed (default 0)")
    p.add_argument("--algos", default=None, help="comma-separated learners: ps-airl,bc (default both)")
    p.add_argument("--algo", default=None, help="'expert': only train and evaluate the expert")
    p.add_argument("--budget", type=int, default=None, help="PS-AIRL training agent-steps")
    p.add_argument("--expert-budget", type=int, default=None, help="PS-PPO expert training agent-steps")
    p.add_argument("--demos-file", default=None, help="learn from this demonstrations .npz instead of an expert")
    p.add_argument("--data", default=None, help="tracking data for --scenario tracks (.npy or .csv)")
    p.add_argument("--config", default=None, help="JSON config file (e.g. the best config of a sweep)")
    p.add_argument("--out", default=None, help="output directory (default runs/<scenario>_N<agents>_seed<seed>)")
    p.add_argument("--expert-dir", default=None, help="where the trained expert is cached and reused")
    p.add_argument("--eval-seeds", type=int, default=None, help="evaluation seeds (default 5)")
    p.add_argument("--eval-episodes", type=int, default=None, help="evaluation episodes per seed (default 10)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoints")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _positive(name: str, value, minimum: int = 1):
    if value is not None and value < minimum:
        raise UsageError(f"--{name} must be at least {minimum}, got {value}")


def load_config_file(path: str) -> dict:
    """Read a --config JSON file: {"job": {JobConfig fields}, "ps_airl": {training overrides}}."""
    if not os.path.isfile(path):
        raise UsageError(f"config file {path} does not exist")
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UsageError(f"config file {path} is not valid JSON ({e})") from None
    if not isinstance(data, dict) or not set(data) <= {"job", "ps_airl"}:
        raise UsageError(f"config file {path} must be a JSON object with keys 'job' and/or 'ps_airl'")
    return data


def job_from_args(args) -> tuple:
    """Validate every flag before anything compiles; returns (JobConfig, out dir)."""
    from psairl_jax.pipeline import ALGOS, JobConfig

    if args.scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {args.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    fields = {f.name for f in dataclasses.fields(JobConfig)}
    base: dict = {}
    overrides: dict = {}
    if args.config:
        data = load_config_file(args.config)
        job_part = data.get("job", {})
        unknown = sorted(set(job_part) - fields)
        if unknown:
            raise UsageError(f"config file {args.config} has unknown job field(s) {', '.join(unknown)}")
        base.update(job_part)
        overrides = dict(base.pop("airl_overrides", {}) or {})
        overrides.update(data.get("ps_airl", {}))
        if "algos" in base:
            base["algos"] = tuple(base["algos"])
    for flag, field in (("agents", "agents"), ("neighbours", "neighbours"), ("demos", "demos"), ("seed", "seed"),
                        ("budget", "budget"), ("expert_budget", "expert_budget"), ("demos_file", "demos_file"),
                        ("eval_seeds", "eval_seeds"), ("eval_episodes", "eval_episodes")):  # fmt: skip
        v = getattr(args, flag)
        if v is not None:
            base[field] = v
    base["scenario"] = args.scenario if args.scenario != "tracks" else "vicsek"
    _positive("agents", base.get("agents"), 2)
    _positive("neighbours", base.get("neighbours"), 1)
    _positive("demos", base.get("demos"), 1)
    _positive("seed", base.get("seed"), 0)
    _positive("budget", base.get("budget"), 1)
    _positive("expert-budget", base.get("expert_budget"), 1)
    _positive("eval-seeds", base.get("eval_seeds"), 1)
    _positive("eval-episodes", base.get("eval_episodes"), 1)
    if args.algos is not None:
        algos = tuple(a.strip() for a in args.algos.split(",") if a.strip())
        bad = [a for a in algos if a not in ALGOS]
        if bad or not algos:
            raise UsageError(f"unknown algorithm(s) {', '.join(bad) or '(none)'}; choose from {', '.join(ALGOS)}")
        base["algos"] = algos
    if args.algo is not None and args.algo != "expert":
        raise UsageError(f"--algo accepts only 'expert' (use --algos for {', '.join(ALGOS)}), got {args.algo!r}")
    if args.algo == "expert" and args.scenario != "rendezvous":
        raise UsageError("--algo expert trains the PS-PPO expert, which only the rendezvous scenario has")
    if base.get("demos_file") and not os.path.isfile(base["demos_file"]):
        raise UsageError(f"demonstrations file {base['demos_file']} does not exist")
    if overrides:
        base["airl_overrides"] = tuple(sorted(overrides.items()))
    job = JobConfig(**base)
    out = args.out or os.path.join("runs", f"{args.scenario}_N{job.agents}_seed{job.seed}")
    return job, out


def prepare_out(out: str, resume: bool, force: bool) -> None:
    """Refuse to overwrite an existing run unless --resume or --force."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"output path {out} exists and is not a directory")
    if os.path.isdir(out) and os.listdir(out) and not resume:
        if not force:
            raise UsageError(
                f"output directory {out} already exists; pass --resume to continue it or --force to overwrite it"
            )
        shutil.rmtree(out)
    if resume and force:
        raise UsageError("--resume and --force contradict each other; pass one of them")


def main(argv=None) -> int:
    from psairl_jax.errors import BAD_INPUT_ERRORS

    try:
        args = build_parser().parse_args(argv)
        job, out = job_from_args(args)
        prepare_out(out, args.resume, args.force)
        log = (lambda *a, **k: None) if args.no_progress else (lambda m: print(m, file=sys.stderr))
        if args.scenario == "tracks":
            from psairl_jax.tracks_pipeline import run_tracks

            if not args.data:
                raise UsageError("--scenario tracks needs --data PATH (idtracker.ai .npy, [T, N, 2] .npy or CSV)")
            results = run_tracks(args.data, out, job, resume=args.resume, progress=not args.no_progress, log=log)
        elif args.algo == "expert":
            from psairl_jax.pipeline import run_expert_job

            results = run_expert_job(job, out, resume=args.resume, progress=not args.no_progress, log=log,
                                     expert_dir=args.expert_dir)  # fmt: skip
        else:
            from psairl_jax.pipeline import run_job

            results = run_job(job, out, resume=args.resume, progress=not args.no_progress, log=log,
                              expert_dir=args.expert_dir)  # fmt: skip
    except BAD_INPUT_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted; continue with --resume", file=sys.stderr)
        return 130
    except Exception as e:
        from psairl_jax.loop import DivergenceError

        if isinstance(e, DivergenceError):
            print(f"error: {e}", file=sys.stderr)
            return EXIT_DIVERGED
        raise
    print(json.dumps({k: results[k] for k in results if k not in ("config", "distances")}, indent=2))
    print(f"results written to {os.path.join(out, 'results.json')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
