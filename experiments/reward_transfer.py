"""What IRL gives that BC cannot: a reward learned at N = 10 that trains good policies at other N.

    python experiments/reward_transfer.py --out DIR [--quick] [--scenario vicsek|rendezvous]
        [--train-agents 10] [--demos 100] [--seeds 5] [--eval-agents 20,50,100] [--densities 1,2]
        [--reward g|f] [--budget STEPS] [--retrain-budget STEPS] [--eval-episodes 10] [--first-seed 0]

Vicsek (default) or rendezvous. At N0 = --train-agents, PS-AIRL (the shipped defaults) and BC learn
from M = --demos expert episodes (Vicsek: the rule expert's; rendezvous: the PS-PPO expert's, trained
once at N0 and cached), one model per seed (seeds --first-seed, ..., + --seeds - 1: held-back seeds
are a --first-seed past the screened ones). Then, for every N in --eval-agents and every density factor
k in --densities (the world's side grown as sqrt(N / (k N0)), so k = 1 is the training density
and k = 2 twice it, where the demonstrations never went), four policies are scored:

- the reference and uniform random actions at that N (normalised: random 0, reference 1): Vicsek's
  rule expert; for rendezvous the scripted centroid controller (no expert is trained at that N);
- the N0 PS-AIRL and BC policies, simply transferred (K = 10 neighbours, so the networks fit);
- a fresh PS-PPO policy trained at that N on the frozen learned reward (g, or f with --reward f),
  scaled by 1 / std of g over the demonstrations; PPO settings: `common.retrain_config`.

Each (N, k) is one row, written to DIR/rows/N{N}_k{k}.json as soon as it is done, so two
invocations with disjoint --eval-agents / --densities can share DIR and run side by side (one
per core) once the N0 models are in the cache. Every invocation renders DIR/reward_transfer.md
from all rows present. Scores are the episode sums of the order parameter (eq. 13) or the
rendezvous returns (eq. 11); mean ± std over the seeds' means.
"""

from __future__ import annotations

import glob
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from psairl_jax.config import envs_for  # noqa: E402
from psairl_jax.evaluate import expert_act, random_act  # noqa: E402
from psairl_jax.train import Trainer  # noqa: E402

QUICK = {
    "train_agents": 4,
    "eval_agents": [6],
    "densities": [1],
    "demos": 2,
    "seeds": 1,
    "budget": 4_000,
    "retrain_budget": 4_000,
    "eval_episodes": 2,
    "bc_steps": 50,
}
DEFAULTS = {
    "train_agents": 10,
    "eval_agents": [20, 50, 100],
    "densities": [1, 2],
    "demos": 100,
    "seeds": 5,
    "budget": None,
    "retrain_budget": None,
    "eval_episodes": 10,
    "bc_steps": common.BC_STEPS,
}


UsageError, _Parser = common.UsageError, common.Parser


def build_parser():
    p = _Parser(prog="python experiments/reward_transfer.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true", help="a tiny run (for tests)")
    p.add_argument("--eval-agents", default=None, help="comma-separated N to transfer to (default 20,50,100)")
    p.add_argument("--densities", default=None, help="comma-separated density factors k (default 1,2)")
    p.add_argument("--reward", default="g", choices=("g", "f"), help="which learned reward PS-PPO trains on")
    p.add_argument("--scenario", default="vicsek", choices=("vicsek", "rendezvous"))
    p.add_argument("--first-seed", type=int, default=0, help="the first seed (held-back seeds: past the screened)")
    p.add_argument("--expert-budget", type=int, default=None, help="rendezvous: the N0 expert's agent-steps")
    for k, h in (
        ("train-agents", "N0 of the demonstrations"),
        ("demos", "M demonstrations at N0"),
        ("seeds", "seeds (one PS-AIRL, BC and re-training each)"),
        ("budget", "PS-AIRL agent-steps (default: the shipped 1.6M)"),
        ("retrain-budget", "PS-PPO agent-steps on the learned reward (default 3.2M)"),
        ("eval-episodes", "episodes per seed"),
        ("bc-steps", "BC Adam steps"),
    ):
        p.add_argument(f"--{k}", type=int, default=None, help=h)
    p.add_argument("--cache", default=None, help="PS-AIRL models (default DIR/cache)")
    return p


def parse(argv) -> dict:
    a = build_parser().parse_args(argv)
    base = QUICK if a.quick else DEFAULTS
    st = {}
    for k in DEFAULTS:
        v = getattr(a, k, None)
        if k in ("eval_agents", "densities"):
            st[k] = common.parse_int_list(k.replace("_", "-"), v) if v is not None else base[k]
        else:
            st[k] = v if v is not None else base[k]
            if st[k] is not None and st[k] < 1:
                raise UsageError(f"--{k.replace('_', '-')} must be at least 1, got {st[k]}")
    if a.first_seed < 0:
        raise UsageError(f"--first-seed must be at least 0, got {a.first_seed}")
    st.update(out=a.out, cache=a.cache or os.path.join(a.out, "cache"), reward=a.reward, quick=a.quick)
    st.update(scenario=a.scenario, first_seed=a.first_seed, expert_budget=a.expert_budget)
    if a.quick and st["expert_budget"] is None:
        st["expert_budget"] = 4_000
    return st


def seed_range(st: dict) -> list[int]:
    return list(range(st["first_seed"], st["first_seed"] + st["seeds"]))


def world_side(world0: float, n: int, n0: int, k: int) -> float:
    """Side of the square world holding n agents at k times the density of n0 agents on world0 x world0."""
    return world0 * math.sqrt(n / (k * n0))


def summary(scores, lo: float, hi: float) -> dict:
    s = common.summarise(scores)
    return dict(s, normalised=common.normalised(s["mean"], lo, hi))


def train_at_n0(st: dict, log):
    """(PS-AIRL trainer, its models [seeds], BC params [seeds], reward scales [seeds]) at N0."""
    n0, seeds, sc = st["train_agents"], st["seeds"], st["scenario"]
    cfg = common.airl_config(sc, n0, st["budget"], "pipeline")
    trainer = Trainer(cfg)
    env, ep = trainer.env, trainer.env_params
    act, source = common.expert_for(sc, n0, st["cache"], st["expert_budget"], env, ep, log)
    demos = common.demos_for(env, ep, act, st["demos"], source=source)
    models, _ = common.airl_models(
        trainer, demos, [st["demos"]], seeds, st["cache"], log=log, desc=f"{sc} N={n0} ps-airl", first=st["first_seed"]
    )
    models = models[st["demos"]]
    rows = common.rows_of(st["demos"], demos.n_steps, n0)
    bc_keys = jnp.stack([jax.random.fold_in(jax.random.key(s), 2) for s in seed_range(st)])
    bc_params, _ = common.bc_many(
        bc_keys,
        demos,
        ep,
        np.full(seeds, rows),
        cfg.ppo.hidden,
        steps=st["bc_steps"],
        likelihood=cfg.action_likelihood,
        log=log,
        desc=f"{sc} N={n0} bc",
    )
    obs, _, _ = demos.flat()
    u = common.prefix_expert(demos, ep).actions
    g_std = jax.jit(jax.vmap(lambda dp: jnp.std(trainer.reward_g(dp, jnp.asarray(obs), u))))(models.disc_params)
    return trainer, models, bc_params, np.asarray(g_std)


def run_row(st: dict, n: int, k: int, trainer: Trainer, models, bc_params, g_std, log) -> dict:
    """Scores of expert, random, transferred PS-AIRL / BC and PS-PPO on the learned reward at (n, k)."""
    clock = common.Clock()
    seeds, n0 = st["seeds"], st["train_agents"]
    world = world_side(float(trainer.env_params.world_size), n, n0, k)
    cfg = common.airl_config(st["scenario"], n0, st["budget"], "pipeline")
    at_n = Trainer(
        common.dataclasses.replace(cfg, n_agents=n, n_envs=envs_for(n), env_overrides=(("world_size", world),))
    )
    env, ep = at_n.env, at_n.env_params
    k_eval = jax.random.split(jax.random.key(12345), seeds)  # per seed's place: the references are the same
    score = lambda act: common.score_fn(env, ep, act, k_eval, st["eval_episodes"])  # noqa: E731
    expert, rand = common.summarise(score(expert_act(env, ep))), common.summarise(score(random_act(env, ep)))
    lo, hi = rand["mean"], expert["mean"]
    airl = summary(common.score_runners(at_n, models, k_eval, st["eval_episodes"]), lo, hi)
    bc_trainer = Trainer(at_n.config.with_fields(normalize_obs=False))
    bc = summary(
        common.score_many(
            env, ep, lambda p: bc_trainer.act_fn({"policy": p}, None), bc_params, k_eval, st["eval_episodes"]
        ),
        lo,
        hi,
    )

    pcfg = common.retrain_config(st["scenario"], n, st["retrain_budget"], world)
    rtrainer = common.learned_reward_trainer(pcfg, trainer)
    shaping = 1.0 if st["reward"] == "f" else 0.0
    rp = common.stack_trees(
        [
            common.reward_params(common.index_tree(models.disc_params, s), 1.0 / (g_std[s] + 1e-8), shaping)
            for s in range(seeds)
        ]
    )
    keys = jnp.stack([jax.random.fold_in(jax.random.key(s), 3) for s in seed_range(st)])
    runners, _, tm = common.train_many(
        rtrainer, keys, None, None, log=log, desc=f"N={n} k={k} re-train", disc_params=rp
    )
    retrained = summary(common.score_runners(rtrainer, runners, k_eval, st["eval_episodes"], env=rtrainer.env), lo, hi)
    true = None
    if st["scenario"] == "rendezvous":  # the expert at N: PS-PPO on the true reward, same settings, keys, budget
        over = {**dict(pcfg.env_overrides), "reward_split": "agent"}  # the expert's per-agent credit
        ttrainer = Trainer(common.dataclasses.replace(pcfg, env_overrides=tuple(sorted(over.items()))))
        truns, _, _ = common.train_many(ttrainer, keys, None, None, log=log, desc=f"N={n} k={k} true reward")
        # scored on the team reward, as every other policy of the row
        true = summary(
            common.score_runners(
                ttrainer, truns, k_eval, st["eval_episodes"], env=rtrainer.env, env_params=rtrainer.env_params
            ),
            lo,
            hi,
        )
    row = {
        "scenario": st["scenario"],
        "seeds": seed_range(st),
        "reference": "expert" if st["scenario"] == "vicsek" else "scripted",
        "agents": n,
        "density_factor": k,
        "world_size": world,
        "expert": expert,
        "random": rand,
        "ps_airl_transferred": airl,
        "bc_transferred": bc,
        f"ppo_on_learned_{st['reward']}": retrained,
        "retrain_budget": pcfg.n_iterations * pcfg.agent_steps_per_iteration,
        "retrain_timings": tm,
    }
    if true is not None:
        # of the expert at N: random 0, PS-PPO on the true reward 1 (the mean, and each seed's against the mean)
        row["ppo_on_true_reward"] = true
        row["of_true_reward_expert"] = {
            "mean": common.normalised(retrained["mean"], lo, true["mean"]),
            "seeds": [common.normalised(x, lo, true["mean"]) for x in retrained["seed_means"]],
        }
    row["timings"] = clock.as_dict()
    log(
        f"[reward_transfer] N={n} k={k}: PS-AIRL {airl['normalised']:.2f}, BC {bc['normalised']:.2f}, "
        f"PPO on learned {st['reward']} {retrained['normalised']:.2f}"
    )
    return row


def markdown(meta: dict, rows: list[dict]) -> str:
    pm = lambda s: f"{s['normalised']:.2f} ({common.fmt_pm(s['mean'], s['std'])})"  # noqa: E731
    sc = meta.get("scenario", "vicsek")
    first = meta.get("first_seed", 0)
    seeds = f"{first}-{first + meta['seeds'] - 1}"
    if sc == "vicsek":
        source, ref, short, score = (
            "rule-expert",
            "the rule expert",
            "expert",
            "sum of the order parameter over 300 steps",
        )
    else:
        source, ref, short, score = (
            "PS-PPO-expert",
            "the scripted centroid controller",
            "scripted",
            "episode return, eq. 11",
        )
    lines = [
        f"# Transfer through the learned reward ({sc.capitalize()})",
        "",
        f"Learned at N = {meta['train_agents']} from {meta['demos']} {source} episodes; seeds {seeds}. "
        f"Normalised: random 0, {ref} at the same N and density; raw scores ({score}, mean ± std over "
        "seed means) in brackets.",
        "",
        f"| N | density × | {short} | random | PS-AIRL transferred | BC transferred | PS-PPO on the learned reward |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["density_factor"], r["agents"])):
        learned = next(v for k, v in r.items() if k.startswith("ppo_on_learned_"))
        ex, ra = r["expert"], r["random"]
        lines.append(
            f"| {r['agents']} | {r['density_factor']} | {common.fmt_pm(ex['mean'], ex['std'])} | "
            f"{common.fmt_pm(ra['mean'], ra['std'])} | {pm(r['ps_airl_transferred'])} | "
            f"{pm(r['bc_transferred'])} | {pm(learned)} |"
        )
    kinds = sorted({k for r in rows for k in r if k.startswith("ppo_on_learned_")})
    true_rows = [r for r in rows if "ppo_on_true_reward" in r]
    if true_rows:
        lines += [
            "",
            "Against the expert at each N, PS-PPO on the true reward (same settings, keys and budget; random 0, "
            "its mean 1):",
            "",
            "| N | PS-PPO on the true reward | PS-PPO on the learned reward, of it | per seed |",
            "|---|---|---|---|",
        ]
        for r in sorted(true_rows, key=lambda r: r["agents"]):
            t, o = r["ppo_on_true_reward"], r["of_true_reward_expert"]
            lines.append(
                f"| {r['agents']} | {pm(t)} | {o['mean']:.2f} | {' / '.join(f'{x:.2f}' for x in o['seeds'])} |"
            )
    lines += [
        "",
        f"Learned reward used: {', '.join(k.rsplit('_', 1)[1] for k in kinds)}; re-training budget "
        f"{rows[0]['retrain_budget']:,} agent-steps."
        if rows
        else "",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    try:
        st = parse(argv)
        os.makedirs(os.path.join(st["out"], "rows"), exist_ok=True)
        os.makedirs(st["cache"], exist_ok=True)
    except (ValueError, OSError) as e:
        print(f"reward_transfer: {e}", file=sys.stderr)
        return 2
    log = common.log_to_stderr
    clock = common.Clock()
    trainer, models, bc_params, g_std = train_at_n0(st, log)
    for k in st["densities"]:
        for n in st["eval_agents"]:
            row = run_row(st, n, k, trainer, models, bc_params, g_std, log)
            common.atomic_json(os.path.join(st["out"], "rows", f"N{n}_k{k}.json"), row)
    rows = [common.read_json(p, None) for p in sorted(glob.glob(os.path.join(st["out"], "rows", "*.json")))]
    meta = {k: st[k] for k in ("scenario", "train_agents", "demos", "seeds", "first_seed")}
    common.atomic_json(os.path.join(st["out"], "reward_transfer.json"), {"settings": meta, "rows": rows})
    common.atomic_text(os.path.join(st["out"], "reward_transfer.md"), markdown(meta, rows))
    log(f"[reward_transfer] done in {clock.wall():.0f} s wall; {json.dumps(clock.as_dict())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
