"""PS-AIRL's robustness pieces: one action likelihood for the policy, the discriminator and BC
(censored on the bounds), the reward PPO is trained on (r = f - log pi of the very transitions),
the BC warm start and the policy freeze, and a small Vicsek N = 20 learning test on 3 seeds."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax import networks
from psairl_jax.bc import bc_loss, train_bc
from psairl_jax.evaluate import evaluate, expert_act, normalised, random_act
from psairl_jax.pipeline import collect_demos
from psairl_jax.train import TrainConfig, Trainer, expert_from_demos

TINY_AIRL = TrainConfig.from_flat(
    scenario="vicsek",
    n_agents=3,
    n_neighbours=2,
    env_overrides=(("max_steps", 12),),
    algo="airl",
    n_envs=2,
    n_steps=8,
    n_iterations=3,
    n_epochs=2,
    n_minibatches=2,
    disc_steps=2,
    disc_batch=16,
    g_hidden=(8,),
    action_likelihood="censored",
)


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def _gauss_logpdf(x: float, mean: float, std: float) -> float:
    return -0.5 * ((x - mean) / std) ** 2 - math.log(std) - 0.5 * math.log(2.0 * math.pi)


_EXPERTS: dict = {}  # the configurations of one environment share its demonstrations (one compiled rollout)


def _expert(trainer: Trainer, episodes: int = 2, key: int = 5):
    c = trainer.config
    which = (c.scenario, c.n_agents, c.n_neighbours, c.env_overrides, episodes, key)
    if which not in _EXPERTS:
        env, params = trainer.env, trainer.env_params
        demos = collect_demos(
            env, params, expert_act(env, params), jax.random.key(key), episodes, seed=0, score=None, source="rule"
        )
        _EXPERTS[which] = (demos, expert_from_demos(demos, params))
    return _EXPERTS[which]


# --- the likelihood ------------------------------------------------------------------------------


def test_censored_log_prob_is_the_mass_beyond_a_bound_and_the_density_inside():
    mean = jnp.array([[0.5, 0.0], [0.0, 0.3]])
    std = np.array([[0.5, 0.2], [1.0, 0.4]])
    actions = jnp.array([[1.0, 0.1], [-1.0, 1.0]])
    got = networks.censored_log_prob(mean, jnp.log(jnp.asarray(std)), actions)
    want = [
        math.log(_phi((0.5 - 1.0) / 0.5)) + _gauss_logpdf(0.1, 0.0, 0.2),  # upper bound, inside
        math.log(_phi((-1.0 - 0.0) / 1.0)) + math.log(_phi((0.3 - 1.0) / 0.4)),  # lower bound, upper bound
    ]
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5)


def test_an_action_on_a_bound_has_a_finite_likelihood_that_a_vanishing_std_cannot_blow_up():
    # The Vicsek expert's speed is exactly u0 = 1. Its Gaussian density grows without bound as the
    # std shrinks around it; its censored likelihood is a probability (<= 0 in log) and stays finite
    # even 400 std away from the mean.
    on_bound = jnp.array([[1.0, 0.0]])
    tight = jnp.log(jnp.array([[1e-4, 1.0]]))
    gauss = networks.action_log_prob(jnp.array([[1.0, 0.0]]), tight, on_bound, "gaussian")
    cens_dim0 = networks.censored_log_prob(jnp.array([[1.0, 0.0]]), tight, on_bound) - _gauss_logpdf(0.0, 0.0, 1.0)
    assert abs(float(gauss[0]) - (math.log(1e4) - math.log(2.0 * math.pi))) < 1e-3  # 7.37, and up with 1/std
    assert abs(float(cens_dim0[0]) - math.log(0.5)) < 1e-5  # P(u >= 1) with the mean on the bound
    far = networks.censored_log_prob(jnp.array([[-3.0, 0.0]]), jnp.log(jnp.array([[0.01, 1.0]])), on_bound)
    assert np.isfinite(float(far[0])) and float(far[0]) < -1e4


def test_bc_with_the_censored_likelihood_has_a_bounded_loss_on_an_expert_at_the_bound():
    obs = jnp.zeros((4, 3))
    acts = jnp.array([[1.0, 0.2], [1.0, -0.2], [1.0, 0.1], [1.0, -0.1]])

    def apply(p, o):
        return jnp.broadcast_to(p["mean"], (o.shape[0], 2)), jnp.broadcast_to(p["log_std"], (o.shape[0], 2))

    # a policy far above the bound with a vanishing std on the speed: the censored loss of the speed
    # dimension is ~0 (it cannot go below 0); the Gaussian one keeps falling as the std shrinks
    p = {"mean": jnp.array([5.0, 0.0]), "log_std": jnp.log(jnp.array([1e-3, 0.158]))}
    speed_only = {"mean": p["mean"], "log_std": p["log_std"]}
    cens = float(bc_loss(speed_only, apply, obs, acts, "censored"))
    turn_nll = -np.mean([_gauss_logpdf(float(w), 0.0, 0.158) for w in acts[:, 1]])
    assert abs(cens - turn_nll) < 1e-4
    at_mean = {"mean": jnp.array([1.0, 0.0]), "log_std": p["log_std"]}
    gauss = float(bc_loss(at_mean, apply, obs, acts, "gaussian"))
    assert abs(gauss - (turn_nll - (math.log(1e3) - 0.5 * math.log(2.0 * math.pi)))) < 1e-4  # -> -inf as std -> 0


def test_unknown_action_likelihood_is_rejected_by_name():
    with pytest.raises(ValueError, match="action_likelihood must be one of gaussian, censored"):
        Trainer(TINY_AIRL.with_fields(action_likelihood="squashed"))


# --- the iteration -------------------------------------------------------------------------------


def _captured_iteration(cfg: TrainConfig, seed: int = 0):
    """One eager iteration of `cfg`, returning (runner before, runner after, rollout, the reward PPO
    trained on [T, E*N], the PPO batch's actions and log-probs)."""
    trainer = Trainer(cfg)
    _, expert = _expert(trainer)
    hp = cfg.hparams
    r0 = trainer.init(jax.random.key(seed), hp, expert)
    seen = {}
    collect, advantages, ppo_update = trainer._collect, trainer._advantages, trainer._ppo_update

    def spy_collect(r, key):
        out = collect(r, key)
        seen["traj"] = out[1]
        return out

    def spy_advantages(reward, traj, next_values, hp):
        seen["reward"] = reward
        return advantages(reward, traj, next_values, hp)

    def spy_ppo(r, hp, batch, key, frozen=False):
        seen["batch"] = batch
        return ppo_update(r, hp, batch, key, frozen)

    trainer._collect, trainer._advantages, trainer._ppo_update = spy_collect, spy_advantages, spy_ppo
    r1, metrics = trainer.iteration(r0, hp, expert)
    return trainer, r0, r1, seen, metrics


# each likelihood branch and each normalisation branch once (train.py: the two are separate branches)
@pytest.mark.parametrize(("likelihood", "normalize_reward"), [("censored", False), ("gaussian", True)])
def test_ppo_is_trained_on_f_minus_log_pi_of_the_transitions_it_collected(normalize_reward, likelihood):
    cfg = TINY_AIRL.with_fields(normalize_reward=normalize_reward, action_likelihood=likelihood)
    trainer, r0, r1, seen, metrics = _captured_iteration(cfg)
    traj, d = seen["traj"], trainer.env.obs_size
    u_c = np.clip(np.asarray(traj.u), -1.0, 1.0).reshape(-1, 2)
    obs, next_obs = np.asarray(traj.obs).reshape(-1, d), np.asarray(traj.next_obs).reshape(-1, d)
    # f with the discriminator after this iteration's update, log pi of the clipped action with the
    # policy that collected the data (recomputed here from the raw observations, not reused)
    f = np.asarray(trainer.disc_apply(r1.disc_params, obs, u_c, next_obs, cfg.hparams.gamma))
    mean, log_std = trainer.policy_apply(r0.params["policy"], trainer.normalize(r0.norm, obs))
    logp = np.asarray(networks.action_log_prob(mean, log_std, jnp.asarray(u_c), likelihood))
    want = f - logp
    if normalize_reward:
        want = want / (want.std() + 1e-8)
    got = np.asarray(seen["reward"]).reshape(-1)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-4)
    # and not the environment's reward, nor f alone
    assert not np.allclose(got, np.asarray(traj.reward).reshape(-1), atol=1e-3)
    assert np.max(np.abs(logp)) > 0.1
    np.testing.assert_allclose(float(metrics["airl_reward"]), float(np.mean(f - logp)), rtol=1e-4, atol=1e-5)


def test_under_the_censored_likelihood_ppo_the_discriminator_and_the_rollout_score_the_same_action():
    trainer, r0, _, seen, _ = _captured_iteration(TINY_AIRL, seed=3)
    traj, batch = seen["traj"], seen["batch"]
    u = np.asarray(traj.u).reshape(-1, 2)
    assert u.min() >= -1.0 and u.max() <= 1.0 and np.any(np.abs(u) == 1.0)  # clipped, some on a bound
    np.testing.assert_array_equal(np.asarray(batch.actions), u)  # PPO trains on the executed action
    mean, log_std = trainer.policy_apply(r0.params["policy"], batch.obs)
    np.testing.assert_allclose(
        np.asarray(batch.log_probs),
        np.asarray(networks.censored_log_prob(mean, log_std, jnp.asarray(u))),
        rtol=1e-5,
        atol=1e-5,
    )


# --- warm start and freeze -----------------------------------------------------------------------


def test_policy_freeze_trains_only_the_value_and_the_discriminator_for_its_iterations():
    cfg = TINY_AIRL.with_fields(policy_freeze=1)
    trainer = Trainer(cfg)
    _, expert = _expert(trainer)
    it = jax.jit(trainer.iteration)
    r0 = trainer.init(jax.random.key(1), cfg.hparams, expert)
    r1, m1 = it(r0, cfg.hparams, expert)
    r2, _ = it(r1, cfg.hparams, expert)

    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))

    assert same(r0.params["policy"], r1.params["policy"])
    assert not same(r0.params["value"], r1.params["value"])
    assert not same(r0.disc_params, r1.disc_params)
    assert float(m1["approx_kl"]) == 0.0
    assert not same(r1.params["policy"], r2.params["policy"])


@pytest.mark.slow
def test_bc_warm_start_starts_ps_airl_at_the_score_of_behavioural_cloning():
    # On raw observations the warm start is BC itself (same inputs, likelihood and Adam steps), so it
    # must score as BC does. With the shipped observation normalisation it starts lower: the
    # expert's own speed is constant, its std sits on the normaliser's floor (0.05), and the
    # policy's own speed below v_max reaches the network 20 times magnified.
    cfg = TrainConfig.from_flat(
        scenario="vicsek",
        n_agents=5,
        algo="airl",
        n_envs=2,
        n_steps=100,
        g_hidden=(64, 64),
        action_likelihood="censored",
        bc_warm_start=4000,
        init_log_std=-1.0,
        normalize_obs=False,
    )
    trainer = Trainer(cfg)
    env, params = trainer.env, trainer.env_params
    demos, expert = _expert(trainer, episodes=10, key=11)
    obs, acts, _ = demos.flat()
    u = np.asarray(expert.actions)
    # the same number of Adam steps of 1024 samples as the warm start (15,000 rows: 14 per epoch)
    bc_params, _ = train_bc(
        jax.random.key(1),
        obs,
        u,
        batch_size=1024,
        max_epochs=290,
        patience=290,
        likelihood="censored",
        init_log_std=-1.0,
    )
    key = jax.random.key(7)
    score = lambda act: evaluate(env, params, act, key, n_seeds=1, n_episodes=16)["mean"]  # noqa: E731
    lo, hi = score(random_act(env, params)), score(expert_act(env, params))
    start = lambda tr: jax.jit(tr.init)(jax.random.key(0), cfg.hparams, expert)  # noqa: E731
    runner = start(trainer)
    warm = normalised(score(trainer.act_fn(runner.params, runner.norm)), lo, hi)
    bc = normalised(score(trainer.act_fn({"policy": bc_params}, None)), lo, hi)
    normed = Trainer(cfg.with_fields(normalize_obs=True))
    runner_n = start(normed)
    warm_normalised = normalised(score(normed.act_fn(runner_n.params, runner_n.norm)), lo, hi)
    untrained = trainer.init(jax.random.key(0), cfg.hparams, None)
    cold = normalised(score(trainer.act_fn(untrained.params, untrained.norm)), lo, hi)
    # measured (2026-12-22, AMD EPYC, 16 episodes): raw warm start 0.977 / 0.972 / 0.977 (init keys 0, 1, 2);
    # normalised warm start 0.85 / 0.66 / 0.90; BC 0.98 (32 episodes)
    assert warm > 0.9 and bc > 0.9 and abs(warm - bc) < 0.05, (warm, bc)
    assert warm_normalised > 0.6, warm_normalised
    assert cold < 0.3


@pytest.mark.slow
def test_short_ps_airl_on_vicsek_n20_recovers_through_its_reward_on_three_seeds():
    # The shipped remedies at N = 20 on 3 training seeds, 100 iterations. After the freeze the
    # policy's order first drops (entropy rises while the discriminator is at chance); what brings
    # it back is the AIRL reward, so the test asks for that recovery and a clear margin over random.
    cfg = TrainConfig.from_flat(
        scenario="vicsek",
        n_agents=20,
        algo="airl",
        n_envs=4,
        n_steps=100,
        n_iterations=100,
        n_epochs=4,
        n_minibatches=4,
        disc_steps=8,
        disc_batch=2048,
        g_hidden=(64, 64),
        init_log_std=-1.0,
        action_likelihood="censored",
        bc_warm_start=2000,
        policy_freeze=10,
        anneal_lr=True,
    )
    cfg = cfg.with_fields(hparams=dataclasses.replace(cfg.hparams, lr=3e-3, disc_lr=1e-3))
    trainer = Trainer(cfg)
    env, params = trainer.env, trainer.env_params
    _, expert = _expert(trainer, episodes=20, key=21)
    keys = jax.random.split(jax.random.key(0), 3)
    runners, metrics = jax.jit(jax.vmap(lambda k: trainer.train(k, cfg.hparams, expert)))(keys)
    assert bool(jnp.all(metrics["finite"]))
    order = np.asarray(metrics["true_reward"])  # [3, iterations] mean order parameter of the rollouts
    key = jax.random.key(7)
    score = lambda act: evaluate(env, params, act, key, n_seeds=1, n_episodes=4)["mean"]  # noqa: E731
    lo, hi = score(random_act(env, params)), score(expert_act(env, params))
    for i in range(3):
        end = jax.tree.map(lambda x, i=i: x[i], runners)
        s1 = normalised(score(trainer.act_fn(end.params, end.norm)), lo, hi)
        dip = order[i, cfg.airl.policy_freeze :].min()
        assert s1 > 0.6 and order[i, -10:].mean() > dip + 0.1, (i, s1, dip, order[i, -10:].mean())
