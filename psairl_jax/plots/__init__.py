"""Matplotlib figures: swarm snapshots and GIFs, learning curves, reward maps, score plots,
trajectory panels and statistic histograms (paper Figs. 2-5).

matplotlib is imported lazily inside the functions, with the headless Agg backend, so importing
this package is free and works without a display. Array inputs may be numpy or jax arrays. Every
function that writes a file saves it under a temporary name in the target directory and moves it
into place with ``os.replace`` (no half-written figure is ever visible), closes its figure and
returns the path. Shapes use T time, N agents, S steps, A/B grid sizes. Bad shapes raise
ValueError with one sentence.

Modules: swarm (snapshot, animation, trajectories, reward map), charts (learning curves, score
against x, histograms), base (checks, atomic saving, the drawing pieces they share).
"""

from psairl_jax.plots.base import break_jumps  # noqa: F401  (read here by the tests)
from psairl_jax.plots.charts import plot_histograms, plot_learning_curves, plot_score_vs
from psairl_jax.plots.swarm import (  # noqa: F401  (MAX_FRAMES, frame_indices: read here by the tests)
    MAX_FRAMES,
    animate_swarm,
    frame_indices,
    plot_reward_map,
    plot_swarm,
    plot_trajectories_side_by_side,
)

__all__ = [
    "plot_swarm",
    "animate_swarm",
    "plot_learning_curves",
    "plot_reward_map",
    "plot_score_vs",
    "plot_trajectories_side_by_side",
    "plot_histograms",
]
