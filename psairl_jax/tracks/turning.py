"""Turning-side accuracy: does a method turn the focal animal the way the animal turned (Heras et al. 2019)?

For a held-out frame t and a focal animal tracked over the next h = round(horizon / dt) transitions,
the animal's side is the sign of its summed turning over them, sum_s omega_{t+s} dt. The method
then drives the focal animal alone for h steps from its real state at t, its neighbours replayed
from the recording (absent ones parked out of reach), and its side is the sign of its own summed
(clipped) turning. The accuracy is the fraction of (frame, focal) pairs where the sides agree (a
method that does not turn at all scores 1/2 there). The chance level is 1/2; always answering the
more frequent side scores `majority`.
Axes: T frames, N animals, F scored frames.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import ndtr  # the standard normal CDF (scipy comes with jax)
from scipy.stats import rankdata

from psairl_jax.tracks import PartKinematics


@dataclasses.dataclass(frozen=True)
class TurnPairs:
    """The scored (frame, focal) pairs of a part: frames [F] int, ok [F, N] bool (scored pairs),
    side [F, N] in {-1, 0, +1} (the animal's turning side; 0 where not scored), horizon (steps)."""

    frames: np.ndarray
    ok: np.ndarray
    side: np.ndarray
    horizon: int

    @property
    def n_pairs(self) -> int:
        return int(self.ok.sum())

    @property
    def majority(self) -> float:
        """Accuracy of always answering the more frequent side."""
        left = float(np.mean(self.side[self.ok] > 0)) if self.n_pairs else 0.5
        return max(left, 1.0 - left)


def turning_pairs(kin: PartKinematics, dt: float, horizon_s: float, max_pairs: int) -> TurnPairs:
    """Pairs whose h transitions from t are all measured and turn (a nonzero sum), on at most
    max(1, max_pairs // N) frames spread evenly over those that have any."""
    h = max(1, int(round(horizon_s / dt)))
    v, w = kin.valid, kin.actions[..., 1]
    n_t, n = v.shape
    if n_t < h:
        return TurnPairs(np.zeros(0, int), np.zeros((0, n), bool), np.zeros((0, n), int), h)
    c = np.concatenate([np.zeros((1, n)), np.cumsum(v, axis=0)])
    full = (c[h:] - c[:-h]) == h  # [n_t - h + 1, N]: transitions t .. t + h - 1 all valid
    cw = np.concatenate([np.zeros((1, n)), np.cumsum(np.where(v, w, 0.0), axis=0)])
    turn = (cw[h:] - cw[:-h]) * dt
    ok = full & (turn != 0.0)
    frames = np.flatnonzero(ok.any(axis=1))
    keep = max(1, max_pairs // n)
    if frames.size > keep:
        frames = frames[np.unique(np.round(np.linspace(0, frames.size - 1, keep)).astype(int))]
    ok = ok[frames]
    return TurnPairs(frames, ok, np.where(ok, np.sign(turn[frames]), 0).astype(int), h)


def simulate_turns(env, params, replay, frames, horizon: int, act) -> jax.Array:
    """Summed turning [F, N] of each focal animal driven by act(key, obs, state) -> [N, 2] for `horizon`
    steps from replay[t] (frames [F] int), the others replayed from replay [T, N, 5] (x, y, phi, v,
    omega; absent ones parked). Deterministic acts only: every step gets the same key."""
    replay = jnp.asarray(replay, jnp.float32)
    n = replay.shape[1]
    key = jax.random.key(0)

    def one_frame(t):
        def one_focal(i):
            def body(sim, s):
                frame = jax.lax.dynamic_index_in_dim(replay, t + s, keepdims=False).at[i].set(sim)
                state = env.state_from_array(frame)
                new = env.dynamics(state, act(key, env.observe(state, params), state), params)
                row = jnp.concatenate([new.pos[i], jnp.stack([new.heading[i], new.speed[i], new.omega[i]])])
                return row, new.omega[i] * params.dt

            _, turn = jax.lax.scan(body, replay[t, i], jnp.arange(horizon))
            return jnp.sum(turn)

        return jax.vmap(one_focal)(jnp.arange(n))

    return jax.lax.map(one_frame, jnp.asarray(frames, jnp.int32))


def accuracy(turns, pairs: TurnPairs) -> float | None:
    """Fraction of scored pairs where sign(turns [F, N]) equals the animal's side (a zero turn counts 1/2)."""
    if pairs.n_pairs == 0:
        return None
    s = np.sign(np.asarray(turns, np.float64))
    score = np.where(s == 0, 0.5, (s == pairs.side).astype(np.float64))
    out = float(score[pairs.ok].mean())
    return out if math.isfinite(out) else None


# --------------------------------------------------------------------------------------------------
# The field's scores (Heras et al. 2019): accuracy at a horizon, the majority side, the gain, an AUC
# --------------------------------------------------------------------------------------------------


def left_probability(mean_turn, step_std, horizon: int = 1) -> np.ndarray:
    """P(the summed turn of `horizon` steps > 0), the summed turn taken as Gaussian with mean
    mean_turn [...] and variance horizon x step_std^2 (step_std: the policy's std of one step's turn,
    omega std x dt). For one step this is exact for a Gaussian policy over omega: P(omega > 0) =
    Phi(mu / sigma), unchanged by the symmetric clip to the action box. For h > 1 steps it treats the
    steps' noises as independent and ignores their feedback on the later states and the clip: the
    mean is the mean-action rollout's summed turn. A positive turn is to the left (counter-clockwise);
    P(right) = 1 - P(left), and the AUC below is the same either way."""
    z = np.asarray(mean_turn, np.float64) / (float(step_std) * math.sqrt(max(int(horizon), 1)))
    return ndtr(z)


def auc(scores, labels) -> float | None:
    """Area under the ROC curve of scores [M] for the binary labels [M] (True = positive): the chance
    that a random positive scores above a random negative, ties counted 1/2 (Mann-Whitney U / n+ n-).
    None when one class is empty."""
    s = np.asarray(scores, np.float64).ravel()
    y = np.asarray(labels, bool).ravel()
    pos, neg = s[y], s[~y]
    if pos.size == 0 or neg.size == 0:
        return None
    r = rankdata(np.concatenate([pos, neg]))  # 1-based, ties get their average rank
    u = r[: pos.size].sum() - pos.size * (pos.size + 1) / 2.0
    return float(u / (pos.size * neg.size))


def side_scores(turns, pairs: TurnPairs, left_prob=None) -> dict:
    """{accuracy, majority, gain (accuracy - majority), auc} of a method's summed turns [F, N] on the
    scored pairs; the AUC ranks the pairs by left_prob [F, N] (the policy's probability of turning
    left, left_probability) when given, else by the summed turn itself (a deterministic rule)."""
    acc = accuracy(turns, pairs)
    score = np.asarray(turns if left_prob is None else left_prob, np.float64)
    area = auc(score[pairs.ok], pairs.side[pairs.ok] > 0) if pairs.n_pairs else None
    return {
        "accuracy": acc,
        "majority": pairs.majority,
        "gain": None if acc is None else acc - pairs.majority,
        "auc": area,
    }


@dataclasses.dataclass(frozen=True)
class TurnScorer:
    """The turning side at several horizons of one held-out part: pairs {horizon_s: TurnPairs}, and
    per horizon one compiled simulation for policies, policy(params, norm) -> turns [F, N], and one
    for the arena's rule, rule(arena params) -> turns [F, N] (simulate_turns)."""

    pairs: dict
    policy: dict
    rule: dict
    dt: float

    def scores(self, name_turns: dict, left_step_std: dict | None = None) -> dict:
        """{method: {horizon (str, seconds): side_scores}} from {method: {horizon_s: turns}};
        left_step_std {method: std of one step's turn (omega std x dt)} gives that method's AUC from
        its probability of turning left (left_probability), else from its summed turn."""
        out = {}
        for m, by_h in name_turns.items():
            out[m] = {}
            for h, turns in by_h.items():
                pairs = self.pairs[h]
                std = (left_step_std or {}).get(m)
                prob = None if std is None else left_probability(np.asarray(turns), std, pairs.horizon)
                out[m][f"{h:g}"] = side_scores(np.asarray(turns), pairs, prob)
        return out


def make_turn_scorer(env, test_params, kin: PartKinematics, replay, dt: float, horizons, max_pairs: int, act_of):
    """TurnScorer over the horizons (seconds) for the part kin (replay [T, N, 5]: its frames with absent
    animals parked); act_of(policy params, norm) -> a deterministic act(key, obs, state)."""
    pairs = {float(h): turning_pairs(kin, dt, float(h), max_pairs) for h in horizons}

    def policy_sim(p):
        return jax.jit(
            lambda params, norm: simulate_turns(env, test_params, replay, p.frames, p.horizon, act_of(params, norm))
        )

    def rule_sim(p):
        from psairl_jax.evaluate import expert_act

        return jax.jit(lambda ap: simulate_turns(env, ap, replay, p.frames, p.horizon, expert_act(env, ap)))

    return TurnScorer(
        pairs, {h: policy_sim(p) for h, p in pairs.items()}, {h: rule_sim(p) for h, p in pairs.items()}, float(dt)
    )
