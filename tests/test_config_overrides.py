"""config.with_overrides: overrides of a training config keep its budget in agent-steps."""

import pytest

from psairl_jax.config import PAPER_VARIANT, default_airl_config, with_overrides


def test_overrides_keep_the_budget_in_agent_steps_unless_they_set_the_iterations():
    cfg = default_airl_config("vicsek", 10)  # 8 envs x 100 steps x 10 agents = 8,000 agent-steps an iteration
    assert (cfg.n_envs, cfg.n_steps, cfg.n_iterations) == (8, 100, 200)  # the shipped 1.6 M agent-steps
    assert with_overrides(cfg, {}) is cfg
    half = with_overrides(cfg, {"n_envs": 4, "policy_warmup": 20})
    assert (half.n_envs, half.airl.policy_warmup, half.n_iterations) == (4, 20, 400)  # 1.6 M / 4,000
    fixed = with_overrides(cfg, {"n_envs": 4, "n_iterations": 7})
    assert fixed.n_iterations == 7
    assert with_overrides(cfg, {"lr": 1e-4}).hparams.lr == pytest.approx(1e-4)
    with pytest.raises(ValueError, match="no_such_field"):
        with_overrides(cfg, {"no_such_field": 1})


@pytest.mark.parametrize(
    ("scenario", "agents", "warmup"),
    [
        ("vicsek", 5, 20),
        ("vicsek", 9, 20),
        ("vicsek", 10, 0),
        ("vicsek", 20, 0),
        ("rendezvous", 5, 0),
    ],
)
def test_small_vicsek_swarms_ramp_the_policy_in_and_the_paper_variant_does_not(scenario, agents, warmup):
    cfg = default_airl_config(scenario, agents)
    assert cfg.airl.policy_warmup == warmup
    assert with_overrides(cfg, PAPER_VARIANT).airl.policy_warmup == 0  # the paper trains at full step from update 1
