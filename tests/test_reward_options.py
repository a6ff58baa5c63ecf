"""Options of the learned reward: a state-only g(o) (AIRL's disentangled reward)."""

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
    cfg = TrainConfig.from_flat(
        scenario="vicsek",
        n_agents=3,
        n_neighbours=2,
        algo="airl",
        n_envs=1,
        n_steps=4,
        n_iterations=1,
        n_epochs=1,
        n_minibatches=1,
        hidden=(8,),
        g_hidden=(8,),
        h_hidden=(8,),
    )
    on = Trainer(cfg.with_fields(g_state_only=True))
    dp = on.init(jax.random.key(0)).disc_params
    o = jnp.ones((2, on.env.obs_size))
    assert float(jnp.max(jnp.abs(on.reward_g(dp, o, jnp.zeros((2, 2))) - on.reward_g(dp, o, jnp.ones((2, 2)))))) == 0.0
    off = Trainer(cfg)
    dp = off.init(jax.random.key(0)).disc_params
    assert float(jnp.max(jnp.abs(off.reward_g(dp, o, jnp.zeros((2, 2))) - off.reward_g(dp, o, jnp.ones((2, 2)))))) > 0
    assert TrainConfig.from_dict(on.config.to_dict()).airl.g_state_only is True


@pytest.mark.parametrize("bad", ["yes", 1])
def test_g_state_only_must_be_a_bool(bad):
    with pytest.raises(ValueError, match="g_state_only must be true or false"):
        TrainConfig.from_flat(algo="airl", g_state_only=bad).validate()


def test_the_mixture_density_of_policy_and_uniform_negatives_is_hand_computed():
    from psairl_jax.airl import mixture_log_pi

    log_pi = jnp.log(jnp.array([0.5, 2.0, 0.3]))
    u = jnp.array([[0.1, -0.2], [0.9, 0.0], [1.0, 0.3]])  # the last one sits on the speed bound
    got = mixture_log_pi(log_pi, u, 0.25, on_bound_mass=True)
    # m = 0.75 pi + 0.25 * (1/2)^2 inside the box; on a bound the uniform part has no mass
    want = jnp.log(jnp.array([0.75 * 0.5 + 0.0625, 0.75 * 2.0 + 0.0625, 0.75 * 0.3]))
    assert jnp.allclose(got, want, atol=1e-6)
    # scored as densities (the Gaussian likelihood) the bound is not special
    dens = mixture_log_pi(log_pi, u, 0.25, on_bound_mass=False)
    assert float(dens[2]) == pytest.approx(float(jnp.log(0.75 * 0.3 + 0.0625)), abs=1e-6)
    assert jnp.array_equal(mixture_log_pi(log_pi, u, 0.0, True), log_pi)


def test_uniform_negatives_are_counterfactual_steps_from_the_rollouts_states():
    cfg = TrainConfig.from_flat(
        scenario="vicsek",
        n_agents=3,
        n_neighbours=2,
        algo="airl",
        n_envs=2,
        n_steps=5,
        n_iterations=1,
        n_epochs=1,
        n_minibatches=1,
        hidden=(8,),
        g_hidden=(8,),
        h_hidden=(8,),
        disc_uniform_frac=0.5,
    )
    tr = Trainer(cfg)
    r = tr.init(jax.random.key(0))
    _, traj, _ = tr._collect(r, jax.random.key(1))
    assert traj.u_uniform.shape == (5, 2, 3, 2) and traj.next_obs_uniform.shape == traj.next_obs.shape
    assert float(jnp.max(jnp.abs(traj.u_uniform))) <= 1.0 and float(jnp.std(traj.u_uniform)) > 0.4
    # the first step's counterfactual starts from the runner's state: redo it by hand
    state0 = jax.tree.map(lambda x: x, r.env_state)
    from psairl_jax.rollout import to_env_action

    obs, *_ = jax.vmap(tr.env.step_env, (0, 0, 0, None))(
        jax.random.split(jax.random.key(2), 2), state0, to_env_action(traj.u_uniform[0], tr.env_params), tr.env_params
    )
    # Vicsek steps are deterministic given the action, so the key does not matter
    assert jnp.allclose(obs, traj.next_obs_uniform[0], atol=1e-5)
    assert not jnp.allclose(traj.next_obs_uniform[0], traj.next_obs[0], atol=1e-3)
    # without the option nothing extra is stored
    assert Trainer(cfg.with_fields(disc_uniform_frac=0.0))._collect(r, jax.random.key(1))[1].u_uniform is None
