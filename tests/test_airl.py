import jax
import jax.numpy as jnp
import numpy as np
import optax

from psairl_jax.airl import DiscBatch, airl_reward, disc_logit, disc_loss
from psairl_jax.networks import Discriminator


def test_disc_logit_is_the_logit_of_the_airl_discriminator_probability():
    f = np.array([1.0, -2.0, 0.3])
    log_pi = np.array([-0.5, 0.7, 0.3])
    d = np.exp(f) / (np.exp(f) + np.exp(log_pi))  # eq. 1, float64
    np.testing.assert_allclose(disc_logit(jnp.asarray(f), jnp.asarray(log_pi)), f - log_pi, rtol=1e-6)
    np.testing.assert_allclose(disc_logit(jnp.asarray(f), jnp.asarray(log_pi)), np.log(d / (1 - d)), rtol=1e-5)
    np.testing.assert_allclose(airl_reward(jnp.asarray(f), jnp.asarray(log_pi)), np.log(d) - np.log1p(-d), rtol=1e-5)


def test_airl_reward_is_exact_and_finite_for_extreme_values():
    f = jnp.array([200.0, -200.0, 200.0, -200.0])
    log_pi = jnp.array([-200.0, 200.0, 200.0, -200.0])
    r = airl_reward(f, log_pi)
    assert bool(jnp.all(jnp.isfinite(r)))
    np.testing.assert_array_equal(r, [400.0, -400.0, 0.0, 0.0])


def _batch(obs, act, next_obs, log_pi):
    return DiscBatch(obs=obs, actions=act, next_obs=next_obs, log_pi=log_pi)


def test_disc_loss_is_balanced_logistic_regression_on_hand_made_logits():
    # f = obs[:, 0]; logits = f - log_pi. Expert logits (2, 0), policy logit (-1).
    apply = lambda p, o, a, o2, g: o[:, 0]
    expert = _batch(jnp.array([[2.5, 0.0], [0.0, 0.0]]), jnp.zeros((2, 1)), jnp.zeros((2, 2)), jnp.array([0.5, 0.0]))
    policy = _batch(jnp.array([[-1.0, 0.0]]), jnp.zeros((1, 1)), jnp.zeros((1, 2)), jnp.array([0.0]))
    loss, m = disc_loss({}, apply, expert, policy, 0.99, 0.0)
    expected = 0.5 * (0.5 * (np.log1p(np.exp(-2.0)) + np.log(2.0)) + np.log1p(np.exp(-1.0)))
    np.testing.assert_allclose(loss, expected, rtol=1e-6)
    np.testing.assert_allclose(m["expert_accuracy"], 0.5)  # logit 0 counts as wrong
    np.testing.assert_allclose(m["policy_accuracy"], 1.0)
    np.testing.assert_allclose(m["expert_logit_mean"], 1.0, rtol=1e-6)
    np.testing.assert_allclose(m["policy_logit_mean"], -1.0, rtol=1e-6)


def test_gradient_penalty_is_the_squared_input_gradient_norm_and_increases_the_loss():
    # Linear f = obs.w + act.u has input gradient (w, u) everywhere: penalty = |w|^2 + |u|^2 = 14.
    params = {"w": jnp.array([1.0, 2.0]), "u": jnp.array([3.0])}
    apply = lambda p, o, a, o2, g: o @ p["w"] + a @ p["u"]
    k1, k2 = jax.random.split(jax.random.key(0))
    expert = _batch(jax.random.normal(k1, (4, 2)), jnp.ones((4, 1)), jnp.zeros((4, 2)), jnp.zeros(4))
    policy = _batch(jax.random.normal(k2, (3, 2)), -jnp.ones((3, 1)), jnp.zeros((3, 2)), jnp.zeros(3))
    loss0, m0 = disc_loss(params, apply, expert, policy, 0.99, 0.0)
    loss1, m1 = disc_loss(params, apply, expert, policy, 0.99, jnp.float32(0.5))
    np.testing.assert_allclose(m1["grad_penalty"], 14.0, rtol=1e-6)
    np.testing.assert_allclose(loss1 - loss0, 0.5 * 14.0, rtol=1e-5)
    # The penalty pulls the weights towards zero through the loss gradient.
    g0 = jax.grad(lambda p: disc_loss(p, apply, expert, policy, 0.99, 0.0)[0])(params)
    g1 = jax.grad(lambda p: disc_loss(p, apply, expert, policy, 0.99, 0.5)[0])(params)
    np.testing.assert_allclose(g1["w"] - g0["w"], 0.5 * 2 * params["w"], rtol=1e-5)


def test_gradient_penalty_is_positive_and_increases_loss_for_the_real_discriminator():
    k = jax.random.split(jax.random.key(1), 4)
    disc = Discriminator(h_hidden=(16, 16))
    obs, act = jax.random.normal(k[0], (8, 3)), jax.random.normal(k[1], (8, 2))
    params = disc.init(k[2], obs, act, obs, 0.99)
    expert = _batch(obs, act, obs + 0.1, jnp.zeros(8))
    policy = _batch(-obs, -act, -obs, jnp.full(8, -1.0))
    loss0, _ = disc_loss(params, disc.apply, expert, policy, 0.99, 0.0)
    loss1, m1 = disc_loss(params, disc.apply, expert, policy, 0.99, 1.0)
    assert float(m1["grad_penalty"]) > 1e-3
    np.testing.assert_allclose(loss1 - loss0, m1["grad_penalty"], rtol=1e-5)


def _clouds(key, n, shift):
    """(o, a, o') with o, a ~ N(shift, 1) in every coordinate; D = 2, A = 2."""
    k1, k2, k3 = jax.random.split(key, 3)
    obs = shift + jax.random.normal(k1, (n, 2))
    act = shift + jax.random.normal(k2, (n, 2))
    next_obs = obs + 0.1 * jax.random.normal(k3, (n, 2))
    return _batch(obs, act, next_obs, jnp.full(n, -1.0))


def test_disc_loss_adam_steps_separate_two_gaussian_clouds():
    # The cloud means are 4 apart in R^4 (distance 2 from the midplane): Bayes accuracy ~ 0.977.
    keys = jax.random.split(jax.random.key(2), 5)
    expert, policy = _clouds(keys[0], 512, 1.0), _clouds(keys[1], 512, -1.0)
    disc = Discriminator(h_hidden=(32, 32))
    params = disc.init(keys[2], expert.obs, expert.actions, expert.next_obs, 0.99)
    tx = optax.adam(1e-2)

    @jax.jit
    def train(params):
        def step(carry, _):
            p, s = carry
            grads, m = jax.grad(disc_loss, has_aux=True)(p, disc.apply, expert, policy, 0.99, 0.01)
            updates, s = tx.update(grads, s, p)
            return (optax.apply_updates(p, updates), s), m["loss"]

        (params, _), losses = jax.lax.scan(step, (params, tx.init(params)), None, length=300)
        return params, losses

    params, losses = train(params)
    assert float(losses[-1]) < 0.5 * float(losses[0])
    # Held-out samples from the same clouds.
    _, m = disc_loss(params, disc.apply, _clouds(keys[3], 512, 1.0), _clouds(keys[4], 512, -1.0), 0.99, 0.0)
    assert float(m["expert_accuracy"]) > 0.9
    assert float(m["policy_accuracy"]) > 0.9


def test_a_penalty_switched_off_is_not_computed_and_leaves_loss_and_gradient_unchanged():
    # the penalty's input gradient of a sqrt(|o|) f is infinite at o = 0: computed and multiplied by 0
    # it would make the gradient NaN, so a finite gradient shows that the switched-off penalty is skipped
    apply = lambda p, o, a, o2, g: p["w"] * jnp.sum(jnp.sqrt(jnp.abs(o)), -1) + a[:, 0]
    expert = _batch(jnp.zeros((2, 2)), jnp.ones((2, 1)), jnp.zeros((2, 2)), jnp.zeros(2))
    policy = _batch(jnp.ones((2, 2)), -jnp.ones((2, 1)), jnp.zeros((2, 2)), jnp.zeros(2))
    params = {"w": jnp.float32(0.5)}
    (loss, m), g = jax.value_and_grad(disc_loss, has_aux=True)(params, apply, expert, policy, 0.99, 0.0)
    assert float(m["grad_penalty"]) == 0.0 and np.isfinite(float(g["w"]))
    # the gradient is the BCE's alone: policy logits w * 2 - 1, expert logits 1 (no w)
    z = 2 * 0.5 - 1.0
    want = 0.5 * jax.nn.sigmoid(z) * 2.0  # d/dw of 0.5 * mean softplus(w * 2 - 1)
    np.testing.assert_allclose(float(g["w"]), float(want), rtol=1e-6)
    # switched on, the same penalty is computed (infinite here)
    _, on = disc_loss(params, apply, expert, policy, 0.99, jnp.float32(1.0))
    assert not np.isfinite(float(on["grad_penalty"]))
