"""Threading policy for XLA on CPU: one thread for small programs, the default pool for large ones.

XLA:CPU splits one program over a thread pool (Eigen for matmuls, intra-op parallelism for loop
fusions). For a small swarm the hand-off costs more than a second core gives. Measured with
`benchmarks/scaling.py --quick --only step_obs,dynamics --threads 1,2` on this 2-core machine (load
average about 4.8: shared, so a second thread often finds no free core; agent-steps/s, 1 vs 2
threads): Vicsek step + observation N = 10: 1.92 M vs 1.59 M; N = 20 x 64 envs: 2.04 M vs 1.64 M;
Vicsek dynamics N = 10: 3.89 M vs 3.65 M; rendezvous N = 10 and 20 x 64: equal within noise
(1.61 M vs 1.72 M, 2.13 M vs 2.08 M). At N = 1,000 the pool wins (Vicsek step + observation
0.86 M vs 1.10 M). So `threads_for` gives one thread up to DENSE_MAX_AGENTS agents (the dense
search's range) and the default pool above; `use_threads` applies a choice: one XLA thread
(ONE_THREAD) with the process pinned to one core, or XLA's default pool on the allowed cores.

Re-measured with the three settings in alternation (`benchmarks/thread_policy.py`, load 7-8,
benchmarks/results/thread_policy.json): for one small swarm (Vicsek N = 10, 100, 1,000) one pinned
thread was the fastest of pinned, unpinned and two threads; for batches of small swarms (N = 20 x 64
envs) the order changed between sittings, so the policy leaves them at one thread as before.

XLA reads XLA_FLAGS once, when jax initialises its CPU backend, so `use_threads` must run before
jax is imported (a child process can get the same environment from `thread_env`).
"""

from __future__ import annotations

import os
import sys

ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
DENSE_MAX_AGENTS = 256  # as psairl_jax.envs.neighbours (not imported: that would import jax)


def threads_for(n_agents: int) -> int:
    """The policy: 1 thread for swarms of up to DENSE_MAX_AGENTS agents, else 0 (XLA's default pool)."""
    return 1 if n_agents <= DENSE_MAX_AGENTS else 0


def thread_env(threads: int, base: dict | None = None) -> dict:
    """Environment for a child process that should run XLA on `threads` threads (1 or default)."""
    env = dict(os.environ if base is None else base)
    if threads == 1:
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {ONE_THREAD}".strip()
    return env


def use_threads(threads: int) -> str:
    """Apply a thread count in this process: 1 -> one XLA thread pinned to the first allowed core;
    n > 1 -> XLA's default pool on the first n allowed cores; 0 -> the default pool, all allowed
    cores. Returns XLA_FLAGS.

    Raises RuntimeError if jax is already imported (the flags would be ignored).
    """
    if "jax" in sys.modules:
        raise RuntimeError("use_threads must run before jax is imported")
    os.environ.update(thread_env(threads))
    if hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, set(cores[:threads] if threads > 0 else cores))
    return os.environ.get("XLA_FLAGS", "")


def allowed_cores() -> int:
    """Cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
