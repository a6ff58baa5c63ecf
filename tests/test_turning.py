"""The turning-side scores as the field reports them (tracks.turning): accuracy, the majority side, the
gain over it, the AUC and the Gaussian policy's probability of turning left, on hand-made data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from psairl_jax.tracks import PartKinematics
from psairl_jax.tracks.turning import auc, left_probability, side_scores, turning_pairs


def test_auc_on_a_tiny_hand_made_set():
    # positives 0.35, 0.8 against negatives 0.1, 0.4: 3 of the 4 (positive, negative) pairs ordered
    assert auc([0.1, 0.4, 0.35, 0.8], [False, False, True, True]) == pytest.approx(0.75)
    assert auc([1.0, 1.0, 0.0], [True, False, False]) == pytest.approx(0.75)  # a tie counts 1/2
    assert auc([3.0, 2.0, 1.0], [True, True, False]) == 1.0 and auc([1.0, 2.0], [True, False]) == 0.0
    assert auc([1.0, 2.0], [True, True]) is None


def test_left_probability_of_a_gaussian_policy_in_closed_form():
    assert left_probability(0.0, 0.3) == pytest.approx(0.5)
    assert left_probability([0.3, -0.3], 0.3) == pytest.approx([0.8413447, 0.1586553], abs=1e-6)  # Phi(+-1)
    # 4 steps: the summed turn's std is 2 step stds, so a summed mean of 0.6 is again one std
    assert left_probability(0.6, 0.3, horizon=4) == pytest.approx(0.8413447, abs=1e-6)


def _kin(omega):
    """PartKinematics whose only content that matters here: actions' omega [T - 1, N], all valid."""
    w = np.asarray(omega, np.float64)
    t1, n = w.shape
    actions = np.stack([np.ones_like(w), w], -1)
    z = np.zeros((t1 + 1, n))
    return PartKinematics(np.zeros((t1 + 1, n, 2)), np.zeros((t1 + 1, n, 5)), z == 0, actions, w == w)


def test_accuracy_majority_and_gain_on_a_hand_made_sequence():
    # one-step horizon (dt 1 s, horizon 1 s): the side is sign(omega_t); animal 0's last turn is 0, unscored
    kin = _kin(np.array([[1.0, -2.0], [-1.0, -2.0], [1.0, -2.0], [1.0, 3.0], [0.0, 1.0]]))
    pairs = turning_pairs(kin, 1.0, 1.0, max_pairs=100)
    assert pairs.horizon == 1 and pairs.n_pairs == 9
    assert pairs.majority == pytest.approx(5 / 9)  # 5 left turns, 4 right
    always_left = side_scores(np.ones((5, 2)), pairs)
    assert always_left["accuracy"] == pytest.approx(5 / 9) and always_left["gain"] == pytest.approx(0.0)
    truth = np.sign(kin.actions[..., 1])
    one_wrong = truth.copy()
    one_wrong[0, 0] = -1.0
    s = side_scores(one_wrong, pairs)
    assert s["accuracy"] == pytest.approx(8 / 9) and s["gain"] == pytest.approx(8 / 9 - 5 / 9)
    # 4 right positives above the 4 negatives (16 pairs); the wrong one ties with them (4 x 1/2): 18 / 20
    assert s["auc"] == pytest.approx(0.9)
    still = side_scores(np.zeros((5, 2)), pairs)  # no turn at all: 1/2 each
    assert still["accuracy"] == pytest.approx(0.5) and still["auc"] == pytest.approx(0.5)
    # the AUC from the probabilities: ranks as the turns when the policy's std is one
    probs = left_probability(one_wrong, 1.0)
    assert side_scores(one_wrong, pairs, probs)["auc"] == pytest.approx(s["auc"])


def test_a_two_step_side_is_the_sign_of_the_summed_turn():
    kin = _kin(np.array([[1.0, 1.0], [-3.0, 1.0], [1.0, -0.5]]))
    pairs = turning_pairs(kin, 0.5, 1.0, max_pairs=100)  # 1 s at dt 0.5 s: two transitions
    assert pairs.horizon == 2
    assert pairs.side.tolist() == [[-1, 1], [-1, 1]] and math.isclose(pairs.majority, 0.5)
