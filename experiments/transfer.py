"""Transfer across swarm sizes: policies and rewards learned at N = 10, evaluated at other N.

    python experiments/transfer.py --out DIR [--quick] [--scenarios rendezvous,vicsek]
        [--train-agents 10] [--eval-agents 5,20,50,100] [--demos 150] [--seeds 2] [--budget STEPS]
        [--keep-density]

K (neighbours observed) stays 10, so the observation size, and hence the networks, do not
change with N. By default the world is the training world (density grows with N); with
--keep-density its side scales as sqrt(N / N_train) so the number of agents per unit area
stays that of training.

Policies: the PS-AIRL policies (one per seed) are scored at every N against references at that
N: random actions and the expert - for Vicsek the rule expert, for rendezvous the scripted
centroid controller (no PS-PPO expert is trained at the new N; the N = 10 PS-PPO expert is
also transferred and reported as a row of its own). Normalised: random 0, reference expert 1.

Rewards: rendezvous, Pearson / Spearman correlations of the learned g and f with the true
per-agent reward on held-out rollouts (scripted, random and mixed) at every N; Vicsek, the
greedy-turn error: the turn omega that maximises the learned g (v = v_max, a 61-point grid)
against the noise-free Vicsek rule's turn, mean absolute angle (radians) over expert rollouts
(pi / 2 for a turn chosen at random).

Writes DIR/transfer.json and DIR/transfer.md.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import reward_recovery as rr  # noqa: E402

from psairl_jax.envs.swarm import wrap_angle  # noqa: E402
from psairl_jax.evaluate import expert_act, random_act  # noqa: E402
from psairl_jax.rollout import run_episodes  # noqa: E402
from psairl_jax.train import Trainer  # noqa: E402

QUICK = {
    "train_agents": 5,
    "eval_agents": [8],
    "demos": 3,
    "seeds": 1,
    "budget": 8_000,
    "expert_budget": 8_000,
    "eval_episodes": 2,
    "rollouts": 1,
}
DEFAULTS = {
    "train_agents": 10,
    "eval_agents": [5, 20, 50, 100],
    "demos": 150,
    "seeds": 2,
    "budget": None,
    "expert_budget": None,
    "eval_episodes": 10,
    "rollouts": 4,
}


UsageError, _Parser = common.UsageError, common.Parser


def build_parser():
    p = _Parser(prog="python experiments/transfer.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true", help="a tiny run (for tests)")
    p.add_argument("--scenarios", default="rendezvous,vicsek")
    p.add_argument("--train-agents", type=int, default=None)
    p.add_argument("--eval-agents", default=None, help="comma-separated N to evaluate at")
    for k in ("demos", "seeds", "budget", "expert-budget", "eval-episodes", "rollouts"):
        p.add_argument(f"--{k}", type=int, default=None)
    p.add_argument("--keep-density", action="store_true", help="scale the world side with sqrt(N)")
    p.add_argument("--profile", default="grid", choices=common.PROFILES, help="PS-AIRL settings (common.airl_config)")
    p.add_argument("--cache", default=None, help="experts and PS-AIRL models (default DIR/cache)")
    return p


def parse(argv):
    a = build_parser().parse_args(argv)
    base = QUICK if a.quick else DEFAULTS
    st = {k: getattr(a, k) if getattr(a, k, None) is not None else base[k] for k in DEFAULTS if k != "eval_agents"}
    st["eval_agents"] = common.parse_int_list("eval-agents", a.eval_agents, 2) if a.eval_agents else base["eval_agents"]
    for k, v in st.items():
        if isinstance(v, int) and v < 1:
            raise UsageError(f"--{k.replace('_', '-')} must be at least 1, got {v}")
    if st["train_agents"] < 2:
        raise UsageError("--train-agents must be at least 2")
    st["scenarios"] = [s.strip() for s in a.scenarios.split(",") if s.strip()]
    if not st["scenarios"] or any(s not in ("rendezvous", "vicsek") for s in st["scenarios"]):
        raise UsageError(f"--scenarios must name rendezvous and/or vicsek, got {a.scenarios!r}")
    st.update(
        out=a.out,
        cache=a.cache or os.path.join(a.out, "cache"),
        keep_density=a.keep_density,
        quick=a.quick,
        profile=a.profile,
    )
    return st


def greedy_turn_error(env, ep, airl_trainer, disc_params, key, n_episodes: int, n_grid: int = 61) -> float:
    """Mean |argmax_omega g(o, (v_max, omega)) - noise-free Vicsek turn| over expert rollouts (radians)."""
    noiseless = ep.replace(noise=0.0)
    episodes = jax.jit(lambda k: run_episodes(env, ep, expert_act(env, ep), k, n_episodes))(key)
    d = env.obs_size
    w_grid = jnp.linspace(-1.0, 1.0, n_grid)  # normalised omega
    states = episodes.states  # [E, T, N, 4] before the step

    @jax.jit
    def err(obs, st):
        from psairl_jax.envs.swarm import EnvState

        s = EnvState(st[:, :2], st[:, 2], st[:, 3], jnp.zeros_like(st[:, 3]), jnp.zeros((), jnp.int32))
        target = env.expert_action(key, s, noiseless)[:, 1] / ep.omega_max  # normalised rule turn [N]
        u = jnp.stack([jnp.ones_like(w_grid), w_grid], -1)  # [G, 2], v = v_max
        vals = jax.vmap(lambda o: airl_trainer.reward_g(disc_params, jnp.broadcast_to(o, (n_grid, d)), u))(obs)
        best = w_grid[jnp.argmax(vals, axis=-1)]
        return jnp.abs(wrap_angle((best - target) * ep.omega_max))

    flat_obs = episodes.obs.reshape(-1, env.n_agents, d)
    flat_st = states.reshape(-1, env.n_agents, 4)
    errs = jax.lax.map(lambda x: err(*x), (flat_obs, flat_st), batch_size=64)
    return float(jnp.mean(errs))


def run_scenario(st: dict, scenario: str, log) -> dict:
    clock = common.Clock()
    n0, seeds = st["train_agents"], st["seeds"]
    cfg = common.airl_config(scenario, n0, st["budget"], st["profile"])
    trainer = Trainer(cfg)
    env0, ep0 = trainer.env, trainer.env_params
    act0, source = common.expert_for(scenario, n0, st["cache"], st["expert_budget"], env0, ep0, log)
    k_eval = jax.random.split(jax.random.key(12345), seeds)
    demos = common.demos_for(env0, ep0, act0, st["demos"], source=source)
    models, _ = common.airl_models(
        trainer, demos, [st["demos"]], seeds, st["cache"], log=log, desc=f"{scenario} N={n0} ps-airl"
    )
    models = models[st["demos"]]
    rows = []
    world0 = float(ep0.world_size)
    for n in sorted(set(st["eval_agents"]) | {n0}):
        world = world0 * math.sqrt(n / n0) if st["keep_density"] else world0
        c = dataclasses.replace(cfg, n_agents=n, env_overrides=(("world_size", world),))
        tr = Trainer(c)
        env, ep = tr.env, tr.env_params
        ref_name = "rule expert" if scenario == "vicsek" else "scripted centroid controller"
        refs = {
            name: common.summarise(common.score_fn(env, ep, a, k_eval, st["eval_episodes"]))
            for name, a in (("expert", expert_act(env, ep)), ("random", random_act(env, ep)))
        }
        lo, hi = refs["random"]["mean"], refs["expert"]["mean"]
        scores = common.summarise(common.score_runners(tr, models, k_eval, st["eval_episodes"]))
        row = {
            "agents": n,
            "world_size": world,
            "reference_expert": ref_name,
            "references": refs,
            "ps_airl": dict(scores, normalised=common.normalised(scores["mean"], lo, hi)),
        }
        if scenario == "rendezvous":
            # the PS-PPO expert trained at n0, acting in the N-agent swarm (its act_fn is N-agnostic)
            s = common.summarise(common.score_fn(env, ep, act0, k_eval, st["eval_episodes"]))
            row["ppo_expert_from_train_n"] = dict(s, normalised=common.normalised(s["mean"], lo, hi))
            rand = random_act(env, ep)
            scripted = expert_act(env, ep)
            pols = {"scripted": scripted, "random": rand, "mixed": rr.mixed_act(scripted, rand)}
            corr = []
            for sd in range(seeds):
                dp = common.index_tree(models.disc_params, sd)
                sets = {
                    name: rr.rollout_rewards(
                        env, ep, a, jax.random.fold_in(jax.random.key(777), i), st["rollouts"], trainer, dp
                    )
                    for i, (name, a) in enumerate(pols.items())
                }
                corr.append(rr.agreement(sets, float(cfg.hparams.gamma))["pooled"])
            row["reward_correlation_pooled"] = {
                k: {
                    lvl: {m: float(np.mean([c[k][lvl][m] for c in corr])) for m in ("pearson", "spearman")}
                    for lvl in ("agent_step", "swarm_step", "return")
                }
                for k in ("g", "f")
            }
        else:
            errs = [
                greedy_turn_error(
                    env, ep, trainer, common.index_tree(models.disc_params, sd), jax.random.key(31), st["rollouts"]
                )
                for sd in range(seeds)
            ]
            row["greedy_turn_error_rad"] = float(np.mean(errs))
        rows.append(row)
        log(
            f"[{scenario}] N={n}: expert {hi:.2f}, random {lo:.2f}, PS-AIRL {scores['mean']:.2f} "
            f"(normalised {row['ps_airl']['normalised']:.2f})"
        )
    return {
        "scenario": scenario,
        "train_agents": n0,
        "demos": st["demos"],
        "seeds": seeds,
        "airl_budget": cfg.n_iterations * cfg.agent_steps_per_iteration,
        "keep_density": st["keep_density"],
        "rows": rows,
        "timings": clock.as_dict(),
    }


def markdown(results) -> str:
    pm = common.fmt_pm
    lines = [
        "# Transfer across swarm sizes (trained at N = {})".format(results[0]["train_agents"] if results else "?"),
        "",
    ]
    for r in results:
        world = "world side scaled with sqrt(N)" if r["keep_density"] else "training world (density grows with N)"
        lines += [f"## {r['scenario']} ({world}; {r['seeds']} seeds, PS-AIRL budget {r['airl_budget']:,})", ""]
        extra = "PS-PPO expert (N=10) | " if r["scenario"] == "rendezvous" else ""
        reward = "corr(g, true) agent-step P / S" if r["scenario"] == "rendezvous" else "greedy-turn error (rad)"
        lines += [
            f"| N | reference expert | random | PS-AIRL | {extra}normalised PS-AIRL | {reward} |",
            "|---|---|---|---|---|---|" + ("---|" if extra else ""),
        ]
        for row in r["rows"]:
            rf = row["references"]
            shown = (rf["expert"], rf["random"], row["ps_airl"])
            cells = [str(row["agents"])] + [pm(x["mean"], x["std"]) for x in shown]
            if extra:
                e = row["ppo_expert_from_train_n"]
                cells.append(f"{pm(e['mean'], e['std'])} ({e['normalised']:.2f})")
            cells.append(f"{row['ps_airl']['normalised']:.2f}")
            if r["scenario"] == "rendezvous":
                c = row["reward_correlation_pooled"]["g"]["agent_step"]
                cells.append(f"{c['pearson']:.3f} / {c['spearman']:.3f}")
            else:
                cells.append(f"{row['greedy_turn_error_rad']:.3f}")
            lines.append("| " + " | ".join(cells) + " |")
        ref = r["rows"][0]["reference_expert"]
        lines += ["", f"Reference expert: the {ref}. Normalised: random 0, reference expert 1.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    try:
        st = parse(argv)
        os.makedirs(st["out"], exist_ok=True)
        os.makedirs(st["cache"], exist_ok=True)
    except (ValueError, OSError) as e:
        print(f"transfer: {e}", file=sys.stderr)
        return 2
    log = common.log_to_stderr
    clock = common.Clock()
    results = [run_scenario(st, s, log) for s in st["scenarios"]]
    common.atomic_json(os.path.join(st["out"], "transfer.json"), results)
    common.atomic_text(os.path.join(st["out"], "transfer.md"), markdown(results))
    log(f"[transfer] done in {clock.wall():.0f} s wall, {clock.cpu():.0f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
