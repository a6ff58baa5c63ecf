import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.networks import PolicyNet, ValueNet, log_prob
from psairl_jax.ppo import PPOBatch, clipped_surrogate, gae, ppo_loss


def gae_python_loop(rewards, values, next_values, terminated, truncated, gamma, lam):
    T = len(rewards)
    adv = np.zeros(T)
    next_adv = 0.0
    for t in reversed(range(T)):
        nonterminal = 0.0 if terminated[t] else 1.0
        cont = 0.0 if (terminated[t] or truncated[t]) else 1.0
        delta = rewards[t] + gamma * nonterminal * next_values[t] - values[t]
        adv[t] = delta + gamma * lam * cont * next_adv
        next_adv = adv[t]
    return adv, adv + np.asarray(values)


def test_gae_matches_a_python_loop_with_terminations_and_truncations_in_the_middle():
    T = 40
    rng = np.random.default_rng(0)
    rewards, values, next_values = (rng.normal(size=T).astype(np.float32) for _ in range(3))
    terminated = np.zeros(T, bool)
    truncated = np.zeros(T, bool)
    terminated[[7, 25]] = True
    truncated[[13, 31, T - 1]] = True
    adv, ret = gae(*map(jnp.asarray, (rewards, values, next_values, terminated, truncated)), 0.97, 0.9)
    exp_adv, exp_ret = gae_python_loop(rewards, values, next_values, terminated, truncated, 0.97, 0.9)
    np.testing.assert_allclose(adv, exp_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, exp_ret, rtol=1e-5, atol=1e-5)


def test_gae_hand_computed_three_steps_with_truncation_bootstrapping_from_next_values():
    # gamma = lam = 0.5. Step 1 is truncated: bootstrap from next_values[1] = 4, stop the recursion.
    # Step 2 is terminated: no bootstrap.
    #   delta_2 = 3 - 1.5 = 1.5                 A_2 = 1.5
    #   delta_1 = 2 + 0.5*4 - 1 = 3             A_1 = 3 (recursion cut)
    #   delta_0 = 1 + 0.5*1 - 0.5 = 1           A_0 = 1 + 0.25*3 = 1.75
    rewards = jnp.array([1.0, 2.0, 3.0])
    values = jnp.array([0.5, 1.0, 1.5])
    next_values = jnp.array([1.0, 4.0, 2.0])
    terminated = jnp.array([False, False, True])
    truncated = jnp.array([False, True, False])
    adv, ret = gae(rewards, values, next_values, terminated, truncated, 0.5, 0.5)
    np.testing.assert_allclose(adv, [1.75, 3.0, 1.5], rtol=1e-6)
    np.testing.assert_allclose(ret, [2.25, 4.0, 3.0], rtol=1e-6)


def test_gae_accepts_traced_gamma_and_lambda_and_vmaps_over_sequences():
    rng = np.random.default_rng(1)
    E, T = 3, 10
    r, v, nv = (jnp.asarray(rng.normal(size=(E, T)), jnp.float32) for _ in range(3))
    term = jnp.asarray(rng.random((E, T)) < 0.1)
    trunc = jnp.asarray(rng.random((E, T)) < 0.1)
    batched = jax.jit(jax.vmap(gae, in_axes=(0, 0, 0, 0, 0, None, None)))
    adv, _ = batched(r, v, nv, term, trunc, jnp.float32(0.9), jnp.float32(0.8))
    for e in range(E):
        exp_adv, _ = gae_python_loop(*(np.asarray(x[e]) for x in (r, v, nv, term, trunc)), 0.9, 0.8)
        np.testing.assert_allclose(adv[e], exp_adv, rtol=1e-5, atol=1e-5)


def test_gae_rejects_float_done_flags():
    x = jnp.zeros(3)
    with pytest.raises(AssertionError):
        gae(x, x, x, x, x, 0.9, 0.9)


def test_clipped_surrogate_clips_on_both_sides_for_positive_and_negative_advantages():
    ratio = jnp.array([1.5, 0.5, 1.5, 0.5, 1.1])
    adv = jnp.array([1.0, 1.0, -1.0, -1.0, 2.0])
    # A>0: upper clip binds (1.2), lower does not (0.5). A<0: upper does not (-1.5), lower binds (-0.8).
    expected = [1.2, 0.5, -1.5, -0.8, 2.2]
    np.testing.assert_allclose(clipped_surrogate(ratio, adv, 0.2), expected, rtol=1e-6)


def _fixed_outputs_problem():
    """Networks replaced by lookups, so every term of the loss is hand-checkable."""
    policy_apply = lambda p, o: (p["mean"], p["log_std"])
    value_apply = lambda p, o: p["v"]
    mean = jnp.zeros((2, 1))
    log_std = jnp.zeros((2, 1))
    actions = jnp.array([[0.5], [-1.0]])
    params = {"policy": {"mean": mean, "log_std": log_std}, "value": {"v": jnp.array([1.0, -0.1])}}
    batch = PPOBatch(
        obs=jnp.zeros((2, 3)),
        actions=actions,
        log_probs=log_prob(mean, log_std, actions),  # ratio = 1
        advantages=jnp.array([1.0, 3.0]),
        returns=jnp.array([2.0, 1.0]),
        values=jnp.array([0.0, 0.0]),
    )
    return params, policy_apply, value_apply, batch


def test_ppo_loss_value_clipping_toggle_changes_value_loss_as_hand_computed():
    params, pa, va, batch = _fixed_outputs_problem()
    # Unclipped: 0.5 * mean((1-2)^2, (-0.1-1)^2) = 0.5 * 1.105.
    # vf_clip=0.2: V_clip = (0.2, -0.1) -> max((1, 1.21), (3.24, 1.21)) -> 0.5 * 2.225.
    for vf_clip, expected in [(0.0, 0.5525), (-1.0, 0.5525), (0.2, 1.1125)]:
        _, m = ppo_loss(params, pa, va, batch, 0.2, 0.5, 0.0, jnp.float32(vf_clip))
        np.testing.assert_allclose(m["value_loss"], expected, rtol=1e-5)


def test_ppo_loss_terms_at_unit_ratio():
    params, pa, va, batch = _fixed_outputs_problem()
    loss, m = ppo_loss(params, pa, va, batch, 0.2, 0.5, 0.01, 0.0, normalize_advantages=False)
    ent = 0.5 * np.log(2 * np.pi * np.e)  # log_std = 0, one action dim
    np.testing.assert_allclose(m["policy_loss"], -2.0, rtol=1e-6)  # -mean(1, 3)
    np.testing.assert_allclose(m["entropy"], ent, rtol=1e-6)
    np.testing.assert_allclose(m["approx_kl"], 0.0, atol=1e-7)
    np.testing.assert_allclose(m["clip_fraction"], 0.0)
    np.testing.assert_allclose(loss, -2.0 + 0.5 * 0.5525 - 0.01 * ent, rtol=1e-5)
    # Normalised advantages (-1, +1) cancel at unit ratio.
    _, m = ppo_loss(params, pa, va, batch, 0.2, 0.5, 0.01, 0.0)
    np.testing.assert_allclose(m["policy_loss"], 0.0, atol=1e-6)


def test_ppo_loss_counts_clipped_samples_and_positive_kl_after_a_policy_shift():
    params, pa, va, batch = _fixed_outputs_problem()
    # Moving sample 0's mean from 0 onto its action 0.5 gives log ratio 0.5 * 0.5^2 = 0.125,
    # ratio exp(0.125) = 1.133 > 1 + 0.1 (clipped); sample 1 keeps ratio 1.
    params["policy"]["mean"] = jnp.array([[0.5], [0.0]])
    ratio = np.exp([0.125, 0.0])
    _, m = ppo_loss(params, pa, va, batch, 0.1, 0.5, 0.0, 0.0)
    np.testing.assert_allclose(m["clip_fraction"], 0.5)
    np.testing.assert_allclose(m["approx_kl"], np.mean((ratio - 1) - np.log(ratio)), rtol=1e-5)
    assert float(m["approx_kl"]) > 0.0


def test_ppo_loss_with_real_networks_is_finite_and_jit_agrees_with_eager():
    B, D, A = 32, 4, 2
    keys = jax.random.split(jax.random.key(0), 6)
    obs = jax.random.normal(keys[0], (B, D))
    pnet, vnet = PolicyNet(hidden=(8,), action_dim=A), ValueNet(hidden=(8,))
    params = {"policy": pnet.init(keys[1], obs), "value": vnet.init(keys[2], obs)}
    mean, log_std = pnet.apply(params["policy"], obs)
    actions = mean + jnp.exp(log_std) * jax.random.normal(keys[3], (B, A))
    batch = PPOBatch(
        obs=obs,
        actions=actions,
        log_probs=log_prob(mean, log_std, actions) + 0.3 * jax.random.normal(keys[4], (B,)),
        advantages=jax.random.normal(keys[5], (B,)),
        returns=jnp.linspace(-1.0, 1.0, B),
        values=jnp.zeros(B),
    )

    def f(params, vf_clip):
        return ppo_loss(params, pnet.apply, vnet.apply, batch, 0.2, 0.5, 0.0, vf_clip)

    eager = jax.value_and_grad(f, has_aux=True)(params, 0.1)
    jitted = jax.jit(jax.value_and_grad(f, has_aux=True))(params, jnp.float32(0.1))
    for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(jitted), strict=True):
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    assert float(jnp.abs(eager[0][1]["clip_fraction"])) > 0.0
