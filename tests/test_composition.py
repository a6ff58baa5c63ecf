"""Trainer by composition: the environment and a frozen reward are arguments, not subclasses."""

import jax
import jax.numpy as jnp
import pytest

from psairl_jax.envs import make
from psairl_jax.train import TrainConfig, Trainer

CFG = TrainConfig.from_flat(
    scenario="vicsek",
    n_agents=3,
    n_neighbours=2,
    n_envs=2,
    n_steps=6,
    n_iterations=1,
    n_epochs=1,
    n_minibatches=1,
    hidden=(8,),
)


def test_a_given_environment_is_the_one_trained_in():
    # a wider world than the config's scenario default: the runner's env params must be the given ones
    env, params = make("vicsek", n_agents=3, n_neighbours=2, world_size=7.0)
    trainer = Trainer(CFG, env, params)
    assert trainer.env is env and float(trainer.env_params.world_size) == 7.0
    r, m = jax.jit(trainer.iteration)(trainer.init(jax.random.key(0)), CFG.hparams)
    # the default world is 1 x 1: positions beyond it exist only in the given one
    assert bool(m["finite"]) and 1.0 < float(jnp.max(r.env_state.pos)) <= 7.0


def test_a_mismatched_environment_and_half_given_pairs_are_refused():
    env, params = make("vicsek", n_agents=4, n_neighbours=2)
    with pytest.raises(ValueError, match="N=3, K=2 but the environment has N=4, K=2"):
        Trainer(CFG, env, params)
    with pytest.raises(ValueError, match="both env and env_params"):
        Trainer(CFG, env)


def test_a_frozen_reward_replaces_the_environment_reward_and_sees_the_clipped_action():
    seen = {}

    def reward_fn(rp, obs, u, next_obs):
        seen["max_abs_u"] = jnp.max(jnp.abs(u))
        return rp * jnp.ones(obs.shape[0]) + 0.0 * next_obs[:, 0]

    trainer = Trainer(CFG.with_fields(init_log_std=1.5), reward_fn=reward_fn)  # wide samples leave the box
    base = trainer.init(jax.random.key(0))
    _, m = trainer.iteration(base.replace(disc_params=jnp.asarray(0.25)), CFG.hparams)
    assert float(m["true_reward"]) == pytest.approx(0.25)  # the mean reward PPO was given
    assert float(seen["max_abs_u"]) <= 1.0
    # the environment's return is still what `mean_return` tracks: Vicsek's order parameter is in [0, 1]
    _, m_env = Trainer(CFG).iteration(Trainer(CFG).init(jax.random.key(0)), CFG.hparams)
    assert float(m_env["true_reward"]) != pytest.approx(0.25)


def test_a_frozen_reward_is_for_ps_ppo_only():
    with pytest.raises(ValueError, match="PS-PPO"):
        Trainer(CFG.with_fields(algo="airl"), reward_fn=lambda *a: 0.0)
