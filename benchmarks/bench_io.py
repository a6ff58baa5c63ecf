"""Shared by the benchmark scripts: the machine record every result carries, and the JSON write."""

from __future__ import annotations

import os
import platform
import time


def run_info(quick: bool, started: float, **extra) -> dict:
    """jax / Python versions, machine, CPU count, --quick and seconds since `started` (perf_counter)."""
    import jax

    return dict(
        jax=jax.__version__,
        python=platform.python_version(),
        machine=platform.machine(),
        cpus=os.cpu_count(),
        quick=quick,
        date=time.strftime("%Y-%m-%d", time.gmtime()),
        load_average=os.getloadavg()[0],
        **extra,
        total_s=time.perf_counter() - started,
    )


def write_json(path: str, obj, indent: int = 1) -> None:
    """Write obj to path as strict JSON (no NaN), atomically, creating the folder."""
    from psairl_jax import io

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    io.write_json(path, obj, indent=indent)
