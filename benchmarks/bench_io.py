"""Shared by the benchmark scripts: the machine record every result carries, and the JSON write."""

from __future__ import annotations

import os
import platform
import time


def run_info(quick: bool, started: float, **extra) -> dict:
    """jax / Python versions, machine, CPU count, --quick, the date, the 1-minute load average and
    seconds since `started` (perf_counter). `extra` adds fields or replaces these (a caller may
    pass its own load_average, e.g. one read at the start of the run); total_s is always last."""
    import jax

    info = dict(
        jax=jax.__version__,
        python=platform.python_version(),
        machine=platform.machine(),
        cpus=os.cpu_count(),
        quick=quick,
        date=time.strftime("%Y-%m-%d", time.gmtime()),
        load_average=os.getloadavg()[0],
    )
    info.update(extra)  # dict(**base, **extra) would raise on a shared key
    info["total_s"] = time.perf_counter() - started
    return info


def write_json(path: str, obj, indent: int = 1) -> None:
    """Write obj to path as strict JSON (no NaN), atomically, creating the folder."""
    from psairl_jax import io

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    io.write_json(path, obj, indent=indent)
