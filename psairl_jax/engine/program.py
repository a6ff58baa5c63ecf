"""PS-PPO and PS-AIRL as one pure, jittable training program (Algorithms 1 and 2).

One iteration = rollout (scan over T, vmap over E envs, the agent axis folded into the batch so
one shared network sees [E*N, D]) -> [PS-AIRL: discriminator update, reward relabelling
r = f(o, a, o') - log pi(a|o)] -> truncation-aware GAE -> PPO epochs x minibatches.
The whole training is a `lax.scan` of that iteration: `jax.jit(train)` compiles once, and
`jax.vmap(train)` over keys and/or `HParams` trains many seeds / settings in one program.
Shapes and loop counts live in `TrainConfig`; what a sweep may vary without recompiling in `HParams`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from psairl_jax import airl, bc, networks, normalizer, ppo
from psairl_jax.engine.config import (
    AIRL_FIELDS,
    FLAT_FIELDS,
    HPARAM_FIELDS,
    TRAIN_ALGOS,
    AIRLConfig,
    HParams,
    PPOConfig,
    TrainConfig,
    check_hparams,
)
from psairl_jax.engine.optim import adam_optimizer, all_finite, fast_permutation, policy_step
from psairl_jax.envs import make
from psairl_jax.rollout import from_env_action, to_env_action

__all__ = [
    "TRAIN_ALGOS",
    "HPARAM_FIELDS",
    "AIRL_FIELDS",
    "FLAT_FIELDS",
    "HParams",
    "TrainConfig",
    "PPOConfig",
    "AIRLConfig",
    "check_hparams",
    "Expert",
    "Trainer",
    "Transition",
    "RunnerState",
    "expert_from_demos",
    "make_train",
]


class Expert(NamedTuple):
    """Expert transitions for the discriminator and the BC warm start, agent axis folded in:
    obs [M, D], actions [M, 2] normalised and clipped to [-1, 1], next_obs [M, D].

    n_valid [] int32 (None: all M): samples are drawn from the first n_valid rows only, so runs on
    different amounts of data (the first M' episodes of one recording) share one program under vmap.
    """

    obs: jax.Array
    actions: jax.Array
    next_obs: jax.Array
    n_valid: jax.Array | None = None

    def rows(self) -> jax.Array:
        """The number of rows samples are drawn from ([] int32)."""
        return jnp.asarray(self.obs.shape[0] if self.n_valid is None else self.n_valid, jnp.int32)

    def with_rows(self, n_valid) -> Expert:
        """The same data, sampled from its first n_valid rows."""
        return self._replace(n_valid=jnp.asarray(n_valid, jnp.int32))


class Transition(NamedTuple):
    """One rollout step for E envs x N agents (leading axes [E, N])."""

    obs: jax.Array
    u: jax.Array  # sampled normalised action [E, N, 2] (clipped to [-1, 1] under "censored")
    mean: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array  # environment reward [E, N] (the frozen reward_fn's when the Trainer has one)
    truncated: jax.Array  # [E]
    next_obs: jax.Array  # true next observation (final one at a time limit)
    # with disc_uniform_frac > 0: uniform random actions [E, N, 2] from the same states and the
    # observation [E, N, D] they would have led to (a counterfactual env step); None otherwise
    u_uniform: jax.Array | None = None
    next_obs_uniform: jax.Array | None = None


@struct.dataclass
class RunnerState:
    params: dict  # {"policy": ..., "value": ...}
    opt_state: Any
    disc_params: Any
    disc_opt_state: Any
    norm: Any
    env_state: Any
    obs: jax.Array  # [E, N, D]
    key: jax.Array
    iteration: jax.Array
    ep_return: jax.Array  # [E] running per-agent true return of the current episode
    last_return: jax.Array  # [E] return of the last finished episode
    episodes: jax.Array  # [] finished episodes so far (per env)


def expert_from_demos(demos, env_params) -> Expert:
    """Fold a Demonstrations object ([M, T, N, ...]) into discriminator inputs."""
    obs, actions, next_obs = demos.flat()
    u = jnp.clip(from_env_action(jnp.asarray(actions), env_params), -1.0, 1.0)
    return Expert(jnp.asarray(obs), u, jnp.asarray(next_obs), jnp.asarray(obs.shape[0], jnp.int32))


class Trainer:
    """Builds the pure functions of one training configuration.

    `init(key, hp, expert) -> RunnerState`, `iteration(runner, hp, expert) -> (runner, metrics)`,
    `run(runner, hp, expert, length) -> (runner, metrics [length])` and
    `train(key, hp, expert) -> (runner, metrics [n_iterations])` are all pure and jittable.

    What varies between uses is passed in, not overridden:
    - `env`, `env_params`: the environment (default: `envs.make` of the config's scenario); any
      object with the `envs` interface whose N and K match the config (e.g. a tracks arena);
    - `reward_fn`: PS-PPO only, a frozen reward in place of the environment's,
      `reward_fn(params, obs [B, D], u [B, 2] clipped, next_obs [B, D]) -> [B]`, its parameters
      carried in `RunnerState.disc_params` (PS-PPO never updates them), so runs with different
      learned rewards share one vmapped program (`true_reward` in the metrics is then its mean).
    PS-AIRL's reward is r = f - log pi; the expert sampler is the `Expert` argument of each.
    """

    def __init__(self, config: TrainConfig, env=None, env_params=None, reward_fn=None):
        config.validate()
        if (env is None) != (env_params is None):
            raise ValueError("pass both env and env_params, or neither")
        if reward_fn is not None and config.airl is not None:
            raise ValueError("a frozen reward_fn replaces the environment's reward in PS-PPO (algo='ppo') only")
        if env is None:
            env, env_params = make(
                config.scenario,
                n_agents=config.n_agents,
                n_neighbours=config.n_neighbours,
                **dict(config.env_overrides),
            )
        elif (config.n_agents, config.n_neighbours) != (env.n_agents, env.n_neighbours):
            raise ValueError(
                f"the training config is for N={config.n_agents}, K={config.n_neighbours} but the environment has "
                f"N={env.n_agents}, K={env.n_neighbours}"
            )
        self.config = config
        self.env, self.env_params = env, env_params
        self.reward_fn = reward_fn
        self.policy = networks.PolicyNet(config.ppo.hidden, 2, config.ppo.init_log_std)
        self.value = networks.ValueNet(config.ppo.hidden)
        # PS-PPO carries discriminator parameters too (a frozen reward_fn's ride there), of the
        # default architecture when it has no AIRL part
        disc = config.airl or AIRLConfig()
        self.disc = networks.Discriminator(disc.g_hidden, disc.h_hidden, disc.g_state_only)

    # --- pieces -------------------------------------------------------------------------------
    @property
    def airl(self) -> bool:
        return self.config.airl is not None

    def policy_apply(self, params, obs):
        return self.policy.apply(params, obs)

    def value_apply(self, params, obs):
        return self.value.apply(params, obs)

    def disc_apply(self, params, obs, act, next_obs, gamma):
        return self.disc.apply(params, obs, act, next_obs, gamma)

    def log_prob(self, mean, log_std, u):
        """log pi(u|o) under the configured action likelihood. mean, log_std, u [B, 2] -> [B]."""
        return networks.action_log_prob(mean, log_std, u, self.config.action_likelihood)

    def reward_g(self, disc_params, obs, act):
        """Learned reward estimator g(o, a) (normalised actions). obs [B, D], act [B, 2] -> [B]."""
        return self.disc.apply(disc_params, obs, act, method=networks.Discriminator.g)

    def init(self, key, hp: HParams | None = None, expert: Expert | None = None) -> RunnerState:
        """A fresh runner; with `bc_warm_start` and an expert, the policy starts from BC on it."""
        hp = self.config.hparams if hp is None else hp
        cfg, env = self.config, self.env
        k_pol, k_val, k_disc, k_env, k_run = jax.random.split(key, 5)
        dummy = jnp.zeros((1, env.obs_size))
        params = {"policy": self.policy.init(k_pol, dummy), "value": self.value.init(k_val, dummy)}
        disc_params = self.disc.init(k_disc, dummy, jnp.zeros((1, 2)), dummy, 0.99)
        opt_state = self.optimizer(hp).init(params)
        disc_opt_state = optax.adam(hp.disc_lr).init(disc_params)
        obs, env_state = jax.vmap(env.reset, (0, None))(jax.random.split(k_env, cfg.n_envs), self.env_params)
        e = cfg.n_envs
        norm = normalizer.init(env.obs_size)
        if self.airl and cfg.airl.bc_warm_start > 0 and expert is not None:
            k_bc = jax.random.fold_in(k_pol, 1)
            if cfg.ppo.normalize_obs:  # statistics of the run's own expert rows only
                valid = jnp.arange(expert.obs.shape[0]) < expert.rows()
                norm = normalizer.update(norm, expert.obs, valid)
            params = {**params, "policy": self.behaviour_clone(params["policy"], norm, expert, k_bc)}
        return RunnerState(
            params=params,
            opt_state=opt_state,
            disc_params=disc_params,
            disc_opt_state=disc_opt_state,
            norm=norm,
            env_state=env_state,
            obs=obs,
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            ep_return=jnp.zeros((e,)),
            last_return=jnp.zeros((e,)),
            episodes=jnp.zeros((), jnp.int32),
        )

    def behaviour_clone(self, policy_params, norm, expert: Expert, key):
        """The warm start: `bc.clone_steps` of `bc_warm_start` Adam steps (lr `bc_lr`, minibatches of
        `bc_batch` drawn with replacement from the expert's rows) under the configured action
        likelihood, on observations normalised by `norm`."""
        cfg = self.config
        apply = lambda p, obs: self.policy_apply(p, self.normalize(norm, obs))  # noqa: E731
        params, _ = bc.clone_steps(
            policy_params,
            apply,
            expert.obs,
            expert.actions,
            key,
            steps=cfg.airl.bc_warm_start,
            batch=cfg.airl.bc_batch,
            lr=cfg.airl.bc_lr,
            likelihood=cfg.action_likelihood,
            n_rows=expert.rows(),
        )
        return params

    def optimizer(self, hp: HParams):
        """The policy/value optimiser (linear lr decay to 0 over the run when `anneal_lr`)."""
        cfg = self.config
        total = cfg.n_iterations * cfg.ppo.n_epochs * cfg.ppo.n_minibatches if cfg.ppo.anneal_lr else None
        return adam_optimizer(hp.lr, hp.max_grad_norm, total)

    def normalize(self, norm, obs):
        return normalizer.normalize(norm, obs, self.config.ppo.normalize_obs)

    def _step_envs(self, keys, env_state, action):
        """`jax.vmap(env.step)` over the E envs, with the reset (state and observation) under
        `lax.cond`, computed only on steps where some env reached its time limit (about half of a
        rollout's observation work saved). Key split and per-env selection are `env.step`'s: the same
        results up to float rounding (tested). Under a vmap over seeds the cond becomes a select.
        keys [E], env_state leaves [E, ...], action [E, N, 2] ->
        (obs [E, N, D], env_state, reward [E, N], truncated [E], final_obs [E, N, D]).
        """
        env, ep = self.env, self.env_params
        k_step, k_reset = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
        obs, new, reward, _ = jax.vmap(env.step_env, (0, 0, 0, None))(k_step, env_state, action, ep)
        trunc = new.t >= env.max_steps

        def with_reset():
            reset_obs, reset_state = jax.vmap(env.reset, (0, None))(k_reset, ep)
            pick = lambda a, b: jnp.where(trunc.reshape(trunc.shape + (1,) * (a.ndim - 1)), a, b)
            return pick(reset_obs, obs), jax.tree.map(pick, reset_state, new)

        out_obs, out_state = jax.lax.cond(jnp.any(trunc), with_reset, lambda: (obs, new))
        return out_obs, out_state, reward, trunc, obs

    def _collect(self, r: RunnerState, key):
        """The rollout, plus V(final obs) [T, E, N] at truncated steps (0 elsewhere).

        Everywhere else V(o_{t+1}) is the next step's value (or, after the last step, the value of
        the runner's observation), so the caller needs no second pass of the value network.
        """
        cfg, env, ep = self.config, self.env, self.env_params
        e, n, d = cfg.n_envs, cfg.n_agents, env.obs_size

        def values_of(obs):  # obs [E, N, D] -> [E, N]
            return self.value_apply(r.params["value"], self.normalize(r.norm, obs).reshape(e * n, d)).reshape(e, n)

        def body(carry, k):
            env_state, obs, ep_ret, last_ret, episodes = carry
            k_act, k_env = jax.random.split(k)
            uniform = self.airl and cfg.airl.disc_uniform_frac > 0
            counterfactual = self._uniform_step(jax.random.fold_in(k, 7), env_state) if uniform else {}
            flat = self.normalize(r.norm, obs).reshape(e * n, d)
            mean, log_std = self.policy_apply(r.params["policy"], flat)
            value = self.value_apply(r.params["value"], flat)
            u = networks.stored_action(
                mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape), cfg.action_likelihood
            )
            logp = self.log_prob(mean, log_std, u)
            action = to_env_action(u.reshape(e, n, 2), ep)
            keys = jax.random.split(k_env, e)
            next_obs, env_state, reward, trunc, final_obs = self._step_envs(keys, env_state, action)
            final_value = jax.lax.cond(jnp.any(trunc), lambda: values_of(final_obs), lambda: jnp.zeros((e, n)))
            ep_ret = ep_ret + jnp.mean(reward, axis=-1)
            last_ret = jnp.where(trunc, ep_ret, last_ret)
            ep_ret = jnp.where(trunc, 0.0, ep_ret)
            episodes = episodes + jnp.any(trunc).astype(jnp.int32)
            tr = Transition(
                obs,
                u.reshape(e, n, 2),
                mean.reshape(e, n, 2),
                logp.reshape(e, n),
                value.reshape(e, n),
                reward,
                trunc,
                final_obs,
                **counterfactual,
            )
            return (env_state, next_obs, ep_ret, last_ret, episodes), (tr, final_value)

        carry = (r.env_state, r.obs, r.ep_return, r.last_return, r.episodes)
        carry, (traj, final_values) = jax.lax.scan(body, carry, jax.random.split(key, cfg.n_steps))
        env_state, obs, ep_ret, last_ret, episodes = carry
        r = r.replace(env_state=env_state, obs=obs, ep_return=ep_ret, last_return=last_ret, episodes=episodes)
        if self.reward_fn is not None:  # relabel with the frozen reward, from what the env executed
            u = jnp.clip(traj.u, -1.0, 1.0).reshape(-1, 2)
            learned = self.reward_fn(r.disc_params, traj.obs.reshape(-1, d), u, traj.next_obs.reshape(-1, d))
            traj = traj._replace(reward=learned.reshape(cfg.n_steps, e, n))
        return r, traj, final_values

    def _uniform_step(self, key, env_state) -> dict:
        """Uniform random actions u [E, N, 2] in the box from `env_state` and the observations
        [E, N, D] one env step under them gives (the state itself is discarded)."""
        cfg, ep = self.config, self.env_params
        k_u, k_step = jax.random.split(key)
        u = jax.random.uniform(k_u, (cfg.n_envs, cfg.n_agents, 2), minval=-1.0, maxval=1.0)
        obs, _, _, _ = jax.vmap(self.env.step_env, (0, 0, 0, None))(
            jax.random.split(k_step, cfg.n_envs), env_state, to_env_action(u, ep), ep
        )
        return {"u_uniform": u, "next_obs_uniform": obs}

    def _next_values(self, r: RunnerState, traj: Transition, final_values) -> jax.Array:
        """V(o_{t+1}) [T, E, N] for GAE: the next step's value, V(final obs) at a truncation.

        `r` is the runner after the rollout (same parameters and statistics as during it).
        """
        cfg, d = self.config, self.env.obs_size
        last = self.value_apply(r.params["value"], self.normalize(r.norm, r.obs).reshape(-1, d))
        shifted = jnp.concatenate([traj.value[1:], last.reshape(1, cfg.n_envs, cfg.n_agents)], axis=0)
        return jnp.where(traj.truncated[:, :, None], final_values, shifted)

    def _disc_update(self, r: RunnerState, hp: HParams, expert: Expert, policy_flat, key, uniform_flat=None):
        """`disc_steps` Adam steps of balanced logistic regression, expert vs policy samples.

        policy_flat: (obs [B, D], clipped u [B, 2], next_obs [B, D]) and optionally log pi(u|obs)
        [B] under the current policy (then the policy network is not run again on policy samples).
        uniform_flat: (obs [B, D], u [B, 2], next_obs [B, D]) counterfactual uniform-action
        transitions; with `disc_uniform_frac` > 0 they make up that fraction of each negative batch
        and every logit uses the mixture density (airl.mixture_log_pi) in place of pi.
        """
        cfg = self.config
        opt = optax.adam(hp.disc_lr)
        n_policy = policy_flat[0].shape[0]
        n_expert = expert.rows()

        def log_pi(obs, u):
            mean, log_std = self.policy_apply(r.params["policy"], self.normalize(r.norm, obs))
            return jax.lax.stop_gradient(self.log_prob(mean, log_std, u))

        alpha = cfg.airl.disc_uniform_frac
        n_uniform = round(alpha * cfg.airl.disc_batch) if uniform_flat is not None else 0
        censored = cfg.action_likelihood == "censored"
        mixed = lambda lp, u: airl.mixture_log_pi(lp, u, alpha, censored) if n_uniform else lp  # noqa: E731

        def step(carry, k):
            dp, ds = carry
            k_p, k_e, k_u = jax.random.split(k, 3)
            ip = jax.random.randint(k_p, (cfg.airl.disc_batch - n_uniform,), 0, n_policy)
            ie = jax.random.randint(k_e, (cfg.airl.disc_batch,), 0, n_expert)
            po, pu, pno = (x[ip] for x in policy_flat[:3])
            plp = policy_flat[3][ip] if len(policy_flat) > 3 else log_pi(po, pu)
            if n_uniform:  # negatives: policy rows then uniform-action rows, all scored by the mixture
                iu = jax.random.randint(k_u, (n_uniform,), 0, uniform_flat[0].shape[0])
                uo, uu, uno = (x[iu] for x in uniform_flat)
                po, pu, pno = (jnp.concatenate(p, 0) for p in ((po, uo), (pu, uu), (pno, uno)))
                plp = jnp.concatenate([plp, log_pi(uo, uu)], 0)
            eo, eu, eno = expert.obs[ie], expert.actions[ie], expert.next_obs[ie]
            pb = airl.DiscBatch(po, pu, pno, mixed(plp, pu))
            eb = airl.DiscBatch(eo, eu, eno, mixed(log_pi(eo, eu), eu))
            (_, m), g = jax.value_and_grad(airl.disc_loss, has_aux=True)(
                dp, self.disc_apply, eb, pb, hp.gamma, hp.grad_penalty
            )
            upd, ds = opt.update(g, ds, dp)
            return (optax.apply_updates(dp, upd), ds), m

        (dp, ds), metrics = jax.lax.scan(
            step, (r.disc_params, r.disc_opt_state), jax.random.split(key, cfg.airl.disc_steps)
        )
        return dp, ds, jax.tree.map(lambda x: x[-1], metrics)

    def _ppo_update(self, r: RunnerState, hp: HParams, batch: ppo.PPOBatch, key, policy_step=1.0):
        """`n_epochs` passes over the batch [B, ...] in `n_minibatches` shuffled minibatches.

        Each epoch draws one permutation (`fast_permutation`) and each minibatch gathers its rows.
        The policy's updates are scaled by `policy_step` (traced, in [0, 1]: 0 while frozen, a ramp
        in the warm-up); at 0, or once `hp.target_kl` is exceeded, only the value function learns.
        """
        cfg = self.config
        opt = self.optimizer(hp)
        b = cfg.batch_size
        mb = b // cfg.ppo.n_minibatches

        def minibatch(carry, idx):
            params, opt_state, stopped = carry
            data = jax.tree.map(lambda x: x[idx], batch)
            (_, m), g = jax.value_and_grad(ppo.ppo_loss, has_aux=True)(
                params,
                self.policy_apply,
                self.value_apply,
                data,
                hp.clip_eps,
                hp.vf_coef,
                hp.ent_coef,
                hp.vf_clip,
                log_prob_fn=self.log_prob,
            )
            # the KL is measured before this step, so at most one step lands past the limit
            stopped = stopped | ((hp.target_kl > 0) & (m["approx_kl"] > 1.5 * hp.target_kl))
            keep = jnp.where(stopped, 0.0, policy_step)
            # the moments see the gradient unless the policy is KL-stopped (or, by default, frozen)
            seen = ~stopped if self.airl and cfg.airl.adam_through_freeze else keep > 0
            g = {**g, "policy": jax.tree.map(lambda x: x * seen, g["policy"])}
            upd, opt_state = opt.update(g, opt_state, params)  # Adam's momentum would move it: mask upd
            upd = {**upd, "policy": jax.tree.map(lambda x: x * keep, upd["policy"])}
            m["policy_updates"] = keep
            return (optax.apply_updates(params, upd), opt_state, stopped), m

        def epoch(carry, k):
            return jax.lax.scan(minibatch, carry, fast_permutation(k, b).reshape(cfg.ppo.n_minibatches, mb))

        (params, opt_state, _), metrics = jax.lax.scan(
            epoch, (r.params, r.opt_state, jnp.zeros((), bool)), jax.random.split(key, cfg.ppo.n_epochs)
        )
        return params, opt_state, jax.tree.map(jnp.mean, metrics)

    def iteration(self, r: RunnerState, hp: HParams, expert: Expert | None = None):
        """One PS-PPO / PS-AIRL iteration. Returns (runner, metrics dict of scalars)."""
        cfg, env = self.config, self.env
        t, e, n, d = cfg.n_steps, cfg.n_envs, cfg.n_agents, env.obs_size
        if self.airl and expert is None:
            raise ValueError("PS-AIRL needs expert transitions")
        key, k_roll, k_disc, k_ppo = jax.random.split(r.key, 4)
        r, traj, final_values = self._collect(r, k_roll)

        obs_n = self.normalize(r.norm, traj.obs).reshape(-1, d)
        next_values = self._next_values(r, traj, final_values)
        metrics = {}
        if self.airl:
            u_c = jnp.clip(traj.u, -1.0, 1.0).reshape(-1, 2)
            raw_obs, raw_next = traj.obs.reshape(-1, d), traj.next_obs.reshape(-1, d)
            if cfg.action_likelihood == "censored":  # the rollout already scored the clipped action
                logp_c = traj.log_prob.reshape(-1)
            else:  # log pi of the clipped actions from the rollout's means: no second policy pass
                log_std = self.policy_apply(r.params["policy"], obs_n[:1])[1]
                logp_c = self.log_prob(traj.mean.reshape(-1, 2), jnp.broadcast_to(log_std, (t * e * n, 2)), u_c)
            uniform_flat = None
            if traj.u_uniform is not None:
                uniform_flat = (raw_obs, traj.u_uniform.reshape(-1, 2), traj.next_obs_uniform.reshape(-1, d))
            dp, ds, dm = self._disc_update(r, hp, expert, (raw_obs, u_c, raw_next, logp_c), k_disc, uniform_flat)
            r = r.replace(disc_params=dp, disc_opt_state=ds)
            f = self.disc_apply(dp, raw_obs, u_c, raw_next, hp.gamma)
            reward = airl.airl_reward(f, logp_c)
            metrics.update({f"disc_{k}": v for k, v in dm.items()})
            metrics["airl_reward"] = jnp.mean(reward)
            metrics["learned_f"] = jnp.mean(f)
            metrics["policy_log_pi"] = jnp.mean(logp_c)
            if cfg.airl.normalize_reward:
                reward = reward / (jnp.std(reward) + 1e-8)
            reward = reward.reshape(t, e * n)
        else:
            reward = traj.reward.reshape(t, e * n)
        reward = reward * hp.reward_scale

        adv, ret = self._advantages(reward, traj, next_values, hp)
        batch = ppo.PPOBatch(
            obs_n,
            traj.u.reshape(-1, 2),
            traj.log_prob.reshape(-1),
            adv.reshape(-1),
            ret.reshape(-1),
            traj.value.reshape(-1),
        )
        params, opt_state, pm = self._ppo_update(r, hp, batch, k_ppo, self._policy_step(r.iteration))
        norm = normalizer.update(r.norm, traj.obs) if cfg.ppo.normalize_obs else r.norm
        r = r.replace(params=params, opt_state=opt_state, norm=norm, key=key, iteration=r.iteration + 1)

        metrics.update(pm, mean_return=jnp.mean(r.last_return), episodes=r.episodes, true_reward=jnp.mean(traj.reward))
        losses = jnp.stack([pm["policy_loss"], pm["value_loss"]])
        metrics["finite"] = (
            all_finite(params)
            & all_finite(r.disc_params)
            & jnp.all(jnp.isfinite(reward))
            & jnp.all(jnp.isfinite(losses))
        )
        return r, metrics

    def _policy_step(self, iteration) -> jax.Array:
        """The scale of the policy's updates this iteration (optim.policy_step; PS-PPO: always 1)."""
        cfg = self.config
        return policy_step(iteration, cfg.airl.policy_freeze, cfg.airl.policy_warmup) if self.airl else jnp.ones(())

    def _advantages(self, reward, traj: Transition, next_values, hp: HParams):
        """Truncation-aware GAE per agent stream. reward [T, E*N] (what PPO is trained on),
        next_values [T, E, N] -> (advantages [T, E*N], returns [T, E*N])."""
        cfg = self.config
        t, en = cfg.n_steps, cfg.n_envs * cfg.n_agents
        trunc = jnp.broadcast_to(traj.truncated[:, :, None], traj.value.shape).reshape(t, en)
        return jax.vmap(ppo.gae, in_axes=(1, 1, 1, 1, 1, None, None), out_axes=1)(
            reward,
            traj.value.reshape(t, en),
            next_values.reshape(t, en),
            jnp.zeros_like(trunc),
            trunc,
            hp.gamma,
            hp.lam,
        )

    def run(self, r: RunnerState, hp: HParams, expert: Expert | None, length: int):
        """`length` iterations as one scan: (runner, metrics with a leading [length] axis)."""
        return jax.lax.scan(lambda c, _: self.iteration(c, hp, expert), r, None, length=length)

    def train(self, key, hp: HParams | None = None, expert: Expert | None = None):
        """The whole training as one pure function: (final runner, metrics [n_iterations])."""
        hp = self.config.hparams if hp is None else hp
        return self.run(self.init(key, hp, expert), hp, expert, self.config.n_iterations)

    # --- acting with a trained policy ---------------------------------------------------------
    def act_fn(self, params, norm, deterministic: bool = False):
        """act(key, obs [N, D], state) -> physical action [N, 2] for rollout.run_episodes."""

        def act(key, obs, state):
            del state
            mean, log_std = self.policy_apply(params["policy"], self.normalize(norm, obs))
            u = mean if deterministic else mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
            return to_env_action(u, self.env_params)

        return act


def make_train(config: TrainConfig, expert: Expert | None = None):
    """`train(key, hparams=None) -> (runner, metrics)`: one pure function, jit- and vmap-able."""
    trainer = Trainer(config)

    def train(key, hparams: HParams | None = None):
        return trainer.train(key, hparams, expert)

    return train
