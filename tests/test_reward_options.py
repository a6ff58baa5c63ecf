"""Options of the learned reward: a state-only g(o) (AIRL's disentangled reward)."""

import dataclasses

import jax
import jax.numpy as jnp
import pytest

from psairl_jax.networks import Discriminator
from psairl_jax.train import TrainConfig, Trainer


def test_a_state_only_g_ignores_the_action_and_f_still_depends_on_the_next_observation():
    disc = Discriminator(g_hidden=(8,), h_hidden=(8,), state_only=True)
    obs, nxt = jnp.ones((3, 5)), jnp.linspace(-1, 1, 15).reshape(3, 5)
    params = disc.init(jax.random.key(0), obs, jnp.zeros((3, 2)), nxt, 0.9)
    # g's first layer sees the 5 observation features only (with the action it would be 7 wide)
    assert params["params"]["g_net"]["Dense_0"]["kernel"].shape == (5, 8)
    g = lambda a: disc.apply(params, obs, a, method=Discriminator.g)  # noqa: E731
    assert jnp.array_equal(g(jnp.zeros((3, 2))), g(jnp.full((3, 2), 0.7)))
    f1 = disc.apply(params, obs, jnp.zeros((3, 2)), nxt, 0.9)
    f2 = disc.apply(params, obs, jnp.zeros((3, 2)), nxt + 1.0, 0.9)
    assert not jnp.allclose(f1, f2)


def test_the_trainer_builds_a_state_only_discriminator_from_its_config():
    cfg = TrainConfig(scenario="vicsek", n_agents=3, n_neighbours=2, algo="airl", n_envs=1, n_steps=4,
                      n_iterations=1, n_epochs=1, n_minibatches=1, hidden=(8,), g_hidden=(8,),
                      h_hidden=(8,))  # fmt: skip
    on = Trainer(dataclasses.replace(cfg, g_state_only=True))
    dp = on.init(jax.random.key(0)).disc_params
    o = jnp.ones((2, on.env.obs_size))
    assert float(jnp.max(jnp.abs(on.reward_g(dp, o, jnp.zeros((2, 2))) - on.reward_g(dp, o, jnp.ones((2, 2)))))) == 0.0
    off = Trainer(cfg)
    dp = off.init(jax.random.key(0)).disc_params
    assert float(jnp.max(jnp.abs(off.reward_g(dp, o, jnp.zeros((2, 2))) - off.reward_g(dp, o, jnp.ones((2, 2)))))) > 0
    assert TrainConfig.from_dict(on.config.to_dict()).g_state_only is True


@pytest.mark.parametrize("bad", ["yes", 1])
def test_g_state_only_must_be_a_bool(bad):
    with pytest.raises(ValueError, match="g_state_only must be true or false"):
        TrainConfig(g_state_only=bad).validate()
