"""Charts of numbers: learning curves with diagnostic panels, score against agent count or
demonstrations (Figs. 2, 4), and per-statistic histograms (real vs simulated).

Shapes: S steps, X points on the x axis.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from psairl_jax.plots.base import check_pair, checked_array, finish_axes, load_pyplot, need_path, save_figure

_REF_STYLES = [("black", "--"), ("dimgray", ":"), ("tab:brown", "-."), ("tab:olive", "--")]


def _save_chart(fig, ax, path, plt, *, xlabel, ylabel, title) -> str:
    """Axis labels (xlabel None: already set on a lower panel), grid, legend, title; then save."""
    if xlabel is not None:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    finish_axes(fig, ax, title)
    return save_figure(fig, path, plt)


# --------------------------------------------------------------------------- learning curves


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
        check_pair(f"curves[{name!r}]", xy)
        x = checked_array(f"x of curve {name!r}", xy[0], (None,))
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
    need_path(path)
    plt = load_pyplot()
    import warnings

    panels = _diagnostic_panels(diagnostics)
    if panels:
        fig, axes = plt.subplots(
            1 + len(panels),
            1,
            figsize=(6.4, 4.2 + 2.0 * len(panels)),
            sharex=True,
            gridspec_kw={"height_ratios": [2.0] + [1.0] * len(panels)},
        )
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
    return _save_chart(fig, ax, path, plt, xlabel=None if panels else xlabel, ylabel=ylabel, title=title)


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
            check_pair(f"diagnostics[{panel!r}][{label!r}]", xy)
            x = checked_array(f"x of diagnostic {label!r}", xy[0], (None,))
            y = checked_array(f"y of diagnostic {label!r}", xy[1], (x.shape[0],))
            rows.append((str(label), x, y))
        if rows:
            panels.append((str(panel), rows))
    return panels


# --------------------------------------------------------------------------- score vs x


def plot_score_vs(path, x, series, *, xlabel, ylabel, title=None):
    """Score against agent count or number of demonstrations (Figs. 2 and 4).

    x [X]; series: {method: (mean [X], std [X] or None)}; error bars and a light band show the
    spread over seeds. Returns the path.
    """
    xs = checked_array("x", x, (None,))
    if not isinstance(series, Mapping) or not series:
        raise ValueError("series must be a non-empty dict {method: (mean, std)}.")
    data = []
    for name, ms in series.items():
        check_pair(f"series[{name!r}]", ms, "(mean, std)")
        mean = checked_array(f"mean of {name!r}", ms[0], (xs.size,))
        std = None if ms[1] is None else checked_array(f"std of {name!r}", ms[1], (xs.size,))
        data.append((str(name), mean, std))
    need_path(path)
    plt = load_pyplot()

    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    markers = "osD^vP*X"
    for i, (name, mean, std) in enumerate(data):
        colour = f"C{i % 10}"
        ax.errorbar(
            xs, mean, yerr=std, color=colour, marker=markers[i % len(markers)], ms=5, lw=1.6, capsize=4, label=name
        )
        if std is not None:
            ax.fill_between(xs, mean - std, mean + std, color=colour, alpha=0.12, lw=0)
    if xs.size <= 12 and np.allclose(xs, np.round(xs)):
        ax.set_xticks(xs)
        ax.set_xticklabels([str(int(round(v))) for v in xs])
    return _save_chart(fig, ax, path, plt, xlabel=xlabel, ylabel=ylabel, title=title)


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
            a = checked_array(f"data[{stat!r}][{method!r}]", x, (None,))
            samples[str(method)] = a[np.isfinite(a)]
            if str(method) not in methods:
                methods.append(str(method))
        panels.append((str(stat), samples))
    need_path(path)
    plt = load_pyplot()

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
            ax.hist(s, bins=edges, density=True, histtype="step", color=colour, lw=1.6, label=f"{method} (n={s.size})")
        ax.set_xlabel(stat.replace("_", " "))
        ax.set_ylabel("density")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small")
    for ax in list(axes.flat)[k:]:
        ax.set_visible(False)
    finish_axes(fig, None, title)
    return save_figure(fig, path, plt)
