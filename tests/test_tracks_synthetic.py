"""The synthetic schools' interaction rules (hand-checked single steps), detection knock-out, and the
generating rule run from given frames (the noise-floor reference of tracks_scaling)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from psairl_jax.tracks.synthetic import MODELS, main, model_rollout, model_step, model_turns, synthetic_school

ZONAL, FOV = MODELS["zonal"], MODELS["fov"]


def _step(model, pos, heading, rng=None):
    pos = np.asarray(pos, np.float64)
    return model_step(model, pos, np.asarray(heading, np.float64), np.full(len(pos), 2.0), 1.0 / model.fps, rng)


@pytest.mark.parametrize("model", [ZONAL, FOV])
def test_an_animal_without_neighbours_in_range_keeps_its_heading_up_to_noise(model):
    # 20 body lengths apart, beyond both models' attraction radii (10, 8), far from the walls
    pos, heading = [[-10.0, 0.0], [10.0, 0.0]], [0.3, -2.0]
    _, h, _, omega = _step(model, pos, heading)
    assert np.array_equal(omega, [0.0, 0.0]) and np.allclose(h, heading)
    rng = np.random.default_rng(0)
    turns = np.array([_step(model, pos, heading, rng)[3] for _ in range(400)])
    assert abs(turns.mean()) < 0.25 and 0.8 * model.turn_noise < turns.std() < 1.2 * model.turn_noise


def test_repulsion_pushes_apart_two_animals_closer_than_its_radius():
    # 0.5 apart on x, both heading +y: each sees the other inside the repulsion (1) and alignment (4)
    # zones, none in the attraction zone [1, 10). Left one: desired = (0, 1) + 3 (-1, 0) + (0, 1) = (-3, 2)
    pos = [[-0.25, 0.0], [0.25, 0.0]]
    new, _, _, omega = _step(ZONAL, pos, [math.pi / 2, math.pi / 2])
    expect = 3.0 * (math.atan2(2.0, -3.0) - math.pi / 2)
    assert omega == pytest.approx([expect, -expect], abs=1e-12)
    assert np.linalg.norm(new[1] - new[0]) > 0.5


def test_the_field_of_view_hides_an_animal_behind():
    # A at 0 heading +x; B 3 body lengths away at a bearing of 170 degrees: in the fov model's blind
    # 90-degree cone behind A, so A does not turn; the zonal model (all around) turns A toward B
    behind = [[0.0, 0.0], [-3.0, 0.5]]
    assert _step(FOV, behind, [0.0, 0.0])[3][0] == 0.0
    assert _step(ZONAL, behind, [0.0, 0.0])[3][0] > 0.0
    # in front and to the left (bearing +9.5 degrees, inside the attraction zone): A turns left
    assert _step(FOV, [[0.0, 0.0], [3.0, 0.5]], [0.0, 0.0])[3][0] > 0.0


def test_the_walls_turn_an_animal_back_and_keep_it_inside():
    # fov tank: 60 x 30; an animal 1 body length from the right wall heading into it turns away
    new, _, _, omega = _step(FOV, [[29.0, 0.0], [-20.0, 0.0]], [0.1, 0.0])
    assert omega[0] > 0.0 and omega[1] == 0.0  # desired (1 - 3, ~0.1): turn to the left, toward pi
    rec = synthetic_school(6, 400, seed=2, model="fov")
    assert np.all(np.abs(rec["trajectories"]) <= np.array([30.0, 15.0]) + 1e-9)


def test_the_zonal_and_fov_schools_differ_in_tank_frame_rate_and_alignment():
    z, f = synthetic_school(10, 50, seed=0), synthetic_school(10, 50, seed=0, model="fov")
    assert z["frames_per_second"] == 30.0 and f["frames_per_second"] == 20.0
    assert len(z["setup_points"]["border"]) == 32 and len(f["setup_points"]["border"]) == 4
    assert ZONAL.alignment > 0 and FOV.alignment == 0 and FOV.fov == pytest.approx(1.5 * math.pi)


@pytest.mark.parametrize("model", ["zonal", "fov"])
def test_about_five_percent_of_the_detections_are_knocked_out(model):
    rec = synthetic_school(20, 500, seed=4, missing=0.05, model=model)
    assert abs(np.isnan(rec["trajectories"][..., 0]).mean() - 0.05) < 0.003
    assert np.array_equal(np.isnan(rec["trajectories"][..., 0]), np.isnan(rec["trajectories"][..., 1]))


def test_model_rollout_runs_the_rule_from_start_frames_at_the_data_rate():
    starts = np.zeros((3, 4, 5))
    starts[..., 0] = np.arange(4) * 20.0 - 30.0  # far apart: every animal alone
    starts[..., 3] = 2.0
    xy = model_rollout(FOV, starts, n_steps=5, dt=2.0 / FOV.fps, seed=0)  # 2 model steps per data step
    assert xy.shape == (3, 6, 4, 2) and np.array_equal(xy[:, 0], starts[..., :2])
    step = np.linalg.norm(np.diff(xy, axis=1), axis=-1)
    assert 0.1 < step.mean() < 0.2  # about 2 x 1/20 s x 1.5-2 body lengths per second
    assert np.array_equal(xy, model_rollout(FOV, starts, 5, 2.0 / FOV.fps, seed=0))
    with pytest.raises(ValueError, match="whole number"):
        model_rollout(FOV, starts, 5, dt=0.07, seed=0)


def test_model_turns_drives_the_focal_animal_alone_by_the_noise_free_rule():
    # two animals 0.5 apart, replayed for 3 frames; horizon 1 at the model's own rate: each focal's
    # summed turn is one noise-free step's omega dt from the replayed frame
    replay = np.zeros((3, 2, 5))
    replay[:, 0, 0], replay[:, 1, 0], replay[..., 2], replay[..., 3] = -0.25, 0.25, math.pi / 2, 2.0
    turns = model_turns(ZONAL, replay, [0, 1], horizon=1, dt=1.0 / ZONAL.fps)
    expect = 3.0 * (math.atan2(2.0, -3.0) - math.pi / 2) / ZONAL.fps
    assert turns == pytest.approx(np.array([[expect, -expect]] * 2), abs=1e-12)
    two = model_turns(ZONAL, replay, [0], horizon=2, dt=1.0 / ZONAL.fps)
    assert two[0, 0] > turns[0, 0] > 0  # keeps turning away while the replayed neighbour stays close


def test_the_command_writes_a_school_and_refuses_bad_flags(tmp_path, capsys):
    out = tmp_path / "s.npy"
    assert main(["--model", "fov", "--animals", "5", "--frames", "40", "--missing", "0.05", "--out", str(out)]) == 0
    rec = np.load(out, allow_pickle=True).item()
    assert rec["trajectories"].shape == (40, 5, 2) and rec["frames_per_second"] == 20.0
    assert main(["--model", "boids", "--out", str(tmp_path / "x.npy")]) == 2
    assert "--model" in capsys.readouterr().err and not (tmp_path / "x.npy").exists()


def test_model_turns_equals_stepping_the_whole_frame_with_only_the_focal_simulated():
    rng = np.random.default_rng(5)
    replay = np.zeros((4, 5, 5))
    replay[..., :2] = rng.uniform(-3, 3, (4, 5, 2))
    replay[..., 2], replay[..., 3] = rng.uniform(-np.pi, np.pi, (4, 5)), 1.5
    dt = 1.0 / FOV.fps
    turns = model_turns(FOV, replay, [1], horizon=2, dt=dt)
    for i in range(5):
        me, total = replay[1, i, :4].copy(), 0.0
        for s in range(2):
            frame = replay[1 + s].copy()
            frame[i, :4] = me
            p, h, v, _ = model_step(FOV, frame[:, :2], frame[:, 2], frame[:, 3], dt, None)
            total += np.angle(np.exp(1j * (h[i] - me[2])))
            me = np.array([p[i, 0], p[i, 1], h[i], v[i]])
        assert turns[0, i] == pytest.approx(total, abs=1e-12)
    assert np.abs(turns).max() > 0.01  # the neighbours within 3 body lengths make them turn
