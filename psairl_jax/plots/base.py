"""What every figure shares: lazy pyplot, argument checks that raise one-sentence ValueErrors,
atomic saving, the swarm's world axes, heading arrows and the focal star, torus-aware lines.

Package-internal (the leading underscores say so to callers outside `psairl_jax.plots`).
"""

from __future__ import annotations

import math
import os

import numpy as np

from psairl_jax.io import atomic_path

_DPI = 110


def load_pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# --------------------------------------------------------------------------- argument checks


def checked_array(name: str, x, shape: tuple) -> np.ndarray:
    """x as float array; ``shape`` holds ints (exact) or None (any), e.g. (None, 2)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        want = "[" + ", ".join("?" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}.")
    return a


def check_pair(where: str, value, what: str = "(x, y)") -> None:
    """Raise unless value is a 2-tuple or 2-list, e.g. curves[name] = (x, y)."""
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ValueError(f"{where} must be a pair {what}.")


def world_bounds(bounds) -> tuple[float, float, float, float]:
    try:
        b = tuple(float(v) for v in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be (xmin, xmax, ymin, ymax), got {bounds!r}.") from None
    if len(b) != 4 or not all(math.isfinite(v) for v in b) or b[0] >= b[1] or b[2] >= b[3]:
        raise ValueError(f"bounds must be finite (xmin, xmax, ymin, ymax) with min < max, got {bounds!r}.")
    return b  # type: ignore[return-value]


def focal_mask(focal, n: int):
    if focal is None:
        return None
    if isinstance(focal, bool) or not isinstance(focal, (int, np.integer)):
        raise ValueError(f"focal must be an agent index or None, got {focal!r}.")
    if not 0 <= int(focal) < n:
        raise ValueError(f"focal index {focal} is out of range for {n} agents.")
    return int(focal)


def need_path(path) -> str:
    if path is None:
        raise ValueError("path must be given when no axes are passed in.")
    return os.fspath(path)


# --------------------------------------------------------------------------- saving


def replace_atomically(path: str, ext: str, write) -> str:
    """Call write(tmp) on a fresh temporary file `.<name>.*.tmp.<ext>` beside path (the directory is
    made if missing), then sync it and move it over path: `io.atomic_path`, so a figure has the
    mode of any result file (0666 minus the umask) and the temporary file goes if anything fails.
    Returns path."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path, f".{ext}") as tmp:
        write(tmp)
    return path


def save_figure(fig, path, plt) -> str:
    """Write fig atomically to path (format from its extension, PNG when none); close it."""
    path = need_path(path)
    ext = os.path.splitext(os.path.basename(os.path.abspath(path)))[1].lstrip(".").lower() or "png"
    try:
        return replace_atomically(path, ext, lambda tmp: fig.savefig(tmp, format=ext, dpi=_DPI, bbox_inches="tight"))
    finally:
        plt.close(fig)


def finish_axes(fig, ax, title):
    if title:
        if ax is not None:
            ax.set_title(title)
        else:
            fig.suptitle(title)


# --------------------------------------------------------------------------- the swarm's world


def world_extent(bounds) -> float:
    return max(bounds[1] - bounds[0], bounds[3] - bounds[2])


def world_axes(ax, b, *, ylabel: str | None = "y") -> None:
    """Limits b (xmin, xmax, ymin, ymax), equal aspect, axis labels."""
    ax.set_xlim(b[0], b[1])
    ax.set_ylim(b[2], b[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    if ylabel:
        ax.set_ylabel(ylabel)


def draw_arrows(ax, xy, heading, length: float, **style):
    """Heading arrows of `length` data units from xy [..., 2] along heading [...] radians (quiver)."""
    return ax.quiver(
        xy[..., 0],
        xy[..., 1],
        length * np.cos(heading),
        length * np.sin(heading),
        angles="xy",
        scale_units="xy",
        scale=1.0,
        **style,
    )


def draw_star(ax, xy, size: float, **style):
    """The focal agent at xy [2] as a yellow star with a black edge."""
    return ax.scatter(xy[0], xy[1], marker="*", s=size, color="yellow", edgecolors="black", linewidths=1.0, **style)


def break_jumps(xy: np.ndarray, bounds) -> np.ndarray:
    """Trajectories xy [T, ..., 2] as float, with NaN gaps where a step exceeds half the world
    (a wrap-around on the torus), so lines are not drawn across the whole plot."""
    xy = np.array(xy, dtype=np.float64)
    if xy.shape[0] < 2:
        return xy
    half = 0.5 * np.array([bounds[1] - bounds[0], bounds[3] - bounds[2]])
    jump = np.any(np.abs(np.diff(xy, axis=0)) > half, axis=-1)  # [T-1, ...]
    if not jump.any():
        return xy
    # insert a NaN point before each jump
    out = []
    for t in range(xy.shape[0]):
        if t > 0 and jump[t - 1].any():
            gap = xy[t].copy()
            gap[jump[t - 1]] = np.nan
            out.append(gap)
        out.append(xy[t])
    return np.stack(out)
