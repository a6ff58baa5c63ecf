"""Each figure function writes a valid image atomically, returns its path and rejects bad shapes."""

import os
import subprocess
import sys

import numpy as np
import pytest

from psairl_jax import plots

PNG = b"\x89PNG"
GIF = b"GIF8"
BOUNDS = (0.0, 10.0, 0.0, 10.0)


def swarm(n=6, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(1, 9, size=(n, 2)), rng.uniform(-np.pi, np.pi, size=n)


def episode(t=12, n=5, seed=0):
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0, 0.3, size=(t, n)), axis=0)
    steps = 0.3 * np.stack([np.cos(heading), np.sin(heading)], -1)
    pos = (rng.uniform(3, 7, size=(1, n, 2)) + np.cumsum(steps, axis=0)) % 10.0
    return pos, heading


def check_written(path, out, header, tmp_path):
    assert out == str(path)
    data = path.read_bytes()
    assert len(data) > 100 and data[: len(header)] == header
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temporary files left behind


def test_importing_plots_does_not_import_matplotlib():
    code = "import sys, psairl_jax.plots; print('matplotlib' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "False"


def test_plot_swarm_writes_png(tmp_path):
    pos, heading = swarm()
    path = tmp_path / "swarm.png"
    out = plots.plot_swarm(path, pos, heading, BOUNDS, focal=2, title="snapshot", mean_heading=True)
    check_written(path, out, PNG, tmp_path)


def test_plot_swarm_draws_into_given_axes_without_saving(tmp_path):
    import matplotlib.pyplot as plt

    pos, heading = swarm()
    fig, ax = plt.subplots()
    try:
        assert plots.plot_swarm(None, pos, heading, BOUNDS, focal=0, ax=ax) is ax
    finally:
        plt.close(fig)
    assert os.listdir(tmp_path) == []


def test_plot_swarm_rejects_bad_inputs(tmp_path):
    pos, heading = swarm()
    with pytest.raises(ValueError):
        plots.plot_swarm(tmp_path / "a.png", pos, heading[:-1], BOUNDS)
    with pytest.raises(ValueError):
        plots.plot_swarm(tmp_path / "a.png", pos[:, :1], heading, BOUNDS)
    with pytest.raises(ValueError):
        plots.plot_swarm(tmp_path / "a.png", pos, heading, BOUNDS, focal=6)
    with pytest.raises(ValueError):
        plots.plot_swarm(tmp_path / "a.png", pos, heading, (0, 1, 1, 0))
    with pytest.raises(ValueError):
        plots.plot_swarm(None, pos, heading, BOUNDS)
    assert os.listdir(tmp_path) == []


def test_animate_swarm_writes_gif_with_capped_frames(tmp_path):
    from PIL import Image

    pos, heading = episode(t=30)
    path = tmp_path / "episode.gif"
    out = plots.animate_swarm(path, pos, heading, BOUNDS, fps=10, focal=1, trail=4, title="ep", max_frames=8)
    check_written(path, out, GIF, tmp_path)
    with Image.open(path) as im:
        assert im.n_frames == 8


def test_frame_indices_cover_the_episode_and_respect_the_cap():
    idx = plots.frame_indices(1000, plots.MAX_FRAMES)
    assert len(idx) == plots.MAX_FRAMES and idx[0] == 0 and idx[-1] == 999
    assert np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(plots.frame_indices(7, 150), np.arange(7))


def test_animate_swarm_rejects_mismatched_shapes(tmp_path):
    pos, heading = episode()
    with pytest.raises(ValueError):
        plots.animate_swarm(tmp_path / "a.gif", pos, heading[:-1], BOUNDS)
    with pytest.raises(ValueError):
        plots.animate_swarm(tmp_path / "a.gif", pos[0], heading[0], BOUNDS)
    with pytest.raises(ValueError):
        plots.animate_swarm(tmp_path / "a.gif", pos, heading, BOUNDS, trail=-1)


def test_plot_learning_curves_writes_png(tmp_path):
    x = np.linspace(0, 1e5, 20)
    rng = np.random.default_rng(0)
    curves = {"PS-AIRL": (x, rng.normal(size=(3, 20)).cumsum(1)), "BC": (x, np.linspace(-5, 2, 20))}
    path = tmp_path / "curves.png"
    out = plots.plot_learning_curves(
        path,
        curves,
        xlabel="env steps",
        ylabel="episode reward",
        hlines={"expert": 5.0, "random": -8.0},
        title="Rendezvous",
    )
    check_written(path, out, PNG, tmp_path)


def test_plot_learning_curves_rejects_mismatched_shapes(tmp_path):
    x = np.arange(5)
    with pytest.raises(ValueError):
        plots.plot_learning_curves(tmp_path / "c.png", {"a": (x, np.zeros(4))}, xlabel="x", ylabel="y")
    with pytest.raises(ValueError):
        plots.plot_learning_curves(tmp_path / "c.png", {"a": (x, np.zeros((2, 3, 5)))}, xlabel="x", ylabel="y")
    with pytest.raises(ValueError):
        plots.plot_learning_curves(tmp_path / "c.png", {}, xlabel="x", ylabel="y")


def reward_grid():
    v = np.linspace(0.0, 1.0, 11)
    w = np.linspace(-1.0, 1.0, 9)
    values = -((v[None, :] - 0.3) ** 2) - (w[:, None] - 0.5) ** 2
    return v, w, values


def test_plot_reward_map_writes_png(tmp_path):
    v, w, values = reward_grid()
    pos, heading = swarm(n=10)
    path = tmp_path / "reward.png"
    out = plots.plot_reward_map(
        path, v, w, values, pos=pos, heading=heading, bounds=BOUNDS, focal=3, title="Vicsek reward"
    )
    check_written(path, out, PNG, tmp_path)


def test_plot_reward_map_rejects_mismatched_shapes(tmp_path):
    v, w, values = reward_grid()
    pos, heading = swarm()
    kw = dict(pos=pos, heading=heading, bounds=BOUNDS, focal=0)
    with pytest.raises(ValueError):
        plots.plot_reward_map(tmp_path / "r.png", v, w, values.T, **kw)
    with pytest.raises(ValueError):
        plots.plot_reward_map(tmp_path / "r.png", v[::-1].copy()[[0, 2, 1, *range(3, 11)]], w, values, **kw)
    with pytest.raises(ValueError):
        plots.plot_reward_map(tmp_path / "r.png", v, w, values, **{**kw, "heading": heading[:2]})


def test_plot_score_vs_writes_png(tmp_path):
    x = np.array([5, 10, 20, 40])
    series = {
        "PS-AIRL": (np.array([1.0, 1.1, 1.2, 1.1]), np.array([0.1, 0.1, 0.2, 0.1])),
        "BC": (np.array([0.5, 0.6, 0.4, 0.5]), None),
    }
    path = tmp_path / "score.png"
    out = plots.plot_score_vs(path, x, series, xlabel="number of agents", ylabel="order parameter")
    check_written(path, out, PNG, tmp_path)


def test_plot_score_vs_rejects_mismatched_shapes(tmp_path):
    x = np.arange(3)
    with pytest.raises(ValueError):
        plots.plot_score_vs(tmp_path / "s.png", x, {"a": (np.zeros(2), np.zeros(3))}, xlabel="x", ylabel="y")
    with pytest.raises(ValueError):
        plots.plot_score_vs(tmp_path / "s.png", x, {"a": (np.zeros(3), np.zeros(4))}, xlabel="x", ylabel="y")


def test_plot_trajectories_side_by_side_writes_png(tmp_path):
    real, _ = episode(t=40, n=4)
    sim, _ = episode(t=30, n=6, seed=1)
    path = tmp_path / "traj.png"
    out = plots.plot_trajectories_side_by_side(path, real, {"PS-AIRL": sim, "BC": sim[:, :2]}, BOUNDS, title="fish")
    check_written(path, out, PNG, tmp_path)


def test_plot_trajectories_side_by_side_rejects_bad_shapes(tmp_path):
    real, _ = episode()
    with pytest.raises(ValueError):
        plots.plot_trajectories_side_by_side(tmp_path / "t.png", real[..., :1], {}, BOUNDS)
    with pytest.raises(ValueError):
        plots.plot_trajectories_side_by_side(tmp_path / "t.png", real, {"sim": real[0]}, BOUNDS)


def test_plot_histograms_writes_png(tmp_path):
    rng = np.random.default_rng(0)
    data = {
        "speed": {
            "real": rng.gamma(2.0, 1.0, 500),
            "PS-AIRL": rng.gamma(2.2, 1.0, 300),
            "random": rng.uniform(0, 8, 300),
        },
        "nn_distance": {"real": rng.gamma(3.0, 0.5, 500), "PS-AIRL": rng.gamma(3.0, 0.6, 300)},
        "polarisation": {"real": rng.beta(5, 2, 100), "random": np.array([np.nan])},
        "milling": {"real": rng.beta(2, 5, 100)},
    }
    path = tmp_path / "hist.png"
    out = plots.plot_histograms(path, data, title="real vs simulated")
    check_written(path, out, PNG, tmp_path)


def test_plot_histograms_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError):
        plots.plot_histograms(tmp_path / "h.png", {"speed": {"real": np.zeros((3, 2))}})
    with pytest.raises(ValueError):
        plots.plot_histograms(tmp_path / "h.png", {"speed": {}})


def test_jax_arrays_are_accepted(tmp_path):
    jnp = pytest.importorskip("jax.numpy")
    pos, heading = swarm()
    path = tmp_path / "jax.png"
    out = plots.plot_swarm(path, jnp.asarray(pos), jnp.asarray(heading), BOUNDS, focal=1)
    check_written(path, out, PNG, tmp_path)


def test_wrap_around_jumps_are_not_drawn_across_the_world():
    xy = np.array([[[9.8, 5.0]], [[9.9, 5.0]], [[0.1, 5.0]], [[0.2, 5.0]]])  # [T=4, N=1, 2] on a torus
    out = plots.break_jumps(xy, BOUNDS)
    assert out.shape == (5, 1, 2) and np.isnan(out[2]).all()
    np.testing.assert_array_equal(plots.break_jumps(xy[:2], BOUNDS), xy[:2])
