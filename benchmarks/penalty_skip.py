"""What skipping a switched-off gradient penalty saves in the discriminator update, A against B in one process.

The shipped PS-AIRL discriminator update (`Trainer._disc_update`: `disc_steps` Adam steps of
`disc_batch` + `disc_batch` samples) is compiled once with the gradient-penalty coefficient traced,
as in the training program, and called with two coefficients in alternation:
- ``off``: 0 (the shipped default): the cond in `airl.disc_loss` skips the penalty;
- ``on``: 1e-30: the cond computes the penalty and its second-order gradient, as every step did
  before the skip, while the loss and the update stay those of 0 to float precision.
Each is the best of `--reps` calls; alternating them lets both see the same machine load. One child
process per thread count (`xla_threads.use_threads`, before jax is imported).

    python benchmarks/penalty_skip.py [--quick] [--json PATH] [--cases vicsek:20,rendezvous:20] [--threads 1,2]

--quick: a smoke run (Vicsek N = 5, one thread, 1 env x 8 steps, a 256-sample batch, 2 reps).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from bench_io import run_info, write_json
from xla_threads import use_threads

CHILD_TIMEOUT = 900


def measure(scenario: str, n: int, reps: int, quick: bool) -> dict:
    import jax
    import jax.numpy as jnp
    from iteration_profile import make_expert, profile_config

    from psairl_jax.train import Trainer

    cfg = profile_config(scenario, n, quick)
    trainer = Trainer(cfg)
    hp = cfg.hparams
    d = trainer.env.obs_size
    expert = make_expert(trainer, 2_000 if quick else 200_000)
    r = jax.jit(trainer.init)(jax.random.key(0), hp, expert)
    r, traj, _ = jax.jit(trainer._collect)(r, jax.random.key(1))
    flat = (
        traj.obs.reshape(-1, d),
        jnp.clip(traj.u, -1.0, 1.0).reshape(-1, 2),
        traj.next_obs.reshape(-1, d),
        traj.log_prob.reshape(-1),
    )
    coefficients = {"off": 0.0, "on": 1e-30}
    hps = {k: hp.replace(grad_penalty=jnp.float32(v)) for k, v in coefficients.items()}
    update = jax.jit(trainer._disc_update).lower(r, hps["off"], expert, flat, jax.random.key(2)).compile()
    best = {k: float("inf") for k in hps}
    for k in hps:  # warm-up
        jax.block_until_ready(update(r, hps[k], expert, flat, jax.random.key(2)))
    for _ in range(reps):
        for k in hps:
            t0 = time.perf_counter()
            jax.block_until_ready(update(r, hps[k], expert, flat, jax.random.key(2)))
            best[k] = min(best[k], time.perf_counter() - t0)
    return dict(
        scenario=scenario,
        n_agents=n,
        disc_steps=cfg.airl.disc_steps,
        disc_batch=cfg.airl.disc_batch,
        off_s=best["off"],
        on_s=best["on"],
        saving=1.0 - best["off"] / best["on"],
        reps=reps,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a smoke run in seconds, same records (not a measurement)")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--cases", default=None, help="scenario:N,... (default vicsek:20,rendezvous:20)")
    p.add_argument("--threads", default=None, help="comma-separated XLA thread counts (default 1,2)")
    p.add_argument("--reps", type=int, default=None)
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        threads, reps, quick, *specs = args.child
        use_threads(int(threads))
        for spec in specs:
            scenario, n = spec.split(":")
            rec = measure(scenario, int(n), int(reps), bool(int(quick)))
            print(json.dumps(dict(rec, threads=int(threads))), flush=True)
        return 0
    cases = (args.cases or ("vicsek:5" if args.quick else "vicsek:20,rendezvous:20")).split(",")
    threads = [int(t) for t in (args.threads or ("1" if args.quick else "1,2")).split(",")]
    reps = args.reps or (2 if args.quick else 7)
    started = time.perf_counter()
    records = []
    for th in threads:
        out = subprocess.run(
            [sys.executable, __file__, "--child", str(th), str(reps), str(int(args.quick)), *cases],
            capture_output=True,
            text=True,
            timeout=CHILD_TIMEOUT,
        )
        if out.returncode != 0:
            print(f"error: the {th}-thread child failed: {out.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
            return 1
        for line in out.stdout.strip().splitlines():
            rec = json.loads(line)
            records.append(rec)
            print(
                f"  {rec['scenario']:10s} N={rec['n_agents']:<4d} {th} thr: penalty off {1e3 * rec['off_s']:.1f} ms, "
                f"on {1e3 * rec['on_s']:.1f} ms: {100 * rec['saving']:.0f} % saved",
                flush=True,
            )
    command = "python benchmarks/penalty_skip.py" + " --quick" * args.quick
    if args.json:
        write_json(args.json, {"records": records, "meta": run_info(args.quick, started, command=command)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
