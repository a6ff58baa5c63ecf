import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.networks import Discriminator, PolicyNet, ValueNet, action_distribution, entropy, log_prob

B, D, A = 5, 7, 2


@pytest.fixture
def obs():
    return jax.random.normal(jax.random.key(0), (B, D))


def test_policy_outputs_mean_and_broadcast_log_std_of_batch_shape(obs):
    net = PolicyNet(hidden=(16, 16), action_dim=A, init_log_std=-0.3)
    params = net.init(jax.random.key(1), obs)
    mean, log_std = net.apply(params, obs)
    assert mean.shape == (B, A) and log_std.shape == (B, A)
    assert params["params"]["log_std"].shape == (A,)
    np.testing.assert_allclose(log_std, -0.3)
    # The mean head has gain 0.01, so initial means are close to zero.
    assert float(jnp.max(jnp.abs(mean))) < 0.1


def test_policy_log_std_is_state_independent_and_follows_the_parameter(obs):
    net = PolicyNet(hidden=(8,), action_dim=3)
    params = net.init(jax.random.key(1), obs)
    params = jax.tree_util.tree_map(lambda x: x, params)
    params["params"]["log_std"] = jnp.array([0.1, -0.2, 0.3])
    _, log_std = net.apply(params, obs)
    np.testing.assert_allclose(log_std, np.tile([0.1, -0.2, 0.3], (B, 1)), rtol=1e-6)


def test_policy_initial_biases_are_zero(obs):
    params = PolicyNet().init(jax.random.key(2), obs)
    biases = [leaf for path, leaf in jax.tree_util.tree_leaves_with_path(params) if "bias" in str(path[-1])]
    assert len(biases) == 3
    for b in biases:
        np.testing.assert_array_equal(b, 0.0)


def test_value_net_returns_one_value_per_sample(obs):
    net = ValueNet(hidden=(16,))
    params = net.init(jax.random.key(3), obs)
    assert net.apply(params, obs).shape == (B,)


def test_log_prob_matches_the_diagonal_gaussian_formula_at_a_chosen_point():
    mean = jnp.array([[1.0, -2.0]])
    log_std = jnp.array([[0.0, jnp.log(2.0)]])
    a = jnp.array([[2.0, 0.0]])
    # dim 0: z = 1, sigma = 1; dim 1: z = 1, sigma = 2.
    expected = -0.5 * 1.0 - 0.5 * np.log(2 * np.pi) + (-0.5 * 1.0 - np.log(2.0) - 0.5 * np.log(2 * np.pi))
    np.testing.assert_allclose(log_prob(mean, log_std, a), [expected], rtol=1e-6)
    np.testing.assert_allclose(action_distribution(mean, log_std).log_prob(a), [expected], rtol=1e-6)


def test_entropy_matches_closed_form_and_distrax():
    log_std = jnp.array([[0.0, np.log(2.0)], [-1.0, -1.0]])
    expected = [np.log(2.0) + np.log(2 * np.pi * np.e), -2.0 + np.log(2 * np.pi * np.e)]
    np.testing.assert_allclose(entropy(log_std), expected, rtol=1e-6)
    np.testing.assert_allclose(action_distribution(jnp.zeros_like(log_std), log_std).entropy(), expected, rtol=1e-6)


def test_discriminator_f_equals_g_plus_gamma_h_next_minus_h(obs):
    k1, k2 = jax.random.split(jax.random.key(4))
    act = jax.random.normal(k1, (B, A))
    next_obs = jax.random.normal(k2, (B, D))
    disc = Discriminator(h_hidden=(16, 16))
    params = disc.init(jax.random.key(5), obs, act, next_obs, 0.99)
    f = disc.apply(params, obs, act, next_obs, 0.9)
    g = disc.apply(params, obs, act, method=Discriminator.g)
    h = disc.apply(params, obs, method=Discriminator.h)
    h_next = disc.apply(params, next_obs, method=Discriminator.h)
    assert f.shape == g.shape == h.shape == (B,)
    np.testing.assert_allclose(f, g + 0.9 * h_next - h, rtol=1e-5, atol=1e-6)
    # f depends on gamma only through h(o'), so f(0.9) - f(0.5) = 0.4 h(o').
    f_half = disc.apply(params, obs, act, next_obs, 0.5)
    np.testing.assert_allclose(f - f_half, 0.4 * h_next, rtol=1e-4, atol=1e-6)


def test_discriminator_g_is_linear_by_default(obs):
    act = jax.random.normal(jax.random.key(6), (B, A))
    disc = Discriminator()
    params = disc.init(jax.random.key(7), obs, act, obs, 0.99)
    g_params = params["params"]["g_net"]
    assert sum(x.size for x in jax.tree_util.tree_leaves(g_params)) == D + A + 1
    g = lambda o, a: disc.apply(params, o, a, method=Discriminator.g)
    zeros = jnp.zeros((B, D)), jnp.zeros((B, A))
    # Affine: g(2x) - g(x) = g(x) - g(0).
    np.testing.assert_allclose(g(obs, 2 * act) - g(obs, act), g(obs, act) - g(obs, jnp.zeros((B, A))), atol=1e-5)
    np.testing.assert_allclose(g(*zeros), 0.0, atol=1e-7)  # zero bias at init


def test_discriminator_with_g_hidden_is_nonlinear(obs):
    act = jax.random.normal(jax.random.key(8), (B, A))
    disc = Discriminator(g_hidden=(32,))
    params = disc.init(jax.random.key(9), obs, act, obs, 0.99)
    g = lambda a: disc.apply(params, obs, a, method=Discriminator.g)
    gap = jnp.abs((g(3 * act) - g(act)) - 2 * (g(act) - g(jnp.zeros_like(act))))
    assert float(jnp.max(gap)) > 1e-3


@pytest.mark.parametrize("shape", [(82, 64), (64, 64), (64, 2), (2, 64)])
def test_orthogonal_init_gives_orthonormal_columns_or_rows_with_the_requested_gain(shape):
    from psairl_jax.networks import orthogonal

    w = orthogonal(2.0)(jax.random.key(3), shape)
    gram = w.T @ w if shape[0] >= shape[1] else w @ w.T
    np.testing.assert_allclose(np.asarray(gram), 4.0 * np.eye(gram.shape[0]), atol=1e-5)
