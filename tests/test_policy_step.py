"""The PS-AIRL policy step controls: the warm-up ramp after the freeze (`policy_warmup`) and the KL
stop (`target_kl`), each of which only touches the policy's updates."""

import dataclasses

import jax
import numpy as np
import pytest

from psairl_jax.engine.program import TrainConfig, Trainer, expert_from_demos
from psairl_jax.evaluate import expert_act
from psairl_jax.pipeline import collect_demos

TINY = TrainConfig.from_flat(
    scenario="vicsek",
    n_agents=3,
    n_neighbours=2,
    env_overrides=(("max_steps", 12),),
    algo="airl",
    n_envs=2,
    n_steps=8,
    n_iterations=3,
    n_epochs=2,
    n_minibatches=4,
    disc_steps=2,
    disc_batch=16,
    g_hidden=(8,),
    action_likelihood="censored",
)


@pytest.fixture(scope="module")
def expert():
    trainer = Trainer(TINY)
    env, params = trainer.env, trainer.env_params
    demos = collect_demos(env, params, expert_act(env, params), jax.random.key(5), 2, seed=0, score=None, source="rule")
    return expert_from_demos(demos, params)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_policy_step_is_zero_while_frozen_then_ramps_linearly_over_the_warm_up():
    t = Trainer(TINY.with_fields(policy_freeze=2, policy_warmup=4))
    # iteration i (0-based) after a 2-iteration freeze: (i - 2 + 1) / 4, clipped to [0, 1]
    want = [0.0, 0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    got = [float(t._policy_step(np.int32(i))) for i in range(8)]
    np.testing.assert_allclose(got, want)
    no_ramp = Trainer(TINY.with_fields(policy_freeze=2))
    assert [float(no_ramp._policy_step(np.int32(i))) for i in range(4)] == [0.0, 0.0, 1.0, 1.0]
    ppo = Trainer(TINY.with_fields(algo="ppo"))  # PS-PPO has no freeze or warm-up to set
    assert float(ppo._policy_step(np.int32(0))) == 1.0


def test_a_half_step_moves_the_policy_half_as_far_and_leaves_the_value_update_alone(expert):
    cfg = TINY.with_fields(n_epochs=1, n_minibatches=1)
    t = Trainer(cfg)
    r0 = jax.jit(t.init)(jax.random.key(1), cfg.hparams, expert)
    orig = t._policy_step

    @jax.jit
    def scaled(r, scale):  # one program: the scale is traced
        t._policy_step = lambda it: orig(it) * scale
        return t.iteration(r, cfg.hparams, expert)[0]

    steps = {s: scaled(r0, np.float32(s)) for s in (1.0, 0.5)}
    start = _leaves(r0.params["policy"])
    full = [b - a for a, b in zip(start, _leaves(steps[1.0].params["policy"]), strict=True)]
    half = [b - a for a, b in zip(start, _leaves(steps[0.5].params["policy"]), strict=True)]
    assert max(np.abs(d).max() for d in full) > 1e-5
    for f, h in zip(full, half, strict=True):
        np.testing.assert_allclose(h, 0.5 * f, rtol=1e-3, atol=1e-7)  # float32 rounding of params ~0.1
    for a, b in zip(_leaves(steps[1.0].params["value"]), _leaves(steps[0.5].params["value"]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_target_kl_stops_the_policy_after_the_first_minibatch_past_it_and_the_value_keeps_learning(expert):
    hp_off = TINY.hparams
    hp_tiny = dataclasses.replace(TINY.hparams, target_kl=1e-12)
    t = Trainer(TINY)
    r0 = jax.jit(t.init)(jax.random.key(2), hp_off, expert)
    iteration = jax.jit(t.iteration)  # hp is traced: one program for the three limits
    r_off, m_off = iteration(r0, hp_off, expert)
    r_tiny, m_tiny = iteration(r0, hp_tiny, expert)
    # off: all 2 x 4 minibatches update the policy. A tiny limit: the first minibatch has KL 0 (the
    # rollout's own policy) and updates; the second measures KL > 0 and stops this and the rest.
    assert float(m_off["policy_updates"]) == 1.0
    assert float(m_tiny["policy_updates"]) == pytest.approx(1 / 8)
    moved = [
        np.abs(b - a).max() for a, b in zip(_leaves(r0.params["policy"]), _leaves(r_tiny.params["policy"]), strict=True)
    ]
    assert max(moved) > 0.0
    far = [
        np.abs(b - a).max() for a, b in zip(_leaves(r0.params["policy"]), _leaves(r_off.params["policy"]), strict=True)
    ]
    assert max(far) > 2 * max(moved)  # eight steps go further than one
    for a, b in zip(_leaves(r0.params["value"]), _leaves(r_tiny.params["value"]), strict=True):
        assert not np.array_equal(a, b)
    # a limit no step reaches changes nothing
    r_big, _ = iteration(r0, dataclasses.replace(TINY.hparams, target_kl=1e6), expert)
    for a, b in zip(_leaves(r_off.params), _leaves(r_big.params), strict=True):
        np.testing.assert_array_equal(a, b)


def test_negative_policy_warmup_and_target_kl_are_refused():
    with pytest.raises(ValueError, match="policy_warmup"):
        TINY.with_fields(policy_warmup=-1).validate()
    with pytest.raises(ValueError, match="target_kl"):
        TINY.with_fields(hparams=dataclasses.replace(TINY.hparams, target_kl=-0.1)).validate()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--seeds", "0,x"], "--seeds takes integers"),
        (["--set", "lr"], "expected FIELD=VALUE"),
        (["--set", "lr={"], "the value is not JSON"),
        (["--set", "no_such_field=1"], "unknown training setting"),
        (["--set", "policy_warmup=-2"], "policy_warmup must be at least 0"),
        (["--agents", "1"], "--agents must be at least 2"),
    ],
)
def test_the_screen_refuses_bad_input_in_one_sentence_before_training(tmp_path, capsys, argv, message):
    import os
    import sys

    sys.path.insert(
        0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments", "screens")
    )
    import policy_step_screen

    out = tmp_path / "screen.jsonl"
    assert policy_step_screen.main(["--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def _adam_mu(opt_state):
    """The policy's first moments in the shared Adam's state (optim.adam_optimizer's chain)."""
    found = jax.tree.leaves(opt_state, is_leaf=lambda s: hasattr(s, "mu"))
    (state,) = [s for s in found if hasattr(s, "mu")]
    return _leaves(state.mu["policy"])


def test_adam_through_freeze_lets_the_moments_follow_the_frozen_policys_gradients(expert):
    """Frozen either way (the policy does not move); by default its Adam moments stay 0 while the shared
    step count runs on, with adam_through_freeze they hold its gradients when the freeze ends."""
    got = {}
    for through in (False, True):
        cfg = TINY.with_fields(n_iterations=2, policy_freeze=2, adam_through_freeze=through)
        t = Trainer(cfg)
        r0 = jax.jit(t.init)(jax.random.key(3), cfg.hparams, expert)
        r2 = jax.jit(lambda r, t=t, cfg=cfg: t.run(r, cfg.hparams, expert, 2))(r0)[0]
        for a, b in zip(_leaves(r0.params["policy"]), _leaves(r2.params["policy"]), strict=True):
            np.testing.assert_array_equal(a, b)
        got[through] = max(np.abs(m).max() for m in _adam_mu(r2.opt_state))
        assert not np.array_equal(_leaves(r0.params["value"])[0], _leaves(r2.params["value"])[0])
    assert got[False] == 0.0 and got[True] > 1e-6


def test_adam_through_freeze_must_be_a_bool():
    with pytest.raises(ValueError, match="adam_through_freeze must be true or false"):
        TINY.with_fields(adam_through_freeze=1).validate()
