"""The training program (train.py): a PPO probe with a known answer, the rollout's shortcuts
against the plain formulas, jit / no-jit and vmap agreement, and two small learning tests with a
margin over the random policy (PS-PPO on rendezvous, PS-AIRL on Vicsek). That the program is
traced once for a whole run is tested through the host loop in test_loop.py."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from psairl_jax import networks, ppo
from psairl_jax.engine.optim import adam_optimizer, fast_permutation
from psairl_jax.engine.program import (
    HParams,
    TrainConfig,
    Trainer,
    check_hparams,
    expert_from_demos,
    make_train,
)
from psairl_jax.evaluate import evaluate, expert_act, random_act
from psairl_jax.pipeline import collect_demos
from psairl_jax.rollout import to_env_action

# A tiny configuration whose episodes (12 steps) end inside the second rollout of 8 steps, so
# every shortcut around truncation is exercised.
TINY = TrainConfig.from_flat(
    scenario="rendezvous",
    n_agents=3,
    n_neighbours=2,
    env_overrides=(("max_steps", 12),),
    n_envs=2,
    n_steps=8,
    n_iterations=3,
    n_epochs=2,
    n_minibatches=2,
)
TINY_AIRL = TINY.with_fields(scenario="vicsek", algo="airl", disc_steps=2, disc_batch=16, g_hidden=(8,))
TINY_TRAINER = Trainer(TINY)
INIT = jax.jit(TINY_TRAINER.init)  # shared by the tests below, so each program compiles once
ITERATION = jax.jit(TINY_TRAINER.iteration)


def hparams(**values) -> HParams:
    """TINY's hyperparameters as float32 arrays (one signature for every compiled program)."""
    hp = dataclasses.replace(TINY.hparams, **values)
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), hp)


def leaves_close(a, b, rtol=1e-5, atol=1e-6):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def tiny_expert(trainer: Trainer, episodes: int = 2):
    env, params = trainer.env, trainer.env_params
    demos = collect_demos(
        env, params, expert_act(env, params), jax.random.key(5), episodes, seed=0, score=None, source="rule"
    )
    return expert_from_demos(demos, params)


# --------------------------------------------------------------------------- probe problem


def test_ppo_solves_a_one_step_bandit_and_its_value_matches_the_expected_reward():
    """Constant observation, reward -||a - a*||^2: the optimum is mean = a*, and the value of the
    final policy N(mean, sigma^2) is E[r] = -||mean - a*||^2 - sum(sigma^2)."""
    a_star = jnp.array([0.5, -0.3])
    b = 256
    policy, value = networks.PolicyNet((32,), 2, -0.5), networks.ValueNet((32,))
    obs = jnp.ones((b, 3))
    k_pol, k_val, k_run = jax.random.split(jax.random.key(0), 3)
    params = {"policy": policy.init(k_pol, obs[:1]), "value": value.init(k_val, obs[:1])}
    opt = optax.adam(3e-3)

    def iteration(carry, key):
        params, opt_state = carry
        mean, log_std = policy.apply(params["policy"], obs)
        u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        v = value.apply(params["value"], obs)
        r = -jnp.sum(jnp.square(u - a_star), axis=-1)
        done = jnp.ones((b, 1), bool)  # every episode terminates after its one step
        adv, ret = jax.vmap(ppo.gae, in_axes=(0, 0, 0, 0, 0, None, None))(
            r[:, None], v[:, None], jnp.zeros((b, 1)), done, ~done, 0.99, 0.95
        )
        batch = ppo.PPOBatch(obs, u, networks.log_prob(mean, log_std, u), adv[:, 0], ret[:, 0], v)

        def epoch(c, _):
            p, s = c
            g = jax.grad(lambda p: ppo.ppo_loss(p, policy.apply, value.apply, batch, 0.2, 0.5, 0.0, 0.0)[0])(p)
            upd, s = opt.update(g, s, p)
            return (optax.apply_updates(p, upd), s), None

        return jax.lax.scan(epoch, (params, opt_state), None, length=4)[0], jnp.mean(r)

    train = jax.jit(lambda p, k: jax.lax.scan(iteration, (p, opt.init(p)), jax.random.split(k, 200)))
    (params, _), mean_rewards = train(params, k_run)
    mean, log_std = policy.apply(params["policy"], obs[:1])
    np.testing.assert_allclose(mean[0], a_star, atol=0.05)
    expected = -jnp.sum(jnp.square(mean[0] - a_star)) - jnp.sum(jnp.exp(2.0 * log_std[0]))
    np.testing.assert_allclose(value.apply(params["value"], obs[:1])[0], expected, atol=0.05)
    assert mean_rewards[-1] > 0.2 * mean_rewards[0]  # the mean reward improved at least five-fold


# --------------------------------------------------------------------------- rollout shortcuts


def test_rollout_replays_with_the_environments_own_step_and_bootstraps_from_true_next_observations():
    """The rollout's shortcuts against the plain formulas, over an episode boundary:
    - its env stepping (a reset only on steps where an env truncates) gives what `vmap(env.step)`
      gives for the same actions and keys (up to float rounding: XLA fuses the programs apart);
    - V(o_{t+1}) taken from the next step's value (V(final obs) at a truncation) equals the value
      network on every recorded next observation;
    - the recorded means and log-probabilities (reused by PS-AIRL) are the policy's."""
    trainer = TINY_TRAINER
    env, ep, e, d = trainer.env, trainer.env_params, TINY.n_envs, trainer.env.obs_size
    collect = jax.jit(trainer._collect)
    r0, _, _ = collect(INIT(jax.random.key(3), hparams()), jax.random.key(4))  # the second rollout crosses step 12
    r, traj, final_values = collect(r0, jax.random.key(5))
    assert bool(jnp.all(traj.truncated[3])) and int(jnp.sum(traj.truncated)) == e

    step_ref = jax.jit(jax.vmap(env.step, (0, 0, 0, None)))
    state = r0.env_state
    next_obs = jnp.concatenate([traj.obs[1:], r.obs[None]])
    for t, k in enumerate(jax.random.split(jax.random.key(5), TINY.n_steps)):  # the rollout's key schedule
        keys = jax.random.split(jax.random.split(k)[1], e)
        obs, state, reward, _, trunc, info = step_ref(keys, state, to_env_action(traj.u[t], ep), ep)
        np.testing.assert_array_equal(trunc, traj.truncated[t])
        leaves_close((obs, reward, info["final_obs"]), (next_obs[t], traj.reward[t], traj.next_obs[t]))
    leaves_close(state, r.env_state)

    @jax.jit
    def plain_formulas(r, traj, final_values):
        direct = trainer.value_apply(r.params["value"], trainer.normalize(r.norm, traj.next_obs).reshape(-1, d))
        mean, log_std = trainer.policy_apply(r.params["policy"], trainer.normalize(r.norm, traj.obs).reshape(-1, d))
        logp = networks.log_prob(mean, log_std, traj.u.reshape(-1, 2))
        return trainer._next_values(r, traj, final_values).reshape(-1), direct, mean, logp

    next_values, direct, mean, logp = plain_formulas(r, traj, final_values)
    np.testing.assert_allclose(next_values, direct, rtol=1e-5, atol=1e-6)
    assert not np.allclose(traj.next_obs[3], traj.obs[4])  # at the truncation the reset observation differs
    np.testing.assert_allclose(traj.mean.reshape(-1, 2), mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(traj.log_prob.reshape(-1), logp, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n", [1, 2, 7, 1000, 40960])
def test_permutation_holds_every_index_exactly_once(n):
    p = np.asarray(fast_permutation(jax.random.key(n), n))
    assert p.dtype == np.int32
    np.testing.assert_array_equal(np.sort(p), np.arange(n))
    if n > 2:
        assert not np.array_equal(p, np.arange(n))


def test_permutation_sends_each_index_to_each_position_equally_often():
    """20000 permutations of 5: every (index, position) count is 4000 within 5 standard deviations
    (binomial std sqrt(20000 * 0.2 * 0.8) = 57)."""
    perms = np.asarray(jax.jit(jax.vmap(lambda k: fast_permutation(k, 5)))(jax.random.split(jax.random.key(0), 20000)))
    counts = np.stack([np.bincount(perms[:, pos], minlength=5) for pos in range(5)])
    assert np.all(np.abs(counts - 4000) < 5 * 57)


# --------------------------------------------------------------------------- program properties


def test_one_iteration_gives_the_same_result_with_and_without_jit():
    """Called without jit, the iteration runs op by op around its scans (which XLA still compiles
    one by one); `jax.disable_jit()` would be stricter but costs a minute of per-op compiles."""
    hp = hparams()
    r = ITERATION(INIT(jax.random.key(6), hp), hp)[0]  # start after one update
    jitted = ITERATION(r, hp)
    plain = TINY_TRAINER.iteration(r, hp)
    leaves_close(jitted, plain, rtol=2e-4, atol=2e-5)


@pytest.fixture(scope="module")
def three_vmapped_runs():
    """Two iterations of one vmapped program for (key 0, lr 1e-4), (key 1, lr 1e-4) and
    (key 0, lr 1e-2), and the single runs of the same three settings."""
    keys = jax.random.split(jax.random.key(7), 2)[jnp.array([0, 1, 0])]
    hps = [hparams(lr=1e-4), hparams(lr=1e-4), hparams(lr=1e-2)]
    hp_batch = jax.tree.map(lambda *x: jnp.stack(x), *hps)

    def two_iterations(key, hp):
        r = TINY_TRAINER.init(key, hp)
        r = TINY_TRAINER.iteration(r, hp)[0]
        return TINY_TRAINER.iteration(r, hp)

    batched = jax.jit(jax.vmap(two_iterations))(keys, hp_batch)
    single = []
    for k, hp in zip(keys, hps, strict=True):
        r = INIT(k, hp)
        single.append(ITERATION(ITERATION(r, hp)[0], hp))
    inits = [INIT(k, hp) for k, hp in zip(keys, hps, strict=True)]
    return [jax.tree.map(lambda x, i=i: x[i], batched) for i in range(3)], single, inits


def test_vmap_over_two_keys_equals_two_single_runs(three_vmapped_runs):
    batched, single, _ = three_vmapped_runs
    for i in (0, 1):
        leaves_close(batched[i], single[i], rtol=1e-4, atol=1e-5)
    kernel = lambda run: run[0].params["value"]["params"]["v"]["Dense_0"]["kernel"]  # noqa: E731
    assert not np.allclose(kernel(batched[0]), kernel(batched[1]))  # the two seeds differ


def test_vmap_over_two_learning_rates_trains_two_different_policies(three_vmapped_runs):
    batched, single, inits = three_vmapped_runs
    leaves_close(batched[2], single[2], rtol=1e-4, atol=1e-5)
    moved = [optax.global_norm(jax.tree.map(jnp.subtract, batched[i][0].params, inits[i].params)) for i in (0, 2)]
    assert moved[1] > 10 * moved[0] > 0  # a 100 x larger step size moves the parameters much further
    assert bool(batched[2][1]["finite"])


# --------------------------------------------------------------------------- configuration


def test_annealed_learning_rate_decays_linearly_to_zero_over_the_updates():
    # A constant gradient makes every Adam step (m_hat / sqrt(v_hat)) exactly 1, so the k-th move
    # is lr * (1 - k / 4): 0.1, 0.075, 0.05, 0.025, then 0 once the 4 updates are spent.
    opt = adam_optimizer(0.1, 1e9, anneal_over=4)
    x = jnp.zeros(())
    state = opt.init(x)
    path = []
    for _ in range(6):
        upd, state = opt.update(jnp.ones(()), state, x)
        x = optax.apply_updates(x, upd)
        path.append(float(x))
    np.testing.assert_allclose(path, [-0.1, -0.175, -0.225, -0.25, -0.25, -0.25], rtol=1e-4)  # Adam eps = 1e-5


def test_trainer_anneals_over_its_whole_run():
    cfg = TINY.with_fields(anneal_lr=True, hparams=HParams(lr=0.5))
    opt = Trainer(cfg).optimizer(cfg.hparams)
    total = cfg.n_iterations * cfg.ppo.n_epochs * cfg.ppo.n_minibatches  # 12 updates
    x = jnp.zeros(())
    state = opt.init(x)
    for _ in range(total):
        _, state = opt.update(jnp.ones(()), state, x)
    upd, _ = opt.update(jnp.ones(()), state, x)
    assert float(upd) == 0.0


def test_config_round_trips_through_its_dict_form():
    cfg = TINY_AIRL.with_fields(hidden=(16, 8), anneal_lr=True, hparams=HParams(lr=1e-3, gamma=0.9))
    back = TrainConfig.from_dict(cfg.to_dict())
    assert back == cfg


@pytest.mark.parametrize(
    "change, message",
    [
        ({"algo": "gail"}, "unknown algorithm"),
        ({"n_envs": 0}, "n_envs must be at least 1"),
        ({"n_minibatches": 5}, "does not split into 5 minibatches"),
        ({"hidden": (64, 0)}, "layer widths must be positive"),
        ({"hparams": HParams(lr=float("nan"))}, "lr must be finite"),
        ({"hparams": HParams(gamma=1.5)}, "gamma must be <= 1"),
    ],
)
def test_bad_settings_are_rejected_with_one_sentence(change, message):
    with pytest.raises(ValueError, match=message):
        Trainer(TINY.with_fields(**change))


def test_hyperparameter_checks_skip_nothing_and_accept_batched_values():
    check_hparams(HParams(lr=np.array([1e-4, 1e-3])))
    with pytest.raises(ValueError, match="disc_lr must be > 0"):
        check_hparams(HParams(disc_lr=np.array([1e-4, 0.0])))


def test_airl_without_expert_data_is_refused():
    trainer = Trainer(TINY_AIRL)
    runner = jax.eval_shape(trainer.init, jax.random.key(0))
    with pytest.raises(ValueError, match="needs expert transitions"):
        trainer.iteration(runner, TINY_AIRL.hparams, None)


# --------------------------------------------------------------------------- learning


def test_short_rendezvous_ps_ppo_training_beats_the_random_policy_by_a_clear_margin():
    # each agent trains on its share of eq. 11, as the shipped expert does: with the team reward
    # this budget left training seeds 0 and 3 near random on an AMD EPYC (-218, -173)
    cfg = TrainConfig.from_flat(
        scenario="rendezvous",
        n_agents=5,
        n_envs=8,
        n_steps=100,
        n_iterations=50,
        init_log_std=-1.0,
        env_overrides=(("reward_split", "agent"),),
        hparams=HParams(lr=1e-3),
    )
    trainer = Trainer(cfg)
    runner, metrics = jax.jit(make_train(cfg))(jax.random.key(0))
    assert bool(jnp.all(metrics["finite"]))
    env, params = trainer.env, trainer.env_params
    key = jax.random.key(7)
    random = evaluate(env, params, random_act(env, params), key, n_seeds=2, n_episodes=8)
    learned = evaluate(env, params, trainer.act_fn(runner.params, runner.norm), key, n_seeds=2, n_episodes=8)
    # measured (2026-12-22): random -229, learned -51 / -45 / -41 / -46 (training seeds 0-3)
    assert learned["mean"] > random["mean"] + 100


def test_tiny_ps_airl_on_vicsek_beats_the_random_policy_by_a_clear_margin():
    cfg = TrainConfig.from_flat(
        scenario="vicsek",
        n_agents=5,
        algo="airl",
        n_envs=8,
        n_steps=100,
        n_iterations=80,
        g_hidden=(64, 64),
        init_log_std=-1.0,
        disc_steps=16,
        disc_batch=512,
        hparams=HParams(lr=1e-3, disc_lr=1e-3),
    )
    trainer = Trainer(cfg)
    env, params = trainer.env, trainer.env_params
    demos = collect_demos(
        env, params, expert_act(env, params), jax.random.key(100), 20, seed=0, score=None, source="rule"
    )
    runner, metrics = jax.jit(make_train(cfg, expert_from_demos(demos, params)))(jax.random.key(0))
    assert bool(jnp.all(metrics["finite"]))
    key = jax.random.key(7)
    random = evaluate(env, params, random_act(env, params), key, n_seeds=1, n_episodes=8)
    learned = evaluate(
        env, params, trainer.act_fn(runner.params, runner.norm, deterministic=True), key, n_seeds=1, n_episodes=8
    )
    # measured: random 119 +- 3 (sum of the order parameter over 300 steps), learned 233
    # (training seeds 0, 1, 2: 233, 227, 165)
    assert learned["mean"] > random["mean"] + 40
