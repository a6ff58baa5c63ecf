"""Does the reward PS-AIRL learns explain the behaviour? Two checks.

    python experiments/reward_recovery.py --out DIR [--quick] [--scenarios rendezvous,vicsek]
        [--agents 10] [--demos 150] [--seeds 2] [--budget STEPS] [--retrain-budget STEPS]

(a) Re-training. A fresh PS-PPO policy is trained from scratch on the frozen learned reward,
    once on g(o, a) alone and once on f = g + gamma h(o') - h(o), and scored with the true reward
    (rendezvous) or the order parameter (Vicsek); normalised: random 0, expert 1. The learned
    reward is scaled by 1 / std of g over the demonstrations (PPO sees no reward normalisation).
    One program trains every (seed, g or f) pair: see common.learned_reward_trainer. PPO settings:
    pipeline.default_expert_config (the rendezvous expert's), with the scenario swapped.

(b) Rendezvous only: agreement of the learned g and f with the true per-step reward on held-out
    rollouts of the expert, of uniform random actions, and of a mixed policy (each agent-step the
    expert's action with probability 1/2, else a random one): Pearson and Spearman correlations per
    agent-step, per step (swarm mean) and for discounted returns (gamma = 0.99, per agent over the
    whole episode); and the EPIC pseudometric (Gleave et al. 2020): both rewards canonicalised with
    the coverage distribution of random-policy transitions (states S, S' drawn independently from
    its visited states, actions A uniform over the action box, J samples per expectation),
    C(R)(s, a, s') = R(s, a, s') + E[gamma R(s', A, S') - R(s, A, S') - gamma R(S, A, S')],
    then the Pearson distance D = sqrt((1 - rho) / 2) over random-policy transitions (0 = the same
    reward up to shaping and positive scale, 1 = opposite). The true reward per agent is
    R = -mean_{i<j} min(d_ij, R)/R (after the step) - c |a_i|^2 with the agent's own normalised action.

Writes DIR/reward_recovery.json and DIR/reward_recovery.md.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from psairl_jax.envs.rendezvous import mean_pair_distance  # noqa: E402
from psairl_jax.evaluate import random_act  # noqa: E402
from psairl_jax.rollout import from_env_action, run_episodes  # noqa: E402
from psairl_jax.train import Trainer  # noqa: E402

QUICK = {
    "agents": 5,
    "demos": 3,
    "seeds": 1,
    "budget": 8_000,
    "retrain_budget": 8_000,
    "expert_budget": 8_000,
    "eval_episodes": 2,
    "rollouts": 1,
    "epic_transitions": 256,
    "epic_samples": 16,
}
DEFAULTS = {
    "agents": 10,
    "demos": 150,
    "seeds": 2,
    "budget": None,
    "retrain_budget": None,
    "expert_budget": None,
    "eval_episodes": 10,
    "rollouts": 8,
    "epic_transitions": 4096,
    "epic_samples": 256,
}


UsageError, _Parser = common.UsageError, common.Parser


def build_parser():
    p = _Parser(prog="python experiments/reward_recovery.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true", help="a tiny run (for tests)")
    p.add_argument("--scenarios", default="rendezvous,vicsek")
    for k, h in (
        ("agents", "N"),
        ("demos", "M demonstrations"),
        ("seeds", "PS-AIRL seeds (one re-training each)"),
        ("budget", "PS-AIRL agent-steps (default: the profile's)"),
        ("retrain-budget", "PS-PPO agent-steps on the learned reward (default: the expert's, 2.4M)"),
        ("expert-budget", "rendezvous expert agent-steps (default: the pipeline's)"),
        ("eval-episodes", "episodes per seed"),
        ("rollouts", "held-out episodes per policy for (b)"),
        ("epic-transitions", "coverage transitions for EPIC"),
        ("epic-samples", "samples per canonicalisation expectation"),
    ):
        p.add_argument(f"--{k}", type=int, default=None, help=h)
    p.add_argument("--profile", default="grid", choices=common.PROFILES, help="PS-AIRL settings (common.airl_config)")
    p.add_argument(
        "--cache",
        default=None,
        help="experts and PS-AIRL models (default DIR/cache; share it with paper_tables.py to reuse its N = 10 models)",
    )
    return p


def parse(argv):
    a = build_parser().parse_args(argv)
    base = QUICK if a.quick else DEFAULTS
    st = {k: (getattr(a, k) if getattr(a, k) is not None else base[k]) for k in DEFAULTS}
    for k, v in st.items():
        if v is not None and v < 1:
            raise UsageError(f"--{k.replace('_', '-')} must be at least 1, got {v}")
    st["scenarios"] = [s.strip() for s in a.scenarios.split(",") if s.strip()]
    if not st["scenarios"] or any(s not in ("rendezvous", "vicsek") for s in st["scenarios"]):
        raise UsageError(f"--scenarios must name rendezvous and/or vicsek, got {a.scenarios!r}")
    st["out"], st["cache"], st["quick"] = a.out, a.cache or os.path.join(a.out, "cache"), a.quick
    st["profile"] = a.profile
    return st


# --------------------------------------------------------------------------- statistics
def rankdata(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties given their average rank (as scipy.stats.rankdata)."""
    x = np.asarray(x, np.float64).ravel()
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(x.size)
    ranks[order] = np.arange(1, x.size + 1)
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=ranks)
    return sums[inv] / counts[inv]


def pearson(a, b) -> float:
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    a, b = a - a.mean(), b - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else float("nan")


def spearman(a, b) -> float:
    return pearson(rankdata(a), rankdata(b))


def correlations(learned, true) -> dict:
    return {"pearson": pearson(learned, true), "spearman": spearman(learned, true)}


def discounted_returns(r: np.ndarray, gamma: float) -> np.ndarray:
    """r [E, T, N] -> sum_t gamma^t r_t, [E, N]."""
    w = gamma ** np.arange(r.shape[1])
    return np.einsum("etn,t->en", r, w)


# --------------------------------------------------------------------------- (b) rollouts and rewards
def mixed_act(act_a, act_b, p: float = 0.5):
    def act(key, obs, state):
        k_a, k_b, k_c = jax.random.split(key, 3)
        a, b = act_a(k_a, obs, state), act_b(k_b, obs, state)
        pick = jax.random.uniform(k_c, (a.shape[0], 1)) < p
        return jnp.where(pick, a, b)

    return act


def rollout_rewards(env, ep, act, key, n_episodes: int, airl_trainer, disc_params) -> dict:
    """Held-out episodes of `act`: true, g and f rewards per agent-step [E, T, N] (numpy)."""
    episodes = jax.jit(lambda k: run_episodes(env, ep, act, k, n_episodes))(key)
    return _rewards_of(env, ep, episodes, airl_trainer, disc_params)


def _true_agent_reward(env, ep, actions, next_mpd):
    """-mpd(s') - c |a_i|^2 with a = (v / v_max, omega / omega_max): the env reward with the agent's own cost."""
    a = jnp.stack([actions[..., 0] / ep.v_max, actions[..., 1] / ep.omega_max], -1)
    return -next_mpd[..., None] - ep.action_cost * jnp.mean(a**2, axis=-1)


def _rewards_of(env, ep, episodes, airl_trainer, disc_params):
    d = env.obs_size
    u = from_env_action(episodes.actions, ep)
    gamma = airl_trainer.config.hparams.gamma

    @jax.jit
    def learned(obs, u, next_obs):
        g = airl_trainer.reward_g(disc_params, obs.reshape(-1, d), u.reshape(-1, 2))
        f = airl_trainer.disc_apply(disc_params, obs.reshape(-1, d), u.reshape(-1, 2), next_obs.reshape(-1, d), gamma)
        return g.reshape(obs.shape[:-1]), f.reshape(obs.shape[:-1])

    g, f = learned(episodes.obs, u, episodes.next_obs)
    # env reward r = -mpd(s') - c mean_k |a_k|^2, so mpd(s') = -r - c mean_k |a_k|^2 (exact)
    a = jnp.stack([episodes.actions[..., 0] / ep.v_max, episodes.actions[..., 1] / ep.omega_max], -1)
    next_mpd = -episodes.reward[..., 0] - ep.action_cost * jnp.mean(a**2, axis=(-1, -2))
    true = _true_agent_reward(env, ep, episodes.actions, next_mpd)
    return {
        "true": np.asarray(true),
        "g": np.asarray(g),
        "f": np.asarray(f),
        "episodes": episodes,
        "next_mpd": np.asarray(next_mpd),
    }


def agreement(sets: dict, gamma: float) -> dict:
    """Correlations of learned g and f with the true reward, pooled over the policies in `sets` and per policy."""
    out = {}
    groups = dict(sets, pooled=None)
    for name in groups:
        use = list(sets) if name == "pooled" else [name]
        cat = {k: np.concatenate([sets[p][k] for p in use], axis=0) for k in ("true", "g", "f")}
        row = {}
        for k in ("g", "f"):
            row[k] = {
                "agent_step": correlations(cat[k], cat["true"]),
                "swarm_step": correlations(cat[k].mean(-1), cat["true"].mean(-1)),
                "return": correlations(discounted_returns(cat[k], gamma), discounted_returns(cat["true"], gamma)),
            }
        out[name] = row
    return out


def epic(env, ep, coverage, airl_trainer, disc_params_list, key, n_transitions: int, n_samples: int) -> dict:
    """EPIC distances between the true reward and g, f (each seed), g vs f, and an untrained g (baseline)."""
    gamma = float(airl_trainer.config.hparams.gamma)
    e = coverage["episodes"]
    d = env.obs_size
    n = env.n_agents
    pos = e.states[..., :2]  # [E, T, N, 2] before the step
    mpd_now = jax.jit(jax.vmap(jax.vmap(lambda p: mean_pair_distance(p, ep.radius, ep.world_size, env.boundary))))(pos)
    obs = np.asarray(e.obs).reshape(-1, d)
    next_obs = np.asarray(e.next_obs).reshape(-1, d)
    u = np.asarray(from_env_action(e.actions, ep)).reshape(-1, 2)
    m_now = np.repeat(np.asarray(mpd_now).reshape(-1), n)
    m_next = np.repeat(coverage["next_mpd"].reshape(-1), n)
    total = obs.shape[0]
    k_tr, k_s, k_s2, k_a = jax.random.split(key, 4)
    it = np.asarray(jax.random.choice(k_tr, total, (min(n_transitions, total),), replace=False))
    i_s = np.asarray(jax.random.randint(k_s, (n_samples,), 0, total))
    i_s2 = np.asarray(jax.random.randint(k_s2, (n_samples,), 0, total))
    a_s = np.asarray(jax.random.uniform(k_a, (n_samples, 2), minval=-1.0, maxval=1.0))  # uniform over the box
    cost = float(ep.action_cost)

    def true_r(o, m, uu, o2, m2):
        del o, m, o2
        a = jnp.stack([(uu[..., 0] + 1.0) / 2.0, uu[..., 1]], -1)
        return -m2 - cost * jnp.mean(a**2, axis=-1)

    def make_learned(dp, shaping):
        def r(o, m, uu, o2, m2):
            del m, m2
            g = airl_trainer.reward_g(dp, o, uu)
            if shaping:
                g = airl_trainer.disc_apply(dp, o, uu, o2, gamma)
            return g

        return r

    # sample sets for the expectations: S ~ D_S, A ~ D_A, S' ~ D_S independently
    so, sm = jnp.asarray(obs[i_s]), jnp.asarray(m_now[i_s])
    s2o, s2m = jnp.asarray(next_obs[i_s2]), jnp.asarray(m_next[i_s2])
    aa = jnp.asarray(a_s)
    to, tm, tu = jnp.asarray(obs[it]), jnp.asarray(m_now[it]), jnp.asarray(u[it])
    t2o, t2m = jnp.asarray(next_obs[it]), jnp.asarray(m_next[it])

    def canonical(r):
        @jax.jit
        def c():
            base = r(to, tm, tu, t2o, t2m)  # [B]

            def expect_from(xo, xm):  # E_{A, S'}[R(x, A, S')] for each x of the batch -> [B]
                def one(o1, m1):
                    oo = jnp.broadcast_to(o1, (n_samples, d))
                    return jnp.mean(r(oo, jnp.full((n_samples,), m1), aa, s2o, s2m))

                return jax.lax.map(lambda om: one(*om), (xo, xm), batch_size=256)

            from_next = expect_from(t2o, t2m)
            from_now = expect_from(to, tm)
            const = jnp.mean(r(so, sm, aa, s2o, s2m))
            return base + gamma * from_next - from_now - gamma * const

        return np.asarray(c())

    def distance(ca, cb):
        rho = pearson(ca, cb)
        return {"rho": rho, "epic": float(np.sqrt(max(0.0, (1.0 - rho) / 2.0)))}

    c_true = canonical(true_r)
    out = {"true_vs_g": [], "true_vs_f": [], "g_vs_f": []}
    for dp in disc_params_list:
        cg, cf = canonical(make_learned(dp, False)), canonical(make_learned(dp, True))
        out["true_vs_g"].append(distance(c_true, cg))
        out["true_vs_f"].append(distance(c_true, cf))
        out["g_vs_f"].append(distance(cg, cf))
    untrained = airl_trainer.init(jax.random.key(99)).disc_params
    out["true_vs_untrained_g"] = distance(c_true, canonical(make_learned(untrained, False)))
    out["convention"] = (
        "Gleave et al. 2020 EPIC: canonicalised with random-policy transitions (S, S' independent "
        "visited states, A uniform), Pearson distance sqrt((1 - rho) / 2)"
    )
    out["n_transitions"], out["n_samples"] = int(it.size), int(n_samples)
    return out


# --------------------------------------------------------------------------- one scenario
def run_scenario(st: dict, scenario: str, log) -> dict:
    clock = common.Clock()
    n, seeds = st["agents"], st["seeds"]
    cfg = common.airl_config(scenario, n, st["budget"], st["profile"])
    trainer = Trainer(cfg)
    env, ep = trainer.env, trainer.env_params
    k_eval = jax.random.split(jax.random.key(12345), seeds)
    act, source = common.expert_for(scenario, n, st["cache"], st["expert_budget"], env, ep, log)
    refs = {
        "expert": common.summarise(common.score_fn(env, ep, act, k_eval, st["eval_episodes"])),
        "random": common.summarise(common.score_fn(env, ep, random_act(env, ep), k_eval, st["eval_episodes"])),
    }
    lo, hi = refs["random"]["mean"], refs["expert"]["mean"]
    demos = common.demos_for(env, ep, act, st["demos"], expert_score=hi, source=source)
    models, tm = common.airl_models(
        trainer, demos, [st["demos"]], seeds, st["cache"], log=log, desc=f"{scenario} N={n} ps-airl"
    )
    models = models[st["demos"]]
    airl_scores = common.summarise(common.score_runners(trainer, models, k_eval, st["eval_episodes"]))
    result = {
        "scenario": scenario,
        "agents": n,
        "demos": st["demos"],
        "seeds": seeds,
        "expert_source": source,
        "airl_iterations": cfg.n_iterations,
        "airl_budget": cfg.n_iterations * cfg.agent_steps_per_iteration,
        "references": refs,
        "ps_airl": dict(airl_scores, normalised=common.normalised(airl_scores["mean"], lo, hi)),
        "airl_timings": tm,
    }
    log(f"[{scenario}] expert {hi:.2f}, random {lo:.2f}, PS-AIRL {airl_scores['mean']:.2f}")

    # (a) re-train PS-PPO on the frozen g and f
    pcfg = common.retrain_config(scenario, n, st["retrain_budget"])
    rtrainer = common.learned_reward_trainer(pcfg, trainer)
    obs, actions, _ = demos.flat()
    u = jnp.clip(from_env_action(jnp.asarray(actions), ep), -1.0, 1.0)
    g_std = jax.jit(jax.vmap(lambda dp: jnp.std(trainer.reward_g(dp, jnp.asarray(obs), u))))(models.disc_params)
    kinds = [("g", 0.0), ("f", 1.0)]
    runs = [(kind, s) for kind, _ in kinds for s in range(seeds)]
    rp = common.stack_trees(
        [
            common.reward_params(common.index_tree(models.disc_params, s), 1.0 / (float(g_std[s]) + 1e-8), w)
            for _, w in kinds
            for s in range(seeds)
        ]
    )
    keys = jnp.stack([jax.random.fold_in(jax.random.key(s), 3) for _, s in runs])
    runners, _, rtm = common.train_many(
        rtrainer, keys, None, None, log=log, desc=f"{scenario} N={n} re-train", disc_params=rp
    )
    scores = common.score_runners(
        rtrainer, runners, jnp.concatenate([k_eval] * len(kinds)), st["eval_episodes"], env=rtrainer.env
    )
    retrain = {
        "budget": pcfg.n_iterations * pcfg.agent_steps_per_iteration,
        "iterations": pcfg.n_iterations,
        "timings": rtm,
        "reward_scale_1_over_std_g": [float(1.0 / (x + 1e-8)) for x in np.asarray(g_std)],
    }
    for i, (kind, _) in enumerate(kinds):
        s = common.summarise(scores[i * seeds : (i + 1) * seeds])
        retrain[kind] = dict(s, normalised=common.normalised(s["mean"], lo, hi))
        log(f"[{scenario}] PS-PPO on learned {kind}: {s['mean']:.2f} (normalised {retrain[kind]['normalised']:.2f})")
    result["retrain"] = retrain

    # (b) rendezvous: correlations and EPIC on held-out rollouts
    if scenario == "rendezvous":
        rand = random_act(env, ep)
        policies = {"expert": act, "random": rand, "mixed": mixed_act(act, rand)}
        per_seed = []
        epic_dp = []
        for s in range(seeds):
            dp = common.index_tree(models.disc_params, s)
            epic_dp.append(dp)
            sets = {
                name: rollout_rewards(
                    env, ep, a, jax.random.fold_in(jax.random.key(777), i), st["rollouts"], trainer, dp
                )
                for i, (name, a) in enumerate(policies.items())
            }
            per_seed.append(agreement(sets, float(cfg.hparams.gamma)))
        coverage = rollout_rewards(env, ep, rand, jax.random.key(4242), st["rollouts"], trainer, epic_dp[0])
        result["correlations"] = per_seed
        result["epic"] = epic(
            env, ep, coverage, trainer, epic_dp, jax.random.key(5), st["epic_transitions"], st["epic_samples"]
        )
    result["timings"] = clock.as_dict()
    log(f"[{scenario}] done in {clock.wall():.0f} s wall, {clock.cpu():.0f} s CPU")
    return result


def markdown(results: list[dict]) -> str:
    pm = common.fmt_pm
    lines = [
        "# Reward recovery",
        "",
        "## (a) PS-PPO re-trained from scratch on the frozen learned reward",
        "",
        "| scenario | N | M | expert | random | PS-AIRL policy | PPO on g | PPO on f | normalised: PS-AIRL / g / f |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        rf, rt = r["references"], r["retrain"]
        lines.append(
            f"| {r['scenario']} | {r['agents']} | {r['demos']} | {pm(rf['expert']['mean'], rf['expert']['std'])} | "
            f"{pm(rf['random']['mean'], rf['random']['std'])} | {pm(r['ps_airl']['mean'], r['ps_airl']['std'])} | "
            f"{pm(rt['g']['mean'], rt['g']['std'])} | {pm(rt['f']['mean'], rt['f']['std'])} | "
            f"{r['ps_airl']['normalised']:.2f} / {rt['g']['normalised']:.2f} / {rt['f']['normalised']:.2f} |"
        )
    lines += [
        "",
        "Budgets (agent-steps per training): "
        + "; ".join(
            f"{r['scenario']}: PS-AIRL {r['airl_budget']:,}, re-training {r['retrain']['budget']:,}" for r in results
        ),
        f"Seeds: {results[0]['seeds'] if results else 0} (mean ± std over seed means).",
        "",
    ]
    for r in results:
        if "correlations" not in r:
            continue
        lines += [
            f"## (b) {r['scenario']}: learned vs true reward on held-out rollouts (mean over seeds)",
            "",
            "| rollouts | reward | Pearson agent-step | Spearman agent-step | Pearson swarm-step | "
            "Pearson return | Spearman return |",
            "|---|---|---|---|---|---|---|",
        ]
        for group in ("expert", "random", "mixed", "pooled"):
            for k in ("g", "f"):
                rows = [c[group][k] for c in r["correlations"]]

                def v(a, b, rows=rows):
                    return np.mean([x[a][b] for x in rows])

                lines.append(
                    f"| {group} | {k} | {v('agent_step', 'pearson'):.3f} | {v('agent_step', 'spearman'):.3f} "
                    f"| {v('swarm_step', 'pearson'):.3f} | {v('return', 'pearson'):.3f} | "
                    f"{v('return', 'spearman'):.3f} |"
                )
        e = r["epic"]

        def mean(k, e=e):
            return np.mean([x["epic"] for x in e[k]])

        lines += [
            "",
            f"EPIC distance (0 = equivalent, 1 = opposite; {e['convention']}; {e['n_transitions']} "
            f"transitions, {e['n_samples']} samples per expectation): true vs g {mean('true_vs_g'):.3f}, "
            f"true vs f {mean('true_vs_f'):.3f}, g vs f {mean('g_vs_f'):.3f}; baseline true vs an untrained g "
            f"{e['true_vs_untrained_g']['epic']:.3f}.",
            "",
        ]
    return "\n".join(lines)


def main(argv=None) -> int:
    try:
        st = parse(argv)
        os.makedirs(st["out"], exist_ok=True)
        os.makedirs(st["cache"], exist_ok=True)
    except (ValueError, OSError) as e:
        print(f"reward_recovery: {e}", file=sys.stderr)
        return 2
    log = common.log_to_stderr
    clock = common.Clock()
    path = os.path.join(st["out"], "reward_recovery.json")
    done = {(r["scenario"], r["agents"], r["demos"], r["seeds"]): r for r in common.read_json(path, [])}
    results = []
    for scenario in st["scenarios"]:
        key = (scenario, st["agents"], st["demos"], st["seeds"])
        r = done.get(key)
        if r is None or r.get("quick") != st["quick"]:
            r = dict(run_scenario(st, scenario, log), quick=st["quick"])
            done[key] = r
            common.atomic_json(path, list(done.values()))
        results.append(r)
    common.atomic_text(os.path.join(st["out"], "reward_recovery.md"), markdown(results))
    log(f"[reward_recovery] done in {clock.wall():.0f} s wall, {clock.cpu():.0f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
