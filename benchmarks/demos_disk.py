"""Demonstrations on disk (issue 26 item 5): bytes and load time of format version 3 against version 2.

The job's own demonstrations of a default ``--scenario vicsek --agents 20`` run (JobConfig's 100
episodes of the environment's 300 steps, the rule expert, the job's demonstration key) are written
twice: as version 2 wrote them (every array in full, uncompressed: the layout a version 2
``save_demos`` wrote, byte for byte) and with today's ``save_demos`` (version 3: states, actions
and each episode's final observation, compressed; the observations rebuilt on load). Reported:
the bytes of each, the save time, the load time of each (best of 3, after a first load), the
first load of version 3 (which compiles the rebuild) and the rebuild's compile time alone
(lower + compile), and whether the loaded arrays are bit-identical to the collected ones.
Usage::

    python benchmarks/demos_disk.py [--quick] [--json PATH]

--quick: 6 agents, 4 episodes of 20 steps, a smoke run in seconds (not a measurement).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np
from bench_io import run_info, write_json

DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "demos_disk.json")
TARGET_RUN_BYTES = 30_000_000  # the target for a whole default Vicsek N = 20 run
TARGET_LOAD_S = 2.0
REPEATS = 3


def write_version_2(path: str, demos) -> None:
    """The file a version 2 save_demos wrote: the five arrays in full (and a mask), np.savez, no layout."""
    from psairl_jax import demos as demos_io

    arrays = {n: getattr(demos, n) for n in demos_io.ARRAY_NAMES}
    if demos.mask is not None:
        arrays["mask"] = demos.mask
    meta = json.dumps({**demos.meta, "format_version": 2}, allow_nan=False, sort_keys=True)
    np.savez(path, **arrays, meta=np.array(meta))


def best_of(fn, repeats: int = REPEATS) -> tuple[float, object]:
    """The shortest of `repeats` wall times of fn() and its last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def collect(quick: bool):
    """The job's demonstrations: (demos, JobConfig)."""
    import jax

    from psairl_jax import envs
    from psairl_jax.config import JobConfig, airl_config, job_keys
    from psairl_jax.engine.program import Trainer
    from psairl_jax.evaluate import expert_act
    from psairl_jax.pipeline import collect_demos

    job = JobConfig(scenario="vicsek", agents=6 if quick else 20, demos=4 if quick else JobConfig.demos)
    if quick:
        env, params = envs.make(job.scenario, n_agents=job.agents, n_neighbours=job.neighbours, max_steps=20)
    else:
        trainer = Trainer(airl_config(job))
        env, params = trainer.env, trainer.env_params
    key = job_keys(job.seed).demos
    demos = collect_demos(
        env, params, expert_act(env, params), key, job.demos, seed=job.seed, score=None, source="rule"
    )
    jax.block_until_ready(demos.obs)
    return demos, job


def rebuild_compile_s(demos) -> float:
    """Lower + compile of the rebuild program alone (the first load pays it; later ones in the process do not)."""
    import jax

    from psairl_jax import demos as demos_io

    m, t, n, _ = demos.states.shape
    meta = demos.meta
    f = demos_io._observer(
        meta["scenario"], meta["n_agents"], meta["n_neighbours"], tuple(sorted(meta["env_params"].items()))
    )
    states = jax.ShapeDtypeStruct((m * t, n, 4), np.float32)
    omega = jax.ShapeDtypeStruct((m * t, n), np.float32)
    start = time.perf_counter()
    f.lower(states, omega).compile()
    return time.perf_counter() - start


def same_bits(a, b) -> bool:
    return all(getattr(a, k).tobytes() == getattr(b, k).tobytes() for k in ("obs", "next_obs", "actions", "states"))


def measure(quick: bool) -> dict:
    from psairl_jax import demos as demos_io

    demos, job = collect(quick)
    rec = dict(
        benchmark="demos_disk",
        scenario=job.scenario,
        n_agents=demos.n_agents,
        n_neighbours=job.neighbours,
        episodes=demos.n_episodes,
        steps=demos.n_steps,
        obs_size=demos.obs_size,
    )
    with tempfile.TemporaryDirectory() as tmp:
        old, new = os.path.join(tmp, "v2.npz"), os.path.join(tmp, "v3.npz")
        write_version_2(old, demos)
        demos_io._observer.cache_clear()  # the save's own rebuild check compiles too
        start = time.perf_counter()
        demos_io.save_demos(new, demos)
        rec["save_s"] = time.perf_counter() - start
        with np.load(new) as f:
            rec["layout"] = str(f["layout"][()])
            rec["members"] = sorted(f.files)
        rec["bytes_v2"], rec["bytes_v3"] = os.path.getsize(old), os.path.getsize(new)
        rec["ratio"] = rec["bytes_v2"] / rec["bytes_v3"]
        rec["load_v2_s"], loaded_old = best_of(lambda: demos_io.load_demos(old))
        demos_io._observer.cache_clear()
        start = time.perf_counter()
        first = demos_io.load_demos(new)
        rec["first_load_s"] = time.perf_counter() - start  # rebuild compiled here
        rec["load_s"], loaded = best_of(lambda: demos_io.load_demos(new))
        rec["rebuild_s"], _ = best_of(lambda: demos_io.observe_states(demos.meta, demos.states, demos.actions))
    demos_io._observer.cache_clear()
    rec["rebuild_compile_s"] = rebuild_compile_s(demos)
    rec["bit_identical"] = same_bits(loaded, demos) and same_bits(first, demos) and same_bits(loaded_old, demos)
    rec["targets"] = {"run_bytes": TARGET_RUN_BYTES, "load_s": TARGET_LOAD_S}
    return rec


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="6 agents, 4 short episodes: a smoke run in seconds")
    p.add_argument("--json", "--out", dest="json", metavar="PATH", default=DEFAULT_OUT, help="where to write the JSON")
    args = p.parse_args(argv)
    started = time.perf_counter()
    rec = measure(args.quick)
    command = "python benchmarks/demos_disk.py" + (" --quick" if args.quick else "")
    rec.update(run_info(args.quick, started, command=command))
    write_json(args.json, rec)
    mb = lambda b: f"{b / 1e6:.1f} MB"  # noqa: E731
    print(
        f"Vicsek N = {rec['n_agents']}, {rec['episodes']} x {rec['steps']} steps: version 2 {mb(rec['bytes_v2'])}, "
        f"version 3 ({rec['layout']}) {mb(rec['bytes_v3'])} ({rec['ratio']:.0f} x smaller); load {rec['load_s']:.2f} s "
        f"(version 2: {rec['load_v2_s']:.2f} s; first load {rec['first_load_s']:.2f} s, of which the rebuild's compile "
        f"about {rec['rebuild_compile_s']:.2f} s); bit-identical: {rec['bit_identical']}; written to {args.json}"
    )
    return 0 if rec["bit_identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
