"""Matplotlib figures: swarm snapshots and GIFs, learning curves, reward maps, score plots,
trajectory panels and statistic histograms (paper Figs. 2-5).

matplotlib is imported lazily inside the functions, with the headless Agg backend, so importing
this module is free and works without a display. Array inputs may be numpy or jax arrays. Every
function that writes a file saves it under a temporary name in the target directory and moves it
into place with ``os.replace`` (no half-written figure is ever visible), closes its figure and
returns the path. Shapes use T time, N agents, S steps, A/B grid sizes. Bad shapes raise
ValueError with one sentence.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping

import numpy as np

__all__ = [
    "plot_swarm",
    "animate_swarm",
    "plot_learning_curves",
    "plot_reward_map",
    "plot_score_vs",
    "plot_trajectories_side_by_side",
    "plot_histograms",
]

MAX_FRAMES = 150  # animate_swarm subsamples longer episodes to this many frames
_DPI = 110


# --------------------------------------------------------------------------- helpers


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _array(name: str, x, shape: tuple) -> np.ndarray:
    """x as float array; ``shape`` holds ints (exact) or None (any), e.g. (None, 2)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        want = "[" + ", ".join("?" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}.")
    return a


def _bounds(bounds) -> tuple[float, float, float, float]:
    try:
        b = tuple(float(v) for v in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be (xmin, xmax, ymin, ymax), got {bounds!r}.") from None
    if len(b) != 4 or not all(math.isfinite(v) for v in b) or b[0] >= b[1] or b[2] >= b[3]:
        raise ValueError(f"bounds must be finite (xmin, xmax, ymin, ymax) with min < max, got {bounds!r}.")
    return b  # type: ignore[return-value]


def _focal(focal, n: int):
    if focal is None:
        return None
    if isinstance(focal, bool) or not isinstance(focal, (int, np.integer)):
        raise ValueError(f"focal must be an agent index or None, got {focal!r}.")
    if not 0 <= int(focal) < n:
        raise ValueError(f"focal index {focal} is out of range for {n} agents.")
    return int(focal)


def _need_path(path) -> str:
    if path is None:
        raise ValueError("path must be given when no axes are passed in.")
    return os.fspath(path)


def _save(fig, path, plt) -> str:
    """Write fig atomically to path (format from its extension, PNG when none); close it."""
    path = _need_path(path)
    directory, base = os.path.split(os.path.abspath(path))
    ext = os.path.splitext(base)[1].lstrip(".").lower() or "png"
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=f".tmp.{ext}", dir=directory)
    os.close(fd)
    try:
        fig.savefig(tmp, format=ext, dpi=_DPI, bbox_inches="tight")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    finally:
        plt.close(fig)
    return path


def _extent(bounds) -> float:
    return max(bounds[1] - bounds[0], bounds[3] - bounds[2])


def _break_jumps(xy: np.ndarray, bounds) -> np.ndarray:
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


def _finish(fig, ax, title):
    if title:
        if ax is not None:
            ax.set_title(title)
        else:
            fig.suptitle(title)


# --------------------------------------------------------------------------- swarm snapshot


def plot_swarm(
    path,
    pos,
    heading,
    bounds=(0.0, 1.0, 0.0, 1.0),
    *,
    focal=None,
    title=None,
    mean_heading=False,
    ax=None,
):
    """Swarm snapshot: agents as dots with heading arrows (Figs. 3b, 5b).

    pos [N, 2], heading [N] radians, bounds (xmin, xmax, ymin, ymax). ``focal`` (agent index)
    is drawn as a large yellow star; ``mean_heading`` adds a red arrow at the centroid along the
    mean heading (its legend gives the polarisation). With ``ax`` the swarm is drawn into it,
    nothing is saved (path may be None) and the ax is returned; otherwise the path is returned.
    """
    p = _array("pos", pos, (None, 2))
    n = p.shape[0]
    h = _array("heading", heading, (n,))
    b = _bounds(bounds)
    focal = _focal(focal, n)
    plt = _pyplot()
    from matplotlib.lines import Line2D

    own = ax is None
    if own:
        _need_path(path)
        fig, ax = plt.subplots(figsize=(5.2, 5.2))
    arrow = 0.05 * _extent(b)
    ax.scatter(p[:, 0], p[:, 1], s=18, color="tab:blue", zorder=2)
    ax.quiver(
        p[:, 0],
        p[:, 1],
        arrow * np.cos(h),
        arrow * np.sin(h),
        angles="xy",
        scale_units="xy",
        scale=1.0,
        color="tab:blue",
        width=0.004,
        zorder=2,
    )
    handles = []
    if focal is not None:
        handles.append(
            ax.scatter(
                p[focal, 0],
                p[focal, 1],
                marker="*",
                s=420,
                color="yellow",
                edgecolors="black",
                linewidths=1.0,
                zorder=4,
                label=f"focal agent {focal}",
            )
        )
        # the star hides the agent's own arrow: redraw it longer and on top
        ax.quiver(
            p[focal, 0],
            p[focal, 1],
            1.8 * arrow * np.cos(h[focal]),
            1.8 * arrow * np.sin(h[focal]),
            angles="xy",
            scale_units="xy",
            scale=1.0,
            color="black",
            width=0.006,
            zorder=5,
        )
    if mean_heading and n > 0:
        mx, my = np.cos(h).mean(), np.sin(h).mean()
        order = float(np.hypot(mx, my))
        angle = math.atan2(my, mx)
        cx, cy = p.mean(axis=0)
        length = 3.0 * arrow
        ax.annotate(
            "",
            xy=(cx + length * math.cos(angle), cy + length * math.sin(angle)),
            xytext=(cx, cy),
            arrowprops=dict(arrowstyle="-|>,head_width=0.45,head_length=0.9", color="red", lw=2.5),
            zorder=5,
        )
        handles.append(Line2D([], [], color="red", lw=2.5, label=f"mean heading (order {order:.2f})"))
    ax.set_xlim(b[0], b[1])
    ax.set_ylim(b[2], b[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize="small", framealpha=0.85)
    if title:
        ax.set_title(title)
    if not own:
        return ax
    return _save(fig, path, plt)


# --------------------------------------------------------------------------- animation


def _frame_indices(t: int, max_frames: int) -> np.ndarray:
    """At most max_frames indices spread evenly over range(t), first and last included."""
    if t <= max_frames:
        return np.arange(t)
    return np.unique(np.round(np.linspace(0, t - 1, max_frames)).astype(int))


def animate_swarm(
    path,
    pos,
    heading,
    bounds,
    *,
    fps=15,
    focal=None,
    trail=0,
    title=None,
    max_frames=MAX_FRAMES,
):
    """Episode animation written as a GIF (matplotlib.animation + PillowWriter).

    pos [T, N, 2], heading [T, N] radians, bounds (xmin, xmax, ymin, ymax). Episodes longer than
    ``max_frames`` are subsampled evenly. ``trail`` > 0 draws each agent's last ``trail`` time
    steps as a faint line; ``focal`` stars one agent. Returns the path.
    """
    p = _array("pos", pos, (None, None, 2))
    t, n = p.shape[:2]
    h = _array("heading", heading, (t, n))
    b = _bounds(bounds)
    focal = _focal(focal, n)
    if t < 1:
        raise ValueError("pos must hold at least one time step.")
    if not (isinstance(fps, (int, float, np.number)) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}.")
    if not (isinstance(trail, (int, np.integer)) and trail >= 0):
        raise ValueError(f"trail must be a non-negative integer, got {trail!r}.")
    if not (isinstance(max_frames, (int, np.integer)) and max_frames >= 1):
        raise ValueError(f"max_frames must be a positive integer, got {max_frames!r}.")
    path = _need_path(path)
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection

    frames = _frame_indices(t, int(max_frames))
    # keep the apparent speed: frames skipped by subsampling speed the clip up, fps stays as given
    fig, ax = plt.subplots(figsize=(4.8, 4.8))
    arrow = 0.05 * _extent(b)
    ax.set_xlim(b[0], b[1])
    ax.set_ylim(b[2], b[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    trails = LineCollection([], colors="tab:blue", linewidths=0.8, alpha=0.35, zorder=1)
    ax.add_collection(trails)
    dots = ax.scatter(p[0, :, 0], p[0, :, 1], s=16, color="tab:blue", zorder=2)
    arrows = ax.quiver(
        p[0, :, 0],
        p[0, :, 1],
        arrow * np.cos(h[0]),
        arrow * np.sin(h[0]),
        angles="xy",
        scale_units="xy",
        scale=1.0,
        color="tab:blue",
        width=0.005,
        zorder=2,
    )
    star = None
    if focal is not None:
        star = ax.scatter(
            p[0, focal, 0],
            p[0, focal, 1],
            marker="*",
            s=360,
            color="yellow",
            edgecolors="black",
            linewidths=1.0,
            zorder=1.5,
        )  # under the arrows
    label = ax.set_title("")

    def draw(k):
        xy = p[k]
        dots.set_offsets(xy)
        arrows.set_offsets(xy)
        arrows.set_UVC(arrow * np.cos(h[k]), arrow * np.sin(h[k]))
        if star is not None:
            star.set_offsets(xy[focal][None])
        if trail > 0:
            seg = _break_jumps(p[max(0, k - trail) : k + 1], b)
            trails.set_segments([seg[:, i] for i in range(n)])
        label.set_text(f"{title} (t = {k})" if title else f"t = {k}")
        return ()

    directory, base = os.path.split(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp.gif", dir=directory)
    os.close(fd)
    try:
        anim = FuncAnimation(fig, draw, frames=frames, blit=False, repeat=False)
        anim.save(tmp, writer=PillowWriter(fps=fps), dpi=80)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    finally:
        plt.close(fig)
    return path


# --------------------------------------------------------------------------- learning curves

_REF_STYLES = [("black", "--"), ("dimgray", ":"), ("tab:brown", "-."), ("tab:olive", "--")]


def plot_learning_curves(path, curves, *, xlabel, ylabel, hlines=None, title=None, diagnostics=None):
    """One line per method against training progress.

    curves: {method: (x [S], y [S] or [seeds, S])}; with a seeds axis the mean is drawn with a
    shaded band of ±1 std over seeds (NaN-aware). hlines: {label: value} dashed horizontal
    reference lines (e.g. expert, random). diagnostics: {panel title: {series: (x [S], y [S])}},
    each drawn in a panel of its own below the curves on the same x axis (why a run stalls:
    discriminator accuracies, learned reward, policy entropy). Returns the path.
    """
    if not isinstance(curves, Mapping) or not curves:
        raise ValueError("curves must be a non-empty dict {method: (x, y)}.")
    data = []
    for name, xy in curves.items():
        if not isinstance(xy, (tuple, list)) or len(xy) != 2:
            raise ValueError(f"curves[{name!r}] must be a pair (x, y).")
        x = _array(f"x of curve {name!r}", xy[0], (None,))
        y = np.asarray(xy[1], dtype=np.float64)
        if y.ndim not in (1, 2) or y.shape[-1] != x.shape[0]:
            raise ValueError(
                f"y of curve {name!r} must have shape [{x.shape[0]}] or [seeds, {x.shape[0]}], got {y.shape}."
            )
        data.append((str(name), x, y))
    refs = {}
    for name, v in (hlines or {}).items():
        v = np.asarray(v, dtype=np.float64)
        if v.ndim != 0:
            raise ValueError(f"hlines[{name!r}] must be a single number, got shape {v.shape}.")
        refs[str(name)] = float(v)
    _need_path(path)
    plt = _pyplot()
    import warnings

    panels = _diagnostic_panels(diagnostics)
    if panels:
        fig, axes = plt.subplots(1 + len(panels), 1, figsize=(6.4, 4.2 + 2.0 * len(panels)), sharex=True,
                                 gridspec_kw={"height_ratios": [2.0] + [1.0] * len(panels)})  # fmt: skip
        ax = axes[0]
        for sub, (panel, series) in zip(axes[1:], panels, strict=True):
            for j, (label, sx, sy) in enumerate(series):
                sub.plot(sx, sy, color=f"C{j % 10}", lw=1.4, label=label)
            sub.set_ylabel(panel, fontsize="small")
            sub.grid(alpha=0.3)
            sub.legend(fontsize="x-small")
        axes[-1].set_xlabel(xlabel)
    else:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, (name, x, y) in enumerate(data):
        colour = f"C{i % 10}"
        if y.ndim == 2:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, std = np.nanmean(y, axis=0), np.nanstd(y, axis=0)
            label = f"{name} ({y.shape[0]} seeds)" if y.shape[0] > 1 else name
            ax.plot(x, mean, color=colour, lw=1.8, label=label)
            if y.shape[0] > 1:
                ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.2, lw=0)
        else:
            ax.plot(x, y, color=colour, lw=1.8, label=name)
    for i, (name, v) in enumerate(refs.items()):
        colour, style = _REF_STYLES[i % len(_REF_STYLES)]
        ax.axhline(v, color=colour, ls=style, lw=1.4, label=f"{name} ({v:.3g})")
    if not panels:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    _finish(fig, ax, title)
    return _save(fig, path, plt)


def _diagnostic_panels(diagnostics) -> list:
    """Checked [(panel, [(label, x [S], y [S]), ...]), ...] from {panel: {label: (x, y)}}; empty
    panels are dropped."""
    if diagnostics is None:
        return []
    if not isinstance(diagnostics, Mapping):
        raise ValueError("diagnostics must be a dict {panel: {series: (x, y)}}.")
    panels = []
    for panel, series in diagnostics.items():
        if not isinstance(series, Mapping):
            raise ValueError(f"diagnostics[{panel!r}] must be a dict {{series: (x, y)}}.")
        rows = []
        for label, xy in series.items():
            if not isinstance(xy, (tuple, list)) or len(xy) != 2:
                raise ValueError(f"diagnostics[{panel!r}][{label!r}] must be a pair (x, y).")
            x = _array(f"x of diagnostic {label!r}", xy[0], (None,))
            y = _array(f"y of diagnostic {label!r}", xy[1], (x.shape[0],))
            rows.append((str(label), x, y))
        if rows:
            panels.append((str(panel), rows))
    return panels


# --------------------------------------------------------------------------- reward map


def _grid(name: str, g) -> np.ndarray:
    a = _array(name, g, (None,))
    if a.size < 2 or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must hold at least two finite values.")
    d = np.diff(a)
    if not (np.all(d > 0) or np.all(d < 0)):
        raise ValueError(f"{name} must be strictly monotonic.")
    return a


def plot_reward_map(
    path,
    v_grid,
    w_grid,
    values,
    *,
    pos,
    heading,
    bounds,
    focal,
    title=None,
    label="learned reward g",
):
    """Reward over the action space beside the swarm it was evaluated in (Figs. 3 and 5).

    (a) heat map of ``values`` [B, A] over linear velocity v_grid [A] (x axis) and angular
    velocity w_grid [B] (y axis), coolwarm (blue low, red high), colour bar labelled ``label``,
    argmax marked; (b) the swarm pos [N, 2], heading [N] in bounds with the focal agent starred
    and the mean heading as a red arrow. Returns the path.
    """
    v = _grid("v_grid", v_grid)
    w = _grid("w_grid", w_grid)
    z = _array("values", values, (w.size, v.size))
    if not np.any(np.isfinite(z)):
        raise ValueError("values has no finite entry to plot.")
    p = _array("pos", pos, (None, 2))
    _array("heading", heading, (p.shape[0],))
    _bounds(bounds)
    _focal(focal, p.shape[0])
    _need_path(path)
    plt = _pyplot()

    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(11.5, 5.0), gridspec_kw={"width_ratios": [1.15, 1.0]})
    mesh = ax_r.pcolormesh(v, w, np.ma.masked_invalid(z), cmap="coolwarm", shading="nearest")
    bar = fig.colorbar(mesh, ax=ax_r)
    bar.set_label(label)
    bi, ai = np.unravel_index(np.nanargmax(z), z.shape)
    ax_r.plot(
        v[ai],
        w[bi],
        marker="X",
        ms=13,
        color="white",
        mec="black",
        mew=1.2,
        ls="none",
        label=f"argmax (v={v[ai]:.3g}, ω={w[bi]:.3g})",
    )
    if min(w[0], w[-1]) < 0 < max(w[0], w[-1]):
        ax_r.axhline(0.0, color="black", lw=0.8, ls=":", alpha=0.7)
    ax_r.set_xlabel("linear velocity v")
    ax_r.set_ylabel("angular velocity ω (> 0: anticlockwise)")
    ax_r.set_title(f"(a) {label} of the focal agent's actions")
    ax_r.legend(loc="upper right", fontsize="small", framealpha=0.85)
    plot_swarm(
        None,
        p,
        heading,
        bounds,
        focal=focal,
        mean_heading=True,
        ax=ax_s,
        title="(b) swarm, focal agent starred",
    )
    _finish(fig, None, title)
    return _save(fig, path, plt)


# --------------------------------------------------------------------------- score vs x


def plot_score_vs(path, x, series, *, xlabel, ylabel, title=None):
    """Score against agent count or number of demonstrations (Figs. 2 and 4).

    x [X]; series: {method: (mean [X], std [X] or None)}; error bars and a light band show the
    spread over seeds. Returns the path.
    """
    xs = _array("x", x, (None,))
    if not isinstance(series, Mapping) or not series:
        raise ValueError("series must be a non-empty dict {method: (mean, std)}.")
    data = []
    for name, ms in series.items():
        if not isinstance(ms, (tuple, list)) or len(ms) != 2:
            raise ValueError(f"series[{name!r}] must be a pair (mean, std).")
        mean = _array(f"mean of {name!r}", ms[0], (xs.size,))
        std = None if ms[1] is None else _array(f"std of {name!r}", ms[1], (xs.size,))
        data.append((str(name), mean, std))
    _need_path(path)
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    markers = "osD^vP*X"
    for i, (name, mean, std) in enumerate(data):
        colour = f"C{i % 10}"
        ax.errorbar(
            xs,
            mean,
            yerr=std,
            color=colour,
            marker=markers[i % len(markers)],
            ms=5,
            lw=1.6,
            capsize=4,
            label=name,
        )
        if std is not None:
            ax.fill_between(xs, mean - std, mean + std, color=colour, alpha=0.12, lw=0)
    if xs.size <= 12 and np.allclose(xs, np.round(xs)):
        ax.set_xticks(xs)
        ax.set_xticklabels([str(int(round(v))) for v in xs])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    _finish(fig, ax, title)
    return _save(fig, path, plt)


# --------------------------------------------------------------------------- trajectories


def plot_trajectories_side_by_side(path, real, simulated, bounds, *, title=None):
    """Real tracked trajectories beside simulated ones, one panel each, one colour per agent.

    real [T, N, 2]; simulated: {method: [T', N', 2]} (lengths and agent counts may differ);
    bounds (xmin, xmax, ymin, ymax). Circles mark the start, dots the end. Returns the path.
    """
    panels = [("real", _array("real", real, (None, None, 2)))]
    if not isinstance(simulated, Mapping):
        raise ValueError("simulated must be a dict {method: positions [T, N, 2]}.")
    for name, xy in simulated.items():
        panels.append((str(name), _array(f"simulated[{name!r}]", xy, (None, None, 2))))
    for name, xy in panels:
        if xy.shape[0] < 1 or xy.shape[1] < 1:
            raise ValueError(
                f"{name} trajectories must hold at least one step and one agent, got {xy.shape}."
            )
    b = _bounds(bounds)
    _need_path(path)
    plt = _pyplot()

    k = len(panels)
    fig, axes = plt.subplots(1, k, figsize=(4.2 * k, 4.4), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for ax, (name, xy) in zip(axes[0], panels, strict=True):
        lines = _break_jumps(xy, b)
        for i in range(xy.shape[1]):
            colour = cmap(i % 20)
            ax.plot(lines[:, i, 0], lines[:, i, 1], color=colour, lw=0.9, alpha=0.8)
        ax.scatter(
            xy[0, :, 0],
            xy[0, :, 1],
            s=22,
            facecolors="none",
            edgecolors=[cmap(i % 20) for i in range(xy.shape[1])],
            zorder=3,
        )
        ax.scatter(xy[-1, :, 0], xy[-1, :, 1], s=14, c=[cmap(i % 20) for i in range(xy.shape[1])], zorder=3)
        ax.set_xlim(b[0], b[1])
        ax.set_ylim(b[2], b[3])
        ax.set_aspect("equal")
        ax.set_title(f"{name} (T={xy.shape[0]}, N={xy.shape[1]})")
        ax.set_xlabel("x")
    axes[0, 0].set_ylabel("y")
    from matplotlib.lines import Line2D

    axes[0, 0].legend(
        handles=[
            Line2D([], [], marker="o", mfc="none", mec="gray", ls="none", label="start"),
            Line2D([], [], marker="o", color="gray", ms=4, ls="none", label="end"),
        ],
        loc="lower right",
        fontsize="x-small",
        framealpha=0.8,
    )
    _finish(fig, None, title)
    return _save(fig, path, plt)


# --------------------------------------------------------------------------- histograms


def plot_histograms(path, data, *, title=None, bins=40):
    """Per-statistic panels overlaying each method's distribution (e.g. real vs simulated).

    data: {statistic: {method: 1-D sample}}; each panel shares bin edges across its methods and
    draws densities; a method keeps its colour in every panel. Non-finite values are dropped; a
    method with no finite value is listed as "(no data)". Returns the path.
    """
    if not isinstance(data, Mapping) or not data:
        raise ValueError("data must be a non-empty dict {statistic: {method: sample}}.")
    panels = []
    methods: list[str] = []
    for stat, per in data.items():
        if not isinstance(per, Mapping) or not per:
            raise ValueError(f"data[{stat!r}] must be a non-empty dict {{method: sample}}.")
        samples = {}
        for method, x in per.items():
            a = _array(f"data[{stat!r}][{method!r}]", x, (None,))
            samples[str(method)] = a[np.isfinite(a)]
            if str(method) not in methods:
                methods.append(str(method))
        panels.append((str(stat), samples))
    _need_path(path)
    plt = _pyplot()

    colours = {m: f"C{i % 10}" for i, m in enumerate(methods)}
    k = len(panels)
    ncols = 2 if k == 4 else min(3, k)
    nrows = math.ceil(k / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.6 * nrows), squeeze=False)
    for ax, (stat, samples) in zip(axes.flat, panels, strict=False):
        pooled = np.concatenate([s for s in samples.values()] + [np.zeros(0)])
        if pooled.size:
            lo, hi = float(pooled.min()), float(pooled.max())
            if hi <= lo:
                lo, hi = lo - 0.5, hi + 0.5
            edges = np.linspace(lo, hi, int(bins) + 1)
        for method, s in samples.items():
            colour = colours[method]
            if s.size == 0:
                ax.plot([], [], color=colour, label=f"{method} (no data)")
                continue
            ax.hist(s, bins=edges, density=True, histtype="stepfilled", color=colour, alpha=0.18)
            ax.hist(
                s,
                bins=edges,
                density=True,
                histtype="step",
                color=colour,
                lw=1.6,
                label=f"{method} (n={s.size})",
            )
        ax.set_xlabel(stat.replace("_", " "))
        ax.set_ylabel("density")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small")
    for ax in list(axes.flat)[k:]:
        ax.set_visible(False)
    _finish(fig, None, title)
    return _save(fig, path, plt)
