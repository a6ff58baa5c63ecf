"""Multi-host stays on `jax.distributed`: two processes on this machine, CPU collectives over Gloo,
see each other's devices and exchange data (what `python -m psairl_jax.sweep --distributed` uses:
`process_allgather` of the results and a mesh over every process's devices)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

CHILD = r"""
import sys
import jax
import numpy as np
jax.config.update("jax_cpu_collectives_implementation", "gloo")
pid = int(sys.argv[2])
jax.distributed.initialize(sys.argv[1], num_processes=2, process_id=pid)
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec
got = multihost_utils.process_allgather(np.array([10 * (pid + 1)], np.int32), tiled=True)
mesh = Mesh(np.asarray(jax.devices()), ("batch",))
x = jax.make_array_from_callback((2,), NamedSharding(mesh, PartitionSpec("batch")),
                                 lambda idx: np.array([pid + 1.0], np.float32))
total = jax.jit(lambda v: v.sum(), out_shardings=NamedSharding(mesh, PartitionSpec()))(x)
print("RESULT", jax.process_count(), jax.device_count(), got.tolist(), float(total.addressable_data(0)), flush=True)
jax.distributed.shutdown()
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_over_gloo_gather_and_reduce_across_processes():
    addr = f"127.0.0.1:{_free_port()}"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)  # one CPU device per process
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CHILD, addr, str(i)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=240)
            assert p.returncode == 0, err[-2000:]
            outs.append([line for line in out.splitlines() if line.startswith("RESULT")])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    # both processes: 2 processes, 2 devices in all, the gathered [10, 20], and 1 + 2 summed over the mesh
    assert outs == [["RESULT 2 2 [10, 20] 3.0"]] * 2
