"""PPO, AIRL and likelihood formulas stated with hand-computed values: the behaviour mutation testing
(mutmut, issue 15 item 6) found unpinned by tests/test_ppo_losses.py, test_airl.py and
test_networks.py. Each test names the mutants it kills."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax import networks
from psairl_jax.airl import DiscBatch, disc_loss, mixture_log_pi
from psairl_jax.networks import log_prob
from psairl_jax.ppo import PPOBatch, gae, ppo_loss


def _lookup_problem(mean0: float):
    """Two samples, one action dim, networks replaced by lookups (as in test_ppo_losses.py).

    Sample 0's mean moves from 0 (the behaviour policy) to `mean0`; its action is 0.5, so its
    log ratio is 0.5 * 0.5^2 - 0.5 * (0.5 - mean0)^2."""
    policy_apply = lambda p, o: (p["mean"], p["log_std"])
    value_apply = lambda p, o: p["v"]
    actions = jnp.array([[0.5], [-1.0]])
    old = log_prob(jnp.zeros((2, 1)), jnp.zeros((2, 1)), actions)
    params = {
        "policy": {"mean": jnp.array([[mean0], [0.0]]), "log_std": jnp.zeros((2, 1))},
        "value": {"v": jnp.array([1.0, -0.1])},
    }
    batch = PPOBatch(
        obs=jnp.zeros((2, 3)),
        actions=actions,
        log_probs=old,
        advantages=jnp.array([1.0, 3.0]),
        returns=jnp.array([2.0, 1.0]),
        values=jnp.array([0.0, 0.0]),
    )
    return params, policy_apply, value_apply, batch


def test_normalised_advantages_are_standardised_before_the_surrogate_at_a_non_unit_ratio():
    # kills mutants of the advantage normalisation: (adv - mean) -> (adv + mean), std + 1e-8 -> std + 1.00000001
    # or std - 1e-8 ... (at unit ratio the normalised terms cancel, so test_ppo_losses.py cannot see them)
    params, pa, va, batch = _lookup_problem(0.5)
    r0 = math.exp(0.125)  # sample 0's ratio; sample 1's is 1
    # advantages (1, 3): mean 2, population std 1 -> (-1, 1); clip_eps 0.5 does not bind
    _, m = ppo_loss(params, pa, va, batch, 0.5, 0.5, 0.0, 0.0)
    np.testing.assert_allclose(float(m["policy_loss"]), -0.5 * (-r0 + 1.0), rtol=1e-5)
    _, m = ppo_loss(params, pa, va, batch, 0.5, 0.5, 0.0, 0.0, normalize_advantages=False)
    np.testing.assert_allclose(float(m["policy_loss"]), -0.5 * (r0 + 3.0), rtol=1e-5)


def test_clip_fraction_counts_only_ratios_strictly_outside_the_trust_region():
    # kills "> clip_eps" -> ">= clip_eps" in the clip fraction: at eps = 0 and unit ratio nothing is clipped
    params, pa, va, batch = _lookup_problem(0.0)
    _, m = ppo_loss(params, pa, va, batch, 0.0, 0.5, 0.0, 0.0)
    assert float(m["clip_fraction"]) == 0.0
    params, pa, va, batch = _lookup_problem(0.5)
    _, m = ppo_loss(params, pa, va, batch, 0.0, 0.5, 0.0, 0.0)
    assert float(m["clip_fraction"]) == 0.5


def test_a_value_that_fell_is_clipped_from_below_by_vf_clip():
    """Kills ppo_loss mutmut_68 (clip(v - V_old, +vf_clip, vf_clip)): a fall of the value is clipped
    at -vf_clip, not moved up to +vf_clip. V_old = 0, V = -0.5, R = -1, vf_clip = 0.2: the clipped
    value is -0.2, so max((V - R)^2, (V_clip - R)^2) = max(0.25, 0.64) and the loss 0.5 * 0.64 (with
    the mutant V_clip = +0.2 and the loss 0.5 * 1.44)."""
    params, pa, va, batch = _lookup_problem(0.0)
    params = {**params, "value": {"v": jnp.array([-0.5, -0.5])}}
    batch = batch._replace(returns=jnp.array([-1.0, -1.0]))
    _, m = ppo_loss(params, pa, va, batch, 0.2, 0.5, 0.0, jnp.float32(0.2))
    np.testing.assert_allclose(m["value_loss"], 0.5 * 0.64, rtol=1e-5)


def test_gae_starts_from_a_zero_advantage_beyond_the_last_step():
    # kills the initial carry mutants of gae (zeros -> ones) and the recursion without truncation:
    # gamma = 0.5, lam = 1: A_1 = 1 + 0.5 * 0 - 0 = 1, A_0 = 0 + 0.5 * 1 ... with V = 0, next V = 0
    r = jnp.array([0.0, 1.0])
    z = jnp.zeros(2)
    f = jnp.zeros(2, bool)
    adv, ret = gae(r, z, z, f, f, 0.5, 1.0)
    np.testing.assert_allclose(adv, [0.5, 1.0], rtol=1e-6)
    np.testing.assert_allclose(ret, [0.5, 1.0], rtol=1e-6)


# --- AIRL ------------------------------------------------------------------------------------------
def _b(obs, act, next_obs, log_pi):
    return DiscBatch(jnp.asarray(obs), jnp.asarray(act), jnp.asarray(next_obs), jnp.asarray(log_pi))


def test_gradient_penalty_is_taken_at_the_expert_samples_of_a_quadratic_f():
    # kills mutants that take the penalty's input gradient at the policy samples (or at a zeroed batch),
    # and that drop either the observation or the action part: f = |o|^2 + 2 |a|^2 - log pi has gradient
    # (2 o, 4 a), so the penalty is mean over the expert of 4 |o|^2 + 16 |a|^2
    apply = lambda p, o, a, o2, g: jnp.sum(o**2, -1) + 2.0 * jnp.sum(a**2, -1)
    expert = _b([[1.0, 0.0], [0.0, 2.0]], [[1.0], [0.5]], jnp.zeros((2, 2)), jnp.zeros(2))
    policy = _b([[3.0, 3.0], [3.0, 3.0]], [[2.0], [2.0]], jnp.zeros((2, 2)), jnp.zeros(2))
    _, m = disc_loss({}, apply, expert, policy, 0.99, 1.0)
    want = np.mean([4 * 1 + 16 * 1, 4 * 4 + 16 * 0.25])
    np.testing.assert_allclose(float(m["grad_penalty"]), want, rtol=1e-6)


def test_a_zero_policy_logit_is_not_counted_as_recognised():
    # kills "policy_logits < 0" -> "<= 0" in the policy accuracy
    apply = lambda p, o, a, o2, g: o[:, 0]
    expert = _b([[1.0]], [[0.0]], [[0.0]], [0.0])
    policy = _b([[0.0], [-1.0]], [[0.0], [0.0]], [[0.0], [0.0]], [0.0, 0.0])
    _, m = disc_loss({}, apply, expert, policy, 0.99, 0.0)
    assert float(m["policy_accuracy"]) == 0.5 and float(m["expert_accuracy"]) == 1.0


def test_the_discriminator_sees_gamma_and_the_next_observation():
    # kills mutants that pass something else than (obs, act, next_obs, gamma) to disc_apply
    def apply(p, o, a, o2, g):
        return o[:, 0] + g * o2[:, 0]

    expert = _b([[1.0]], [[0.0]], [[2.0]], [0.0])
    policy = _b([[0.0]], [[0.0]], [[-3.0]], [0.0])
    _, m = disc_loss({}, apply, expert, policy, 0.5, 0.0)
    np.testing.assert_allclose(float(m["expert_logit_mean"]), 1.0 + 0.5 * 2.0, rtol=1e-6)
    np.testing.assert_allclose(float(m["policy_logit_mean"]), -1.5, rtol=1e-6)


def test_mixture_density_at_and_near_the_bounds_by_hand():
    # kills mutants of mixture_log_pi's bound test (abs, >= 1 - BOUND_TOL, any over the action dims),
    # of q = 2^-A and of the weights (1 - alpha, alpha); A = 2, alpha = 0.2, q = 1/4
    log_pi = jnp.log(jnp.array([0.5, 0.1, 0.5, 0.5]))
    u = jnp.array([[0.0, -1.0], [0.99999, 0.0], [0.9999995, 0.3], [-0.2, 0.1]])
    got = np.asarray(mixture_log_pi(log_pi, u, 0.2, on_bound_mass=True))
    # row 0: on the lower turn bound (q has no mass there); row 1: 1e-5 inside (interior);
    # row 2: within BOUND_TOL of the speed bound (on it); row 3: interior
    want = np.log([0.8 * 0.5, 0.8 * 0.1 + 0.2 * 0.25, 0.8 * 0.5, 0.8 * 0.5 + 0.2 * 0.25])
    np.testing.assert_allclose(got, want, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(mixture_log_pi(log_pi, u, 0.2, False))[0], math.log(0.45), rtol=1e-6)
    # three action dims: q = 1/8
    got3 = mixture_log_pi(jnp.log(jnp.array([0.5])), jnp.zeros((1, 3)), 0.5, True)
    np.testing.assert_allclose(float(got3[0]), math.log(0.25 + 0.0625), rtol=1e-6)


# --- likelihoods -----------------------------------------------------------------------------------
def test_action_log_prob_dispatches_by_name_and_rejects_others():
    # kills mutants of action_log_prob's names and its error message
    mean, log_std = jnp.array([[0.2, 0.0]]), jnp.log(jnp.array([[0.5, 0.3]]))
    a = jnp.array([[1.0, 0.1]])
    np.testing.assert_allclose(networks.action_log_prob(mean, log_std, a, "gaussian"), log_prob(mean, log_std, a))
    np.testing.assert_allclose(
        networks.action_log_prob(mean, log_std, a, "censored"), networks.censored_log_prob(mean, log_std, a)
    )
    assert (
        abs(float(networks.action_log_prob(mean, log_std, a, "censored")[0]) - float(log_prob(mean, log_std, a)[0]))
        > 0.5
    )
    with pytest.raises(ValueError, match="unknown action likelihood 'tanh'; choose one of gaussian, censored"):
        networks.action_log_prob(mean, log_std, a, "tanh")


def test_stored_action_is_clipped_under_the_censored_likelihood_only():
    # kills mutants of stored_action's bounds (-1, 1) and of its likelihood test
    u = jnp.array([[1.5, -2.0], [0.3, -0.7]])
    np.testing.assert_array_equal(networks.stored_action(u, "censored"), np.float32([[1.0, -1.0], [0.3, -0.7]]))
    np.testing.assert_array_equal(networks.stored_action(u, "gaussian"), u)


def test_censored_likelihood_near_the_bounds_and_at_the_lower_bound_by_hand():
    # kills mutants of censored_log_prob's BOUND_TOL tests (<= -1 + tol, >= 1 - tol) and the lower mass:
    # mean 0.5, std 0.5 per dim: at -1 the mass Phi((-1 - 0.5) / 0.5) = Phi(-3); 1e-5 inside: the density
    mean, log_std = jnp.full((1, 2), 0.5), jnp.log(jnp.full((1, 2), 0.5))
    phi = lambda x: 0.5 * (1 + math.erf(x / math.sqrt(2)))
    dens = lambda x: -0.5 * ((x - 0.5) / 0.5) ** 2 - math.log(0.5) - 0.5 * math.log(2 * math.pi)
    got = networks.censored_log_prob(mean, log_std, jnp.array([[-1.0, -0.99999]]))
    np.testing.assert_allclose(float(got[0]), math.log(phi(-3.0)) + dens(-0.99999), rtol=1e-5)
    got = networks.censored_log_prob(mean, log_std, jnp.array([[-0.9999995, 0.9999995]]))
    np.testing.assert_allclose(float(got[0]), math.log(phi(-3.0)) + math.log(phi(-1.0)), rtol=1e-5)


# --- input checks (chex) ---------------------------------------------------------------------------
# mutmut replaces each chex.assert_* argument list by None (the check then passes silently); these
# kill those mutants by feeding input that each check must refuse.
def test_gae_refuses_integer_rewards_matrices_and_mismatched_lengths():
    x, f = jnp.zeros(3), jnp.zeros(3, bool)
    with pytest.raises(AssertionError):
        gae(jnp.zeros(3, jnp.int32), x, x, f, f, 0.9, 0.9)  # rewards, values, next_values must be float
    with pytest.raises(AssertionError):
        gae(jnp.zeros((3, 1)), jnp.zeros((3, 1)), jnp.zeros((3, 1)), f[:, None], f[:, None], 0.9, 0.9)
    with pytest.raises(AssertionError):
        gae(x, x, jnp.zeros(4), f, f, 0.9, 0.9)


def test_clipped_surrogate_refuses_matrices_and_mismatched_shapes():
    from psairl_jax.ppo import clipped_surrogate

    with pytest.raises(AssertionError):
        clipped_surrogate(jnp.ones((2, 1)), jnp.ones((2, 1)), 0.2)
    with pytest.raises(AssertionError):
        clipped_surrogate(jnp.ones(2), jnp.ones(3), 0.2)


def test_ppo_loss_refuses_badly_shaped_or_typed_batches():
    params, pa, va, batch = _lookup_problem(0.0)
    bad = [
        batch._replace(obs=jnp.zeros(2)),  # obs [B, D]
        batch._replace(log_probs=batch.log_probs[:, None]),  # log_probs [B]
        batch._replace(advantages=jnp.array([1, 3])),  # advantages float
    ]
    for b in bad:
        with pytest.raises(AssertionError):
            ppo_loss(params, pa, va, b, 0.2, 0.5, 0.0, 0.0)


def test_disc_loss_refuses_badly_shaped_or_typed_batches_on_either_side():
    apply = lambda p, o, a, o2, g: o[:, 0]
    ok = _b([[1.0, 0.0]], [[0.0]], [[0.0, 0.0]], [0.0])
    bad = [
        ok._replace(obs=jnp.zeros(2)),  # obs [B, D]
        ok._replace(log_pi=jnp.zeros((1, 1))),  # log_pi [B]
        ok._replace(next_obs=jnp.zeros((1, 3))),  # next_obs like obs
        ok._replace(log_pi=jnp.zeros(1, jnp.int32)),  # float
    ]
    for b in bad:
        for expert, policy in ((b, ok), (ok, b)):
            with pytest.raises(AssertionError):
                disc_loss({}, apply, expert, policy, 0.99, 0.0)


def test_gae_keeps_the_dtype_of_its_inputs():
    # kills terminated/truncated.astype(rewards.dtype) -> .astype(None) (float32 masks promote a float16
    # sequence, and the float16 scan carry then refuses the float32 advantages)
    r = jnp.array([1.0, 2.0], jnp.float16)
    f = jnp.array([False, True])
    adv, ret = gae(r, r, r, f, ~f, jnp.float16(0.5), jnp.float16(0.5))
    assert adv.dtype == ret.dtype == jnp.float16
    np.testing.assert_allclose(np.asarray(adv, np.float32), [1.0 + 0.5 * 1 - 1.0, 2.0 - 2.0], atol=1e-3)


def test_an_action_exactly_bound_tol_inside_a_bound_is_on_the_bound():
    # kills ">= 1 - BOUND_TOL" -> "> ..." and "<= -1 + BOUND_TOL" -> "< ..." in censored_log_prob (and the
    # same comparison in mixture_log_pi): the tolerance is inclusive
    tol = networks.BOUND_TOL
    edge = jnp.array([[1.0 - tol, -1.0 + tol]], jnp.float32)  # the same float32 rounding as the code's test
    mean, log_std = jnp.zeros((1, 2)), jnp.zeros((1, 2))
    phi1 = 0.5 * (1 + math.erf(-1 / math.sqrt(2)))  # P(u >= 1) = P(u <= -1) for a standard normal
    np.testing.assert_allclose(float(networks.censored_log_prob(mean, log_std, edge)[0]), 2 * math.log(phi1), rtol=1e-5)
    got = mixture_log_pi(jnp.log(jnp.array([0.5, 0.5])), jnp.array([[1.0 - tol, 0.0], [0.0, -1.0 + tol]]), 0.2, True)
    np.testing.assert_allclose(np.asarray(got), [math.log(0.4)] * 2, rtol=1e-6)


@pytest.mark.parametrize("dtype", [jnp.bfloat16, jnp.float16])
def test_the_mixture_density_keeps_the_dtype_of_log_pi(dtype):
    """Kills mixture_log_pi mutmut_34 and _36 (alpha's dtype not log_pi's): a half-precision log_pi
    gives a half-precision density, log(0.8 * 0.5 + 0.2 / 4) = log(0.45) to its precision, also for
    an alpha given as a float32 array (a Python float is weakly typed and would not show it)."""
    for alpha in (0.2, jnp.float32(0.2)):
        got = mixture_log_pi(jnp.log(jnp.array([0.5], dtype)), jnp.zeros((1, 2)), alpha, False)
        assert got.dtype == dtype
        np.testing.assert_allclose(float(got[0]), math.log(0.45), rtol=1e-2)
