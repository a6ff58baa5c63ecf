"""The K-nearest search from nearby cells outward (neighbour_method "knn") gives exactly the dense answer.

Exact means the same neighbour indices in the same order as `dense_nearest` (nearest first, equal
distances by lower index), checked against a stable NumPy sort too, on random, clustered,
lattice (many exact ties), duplicated, seam-hugging and wall-pinned swarms, with radii from a small
fraction of the world to more than all of it. The compiled searches are keyed by their static
shapes (N, K, grid) and cached, so each example only runs them.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from psairl_jax.envs import make
from psairl_jax.envs import neighbours as nb
from psairl_jax.envs.swarm import TORUS, WALLS, EnvParams

# (boundary, N, K, grid cells): grids from one cell (the whole world) to finer than the swarm
SHAPES = [
    (WALLS, 40, 10, 1),
    (TORUS, 40, 10, 3),
    (TORUS, 64, 3, 12),
    (WALLS, 64, 10, 6),
    (TORUS, 300, 10, 11),
    (WALLS, 300, 1, 30),
]
LAYOUTS = ("uniform", "cluster", "lattice", "duplicates", "seams", "walls")


@functools.cache
def searches(boundary: str, n: int, k: int, cells: int):
    """jit((pos [N, 2], world, radius) -> (knn idx [N, K], dense idx [N, K])), world and radius traced."""

    def both(pos, world, radius):
        p = EnvParams(world_size=world, radius=radius)
        return nb.knn_nearest(pos, p, boundary, cells, k)[0], nb.dense_nearest(pos, p, boundary, k)

    return jax.jit(both)


@functools.cache
def pair_d2(boundary: str):
    """jit((pos [N, 2], world) -> [N, N]): the searches' squared distance of every pair (XLA may fuse
    dx * dx + dy * dy into one multiply-add, so NumPy's float32 arithmetic can differ in the last bit)."""
    return jax.jit(
        lambda q, w: nb.pair_disp(q[:, None, 0], q[:, None, 1], q[None, :, 0], q[None, :, 1], w, boundary)[2]
    )


def reference(pos, world: float, radius: float, boundary: str, k: int) -> np.ndarray:
    """[N, k]: visible others sorted by (squared distance, index), a stable NumPy sort; N padding."""
    n = len(pos)
    d2 = np.asarray(pair_d2(boundary)(jnp.asarray(pos), world))
    r2 = np.float32(radius) * np.float32(radius)
    d2 = np.where((d2 <= r2) & ~np.eye(n, dtype=bool), d2, np.inf)
    order = np.argsort(d2, axis=-1, kind="stable")[:, :k]
    return np.where(np.isfinite(np.take_along_axis(d2, order, 1)), order, n)


def swarm(layout: str, n: int, world: float, boundary: str, seed: int) -> np.ndarray:
    """Positions [N, 2] float32 inside [0, world) (torus) or [0, world] (walls)."""
    rng = np.random.default_rng(seed)
    if layout == "uniform":
        pos = rng.uniform(0, world, (n, 2))
    elif layout == "cluster":  # a tight blob, a loose one and a few outliers
        a = rng.normal(0.3 * world, 0.01 * world, (n // 2, 2))
        b = rng.normal(0.7 * world, 0.1 * world, (n - n // 2 - 3, 2))
        pos = np.concatenate([a, b, rng.uniform(0, world, (3, 2))])
    elif layout == "lattice":  # equal spacing: many exact distance ties
        m = math.ceil(math.sqrt(n))
        pos = np.stack(np.meshgrid(np.arange(m), np.arange(m)), -1).reshape(-1, 2)[:n] * (world / m)
    elif layout == "duplicates":  # groups of agents at exactly the same point
        pos = np.repeat(rng.uniform(0, world, (-(-n // 4), 2)), 4, axis=0)[:n]
    elif layout == "seams":  # hugging the edges, where the torus wraps
        pos = rng.uniform(0, 0.04 * world, (n, 2)) * rng.choice([-1.0, 1.0], (n, 2)) % world
    else:  # pinned on the walls and in the corners
        pos = rng.uniform(0, world, (n, 2))
        pos[: n // 3, 0] = 0.0
        pos[n // 3 : n // 2] = world
    pos = np.mod(pos, world) if boundary == TORUS else np.clip(pos, 0, world)
    return pos.astype(np.float32)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    shape=st.sampled_from(SHAPES),
    layout=st.sampled_from(LAYOUTS),
    world=st.sampled_from([1.0, 7.3, 100.0]),
    radius_frac=st.sampled_from([0.02, 0.1, 0.3, 0.7, 1.5]),
    seed=st.integers(0, 2**16),
)
def test_knn_equals_the_dense_search_and_a_numpy_sort(shape, layout, world, radius_frac, seed):
    boundary, n, k, cells = shape
    pos = swarm(layout, n, world, boundary, seed)
    radius = radius_frac * world
    knn, dense = searches(boundary, n, k, cells)(jnp.asarray(pos), world, radius)
    np.testing.assert_array_equal(np.asarray(knn), np.asarray(dense))
    np.testing.assert_array_equal(np.asarray(dense), reference(pos, world, radius, boundary, k))


@pytest.mark.parametrize("boundary", [WALLS, TORUS])
def test_knn_is_exact_at_scale_with_a_wide_radius_through_all_three_stages(boundary):
    """N = 3,000 with R covering the world (rendezvous-like): a tight cluster, sparse agents, ties.

    The first block leaves some agents uncertain (checked), so the far block and the dense rows run.
    """
    n, k, world = 3000, 10, 100.0
    cells = nb.knn_grid_side(world, 70.0, n, k)
    rng = np.random.default_rng(7)
    pos = np.concatenate(
        [rng.uniform(5, 95, (n - 400, 2)), rng.normal(50, 0.05, (300, 2)), rng.uniform(0, 100, (100, 2)) // 10 * 10]
    )
    pos = (np.mod(pos, world) if boundary == TORUS else np.clip(pos, 0, world)).astype(np.float32)
    p = EnvParams(world_size=world, radius=70.0)

    def run(q):
        gr = nb.build_knn_grid(q, p, boundary, cells)
        rows = jnp.arange(n)
        first = nb.block_search(gr, rows, p, boundary, cells, nb.KNN_REACH, k)[1]
        far = nb.block_search(gr, rows, p, boundary, cells, nb.KNN_FAR_REACH, k)[1]
        return nb.knn_nearest(q, p, boundary, cells, k)[0], nb.dense_nearest(q, p, boundary, k), first, far

    knn, dense, first, far = jax.jit(run)(jnp.asarray(pos))
    assert 0 < int(jnp.sum(~first)) < n // 2 and int(jnp.sum(~first & ~far)) > 0
    np.testing.assert_array_equal(np.asarray(knn), np.asarray(dense))


def test_knn_under_vmap_over_swarms_and_world_sizes():
    n, k, cells = 300, 10, 12
    worlds = jnp.array([10.0, 10.0, 20.0])
    pos = jnp.stack([jnp.asarray(swarm(lay, n, 10.0, TORUS, s)) for s, lay in enumerate(LAYOUTS[:3])])

    def both(q, w):
        p = EnvParams(world_size=w, radius=0.4 * w)
        return nb.knn_nearest(q, p, TORUS, cells, k)[0], nb.dense_nearest(q, p, TORUS, k)

    knn, dense = jax.jit(jax.vmap(both))(pos, worlds)
    np.testing.assert_array_equal(np.asarray(knn), np.asarray(dense))


def test_auto_picks_knn_for_a_wide_radius_and_keeps_the_other_methods_selectable():
    rdv, _ = make("rendezvous", n_agents=1000)
    assert rdv.neighbour_method == "knn" and rdv.knn_cells == nb.knn_grid_side(100.0, 70.0, 1000, 10)
    assert make("rendezvous", n_agents=100)[0].neighbour_method == "dense"
    assert make("vicsek", n_agents=1000, world_size=10.0)[0].neighbour_method == "grid"  # R = 0.3: narrow
    assert make("rendezvous", n_agents=1000, neighbour_method="dense")[0].neighbour_method == "dense"
    assert make("vicsek", n_agents=50, neighbour_method="knn")[0].neighbour_method == "knn"
    assert make("rendezvous", n_agents=1000, world_size=300.0, neighbour_method="grid")[0].neighbour_method == "grid"


def test_the_knn_grid_and_its_work_do_not_depend_on_the_radius_once_it_is_wide():
    for n in (1000, 100_000):
        sides = {nb.knn_grid_side(100.0, r, n, 10) for r in (20.0, 70.0, 1e4)}
        assert len(sides) == 1
        g = sides.pop()
        assert nb.knn_slots(nb.KNN_REACH, n, g, 10) <= 96  # candidates per agent, flat in N


@pytest.mark.parametrize("name,extra", [("rendezvous", {}), ("vicsek", {"world_size": 8.0})])
def test_knn_env_observations_and_rewards_equal_the_dense_env(name, extra):
    n = 300
    fast, p = make(name, n_agents=n, neighbour_method="knn", **extra)
    slow, _ = make(name, n_agents=n, neighbour_method="dense", **extra)
    key = jax.random.key(3)

    def roll(env):
        obs, state = env.reset(key, p)
        for t in range(3):  # the same random actions for both: only the search differs
            obs, state, reward, _ = env.step_env(key, state, env.random_action(jax.random.key(t), p), p)
        return obs, state.pos, reward

    (fo, fp, fr), (so, sp, sr) = jax.jit(lambda: (roll(fast), roll(slow)))()
    np.testing.assert_array_equal(np.asarray(fp), np.asarray(sp))
    np.testing.assert_array_equal(np.asarray(fo), np.asarray(so))
    np.testing.assert_array_equal(np.asarray(fr), np.asarray(sr))


@pytest.mark.parametrize("n,n_cells,spread", [(5000, 2**22, 2**22), (7000, 2**21, 3), (3000, 2**10, 2**10)])
def test_sort_by_cell_is_a_permutation_sorted_by_cell_when_the_packed_key_does_not_fit(n, n_cells, spread):
    """Large swarms on fine grids: the sort key keeps only the index's low bits (many equal keys when few
    cells are used); the result must still be a permutation ordered by cell."""
    ids = jax.random.randint(jax.random.key(n), (n,), 0, spread)
    order, cells = (np.asarray(a) for a in jax.jit(lambda c: nb.sort_by_cell(c, n_cells))(ids))
    np.testing.assert_array_equal(np.sort(order), np.arange(n))
    np.testing.assert_array_equal(np.asarray(ids)[order], cells)
    assert np.all(np.diff(cells) >= 0)
