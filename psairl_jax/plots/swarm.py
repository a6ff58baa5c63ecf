"""Figures drawn in the swarm's world: snapshots (Figs. 3b, 5b), GIF animations, real beside
simulated trajectories, and the reward map over the action space beside its swarm (Figs. 3, 5).

Shapes: T time steps, N agents, A/B grid sizes; bounds (xmin, xmax, ymin, ymax).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from psairl_jax.plots.base import (
    break_jumps,
    checked_array,
    draw_arrows,
    draw_star,
    finish_axes,
    focal_mask,
    load_pyplot,
    need_path,
    replace_atomically,
    save_figure,
    world_axes,
    world_bounds,
    world_extent,
)

MAX_FRAMES = 150  # animate_swarm subsamples longer episodes to this many frames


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
    p = checked_array("pos", pos, (None, 2))
    n = p.shape[0]
    h = checked_array("heading", heading, (n,))
    b = world_bounds(bounds)
    focal = focal_mask(focal, n)
    plt = load_pyplot()
    from matplotlib.lines import Line2D

    own = ax is None
    if own:
        need_path(path)
        fig, ax = plt.subplots(figsize=(5.2, 5.2))
    arrow = 0.05 * world_extent(b)
    ax.scatter(p[:, 0], p[:, 1], s=18, color="tab:blue", zorder=2)
    draw_arrows(ax, p, h, arrow, color="tab:blue", width=0.004, zorder=2)
    handles = []
    if focal is not None:
        handles.append(draw_star(ax, p[focal], 420, zorder=4, label=f"focal agent {focal}"))
        # the star hides the agent's own arrow: redraw it longer and on top
        draw_arrows(ax, p[focal], h[focal], 1.8 * arrow, color="black", width=0.006, zorder=5)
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
    world_axes(ax, b)
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize="small", framealpha=0.85)
    if title:
        ax.set_title(title)
    if not own:
        return ax
    return save_figure(fig, path, plt)


# --------------------------------------------------------------------------- animation


def frame_indices(t: int, max_frames: int) -> np.ndarray:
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
    p = checked_array("pos", pos, (None, None, 2))
    t, n = p.shape[:2]
    h = checked_array("heading", heading, (t, n))
    b = world_bounds(bounds)
    focal = focal_mask(focal, n)
    if t < 1:
        raise ValueError("pos must hold at least one time step.")
    if not (isinstance(fps, (int, float, np.number)) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}.")
    if not (isinstance(trail, (int, np.integer)) and trail >= 0):
        raise ValueError(f"trail must be a non-negative integer, got {trail!r}.")
    if not (isinstance(max_frames, (int, np.integer)) and max_frames >= 1):
        raise ValueError(f"max_frames must be a positive integer, got {max_frames!r}.")
    path = need_path(path)
    plt = load_pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection

    frames = frame_indices(t, int(max_frames))
    # keep the apparent speed: frames skipped by subsampling speed the clip up, fps stays as given
    fig, ax = plt.subplots(figsize=(4.8, 4.8))
    arrow = 0.05 * world_extent(b)
    world_axes(ax, b)
    trails = LineCollection([], colors="tab:blue", linewidths=0.8, alpha=0.35, zorder=1)
    ax.add_collection(trails)
    dots = ax.scatter(p[0, :, 0], p[0, :, 1], s=16, color="tab:blue", zorder=2)
    arrows = draw_arrows(ax, p[0], h[0], arrow, color="tab:blue", width=0.005, zorder=2)
    star = None if focal is None else draw_star(ax, p[0, focal], 360, zorder=1.5)  # under the arrows
    label = ax.set_title("")

    def draw(k):
        xy = p[k]
        dots.set_offsets(xy)
        arrows.set_offsets(xy)
        arrows.set_UVC(arrow * np.cos(h[k]), arrow * np.sin(h[k]))
        if star is not None:
            star.set_offsets(xy[focal][None])
        if trail > 0:
            seg = break_jumps(p[max(0, k - trail) : k + 1], b)
            trails.set_segments([seg[:, i] for i in range(n)])
        label.set_text(f"{title} (t = {k})" if title else f"t = {k}")
        return ()

    try:
        anim = FuncAnimation(fig, draw, frames=frames, blit=False, repeat=False)
        return replace_atomically(path, "gif", lambda tmp: anim.save(tmp, writer=PillowWriter(fps=fps), dpi=80))
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------- trajectories


def plot_trajectories_side_by_side(path, real, simulated, bounds, *, title=None):
    """Real tracked trajectories beside simulated ones, one panel each, one colour per agent.

    real [T, N, 2]; simulated: {method: [T', N', 2]} (lengths and agent counts may differ);
    bounds (xmin, xmax, ymin, ymax). Circles mark the start, dots the end. Returns the path.
    """
    panels = [("real", checked_array("real", real, (None, None, 2)))]
    if not isinstance(simulated, Mapping):
        raise ValueError("simulated must be a dict {method: positions [T, N, 2]}.")
    for name, xy in simulated.items():
        panels.append((str(name), checked_array(f"simulated[{name!r}]", xy, (None, None, 2))))
    for name, xy in panels:
        if xy.shape[0] < 1 or xy.shape[1] < 1:
            raise ValueError(f"{name} trajectories must hold at least one step and one agent, got {xy.shape}.")
    b = world_bounds(bounds)
    need_path(path)
    plt = load_pyplot()

    k = len(panels)
    fig, axes = plt.subplots(1, k, figsize=(4.2 * k, 4.4), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for ax, (name, xy) in zip(axes[0], panels, strict=True):
        lines = break_jumps(xy, b)
        colours = [cmap(i % 20) for i in range(xy.shape[1])]
        for i, colour in enumerate(colours):
            ax.plot(lines[:, i, 0], lines[:, i, 1], color=colour, lw=0.9, alpha=0.8)
        ax.scatter(xy[0, :, 0], xy[0, :, 1], s=22, facecolors="none", edgecolors=colours, zorder=3)
        ax.scatter(xy[-1, :, 0], xy[-1, :, 1], s=14, c=colours, zorder=3)
        world_axes(ax, b, ylabel=None)
        ax.set_title(f"{name} (T={xy.shape[0]}, N={xy.shape[1]})")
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
    finish_axes(fig, None, title)
    return save_figure(fig, path, plt)


# --------------------------------------------------------------------------- reward map


def _grid(name: str, g) -> np.ndarray:
    a = checked_array(name, g, (None,))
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
    z = checked_array("values", values, (w.size, v.size))
    if not np.any(np.isfinite(z)):
        raise ValueError("values has no finite entry to plot.")
    p = checked_array("pos", pos, (None, 2))
    checked_array("heading", heading, (p.shape[0],))
    world_bounds(bounds)
    focal_mask(focal, p.shape[0])
    need_path(path)
    plt = load_pyplot()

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
        None, p, heading, bounds, focal=focal, mean_heading=True, ax=ax_s, title="(b) swarm, focal agent starred"
    )
    finish_axes(fig, None, title)
    return save_figure(fig, path, plt)
