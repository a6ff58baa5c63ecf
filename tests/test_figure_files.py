"""Figures are written like every result file (`io.atomic_path`): synced, renamed into place, with the
mode 0666 minus the umask (0644 under the usual umask, not mkstemp's 0600), no temporary file left."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from psairl_jax import io
from psairl_jax.plots import animate_swarm, plot_learning_curves


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_png_and_gif_figures_get_the_umask_mode_and_leave_no_temporary_file(tmp_path, umask_022):
    png = plot_learning_curves(tmp_path / "curve.png", {"a": ([1, 2, 3], [0.0, 1.0, 0.5])}, xlabel="x", ylabel="y")
    t, n = 3, 2
    pos = np.random.default_rng(0).uniform(0, 1, (t, n, 2))
    gif = animate_swarm(tmp_path / "sub" / "swarm.gif", pos, np.zeros((t, n)), (0, 1, 0, 1))
    assert _mode(png) == _mode(gif) == 0o644
    with open(png, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    with open(gif, "rb") as f:
        assert f.read(6) == b"GIF89a"
    assert sorted(os.listdir(tmp_path)) == ["curve.png", "sub"] and os.listdir(tmp_path / "sub") == ["swarm.gif"]


def test_atomic_path_keeps_the_suffix_and_removes_the_temporary_on_failure(tmp_path, umask_022):
    with io.atomic_path(tmp_path / "fig.gif", ".gif") as tmp:
        assert tmp.endswith(".tmp.gif") and os.path.dirname(tmp) == str(tmp_path) and _mode(tmp) == 0o644
        with open(tmp, "w") as f:
            f.write("new")
    io.atomic_write(tmp_path / "b.txt", "text", suffix=".txt")
    with pytest.raises(RuntimeError), io.atomic_path(tmp_path / "fig.gif", ".gif") as tmp:
        with open(tmp, "w") as f:
            f.write("half")
        raise RuntimeError("writer failed")
    assert (tmp_path / "fig.gif").read_text() == "new" and (tmp_path / "b.txt").read_text() == "text"
    assert sorted(os.listdir(tmp_path)) == ["b.txt", "fig.gif"] and _mode(tmp_path / "fig.gif") == 0o644
