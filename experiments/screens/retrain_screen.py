"""Screen the settings of re-training PS-PPO on a learned Vicsek reward (the reward-recovery check).

    python experiments/screens/retrain_screen.py --out FILE.jsonl [--seeds 3] [--budget STEPS]
        [--retrain-budget STEPS] [--airl-set JSON] [--retrain-set JSON] [--rewards true,g,f]

Vicsek, N = 10, 100 rule-expert demonstrations. PS-AIRL (the shipped defaults, plus --airl-set
overrides such as '{"g_state_only": true}') trains one model per seed; then, for each reward in
--rewards, a fresh PS-PPO policy per seed is trained from scratch (common.retrain_config, plus
--retrain-set overrides such as '{"lr": 1e-3, "anneal_lr": true}') on: `true`, the environment's
order parameter; `g`, the frozen learned g(o, a); `f`, g + gamma h(o') - h(o); the learned reward is
scaled by 1 / std of g over the demonstrations. Every policy is scored over 10 episodes per seed,
normalised (random 0, rule expert 1). Appends one JSON line per invocation to --out:
{"airl_set", "retrain_set", "budget", "retrain_budget", "seeds", "ps_airl": [per seed], REWARD: [per seed]}.
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # experiments/

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from psairl_jax.config import apply_overrides  # noqa: E402
from psairl_jax.evaluate import expert_act, random_act  # noqa: E402
from psairl_jax.io import dumps  # noqa: E402
from psairl_jax.train import Trainer  # noqa: E402

REWARDS = ("true", "g", "f")


def build_parser():
    p = common.Parser(prog="python experiments/screens/retrain_screen.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="JSON-lines file to append the result to")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--budget", type=int, default=None, help="PS-AIRL agent-steps (default: the shipped 1.6M)")
    p.add_argument("--retrain-budget", type=int, default=None, help="PS-PPO agent-steps (default: retrain_config's)")
    p.add_argument("--airl-set", default="{}", help="JSON object of PS-AIRL TrainConfig/HParams overrides")
    p.add_argument("--retrain-set", default="{}", help="JSON object of PS-PPO TrainConfig/HParams overrides")
    p.add_argument("--rewards", default="true,g,f")
    p.add_argument("--cache", default=None, help="PS-AIRL model cache (default: beside --out)")
    return p


def parse(argv) -> dict:
    a = build_parser().parse_args(argv)
    st = vars(a)
    for k in ("seeds", "demos", "budget", "retrain_budget"):
        if st[k] is not None and st[k] < 1:
            raise common.UsageError(f"--{k.replace('_', '-')} must be at least 1, got {st[k]}")
    for k in ("airl_set", "retrain_set"):
        try:
            st[k] = json.loads(st[k])
        except json.JSONDecodeError:
            raise common.UsageError(f"--{k.replace('_', '-')} is not JSON: {st[k]!r}") from None
        if not isinstance(st[k], dict):
            raise common.UsageError(f"--{k.replace('_', '-')} must be a JSON object, got {st[k]!r}")
    st["rewards"] = [r.strip() for r in a.rewards.split(",") if r.strip()]
    if not st["rewards"] or any(r not in REWARDS for r in st["rewards"]):
        raise common.UsageError(f"--rewards must name some of {', '.join(REWARDS)}, got {a.rewards!r}")
    st["cache"] = st["cache"] or os.path.join(os.path.dirname(os.path.abspath(a.out)), "cache")
    return st


def main(argv=None) -> int:
    try:
        st = parse(argv)
        cfg = apply_overrides(common.airl_config("vicsek", 10, st["budget"], "pipeline"), st["airl_set"])
        pcfg = apply_overrides(common.retrain_config("vicsek", 10, st["retrain_budget"]), st["retrain_set"])
        trainer = Trainer(cfg)
        Trainer(pcfg)  # validates the re-training settings before anything runs
        os.makedirs(st["cache"], exist_ok=True)
    except (ValueError, OSError) as e:
        print(f"retrain_screen: {e}", file=sys.stderr)
        return 2
    log, seeds = common.log_to_stderr, st["seeds"]
    env, ep = trainer.env, trainer.env_params
    demos = common.demos_for(env, ep, expert_act(env, ep), st["demos"], source="rule")
    models = common.airl_models(trainer, demos, [st["demos"]], seeds, st["cache"], log=log, desc="ps-airl")[0]
    models = models[st["demos"]]
    k_eval = jax.random.split(jax.random.key(12345), seeds)
    mean_of = lambda act: common.summarise(common.score_fn(env, ep, act, k_eval, 10))["mean"]  # noqa: E731
    hi, lo = mean_of(expert_act(env, ep)), mean_of(random_act(env, ep))
    per_seed = lambda scores: [round(common.normalised(float(np.mean(s)), lo, hi), 3) for s in np.asarray(scores)]  # noqa: E731
    res = {
        "airl_set": st["airl_set"],
        "retrain_set": st["retrain_set"],
        "budget": cfg.n_iterations * cfg.agent_steps_per_iteration,
        "retrain_budget": pcfg.n_iterations * pcfg.agent_steps_per_iteration,
        "seeds": seeds,
        "ps_airl": per_seed(common.score_runners(trainer, models, k_eval, 10)),
    }
    obs, _, _ = demos.flat()
    u = common.prefix_expert(demos, ep).actions
    g_std = np.asarray(
        jax.jit(jax.vmap(lambda dp: jnp.std(trainer.reward_g(dp, jnp.asarray(obs), u))))(models.disc_params)
    )
    keys = jnp.stack([jax.random.fold_in(jax.random.key(s), 3) for s in range(seeds)])
    for w in st["rewards"]:
        if w == "true":
            tr = Trainer(pcfg)
            runners, _, _ = common.train_many(tr, keys, None, None, log=log, desc="PPO on the true reward")
        else:
            tr = common.learned_reward_trainer(pcfg, trainer)
            rp = common.stack_trees(
                [
                    common.reward_params(
                        common.index_tree(models.disc_params, s), 1.0 / (g_std[s] + 1e-8), 1.0 if w == "f" else 0.0
                    )
                    for s in range(seeds)
                ]
            )
            runners, _, _ = common.train_many(tr, keys, None, None, log=log, desc=f"PPO on {w}", disc_params=rp)
        res[w] = per_seed(common.score_runners(tr, runners, k_eval, 10, env=tr.env))
        log(f"[retrain_screen] PPO on {w}: {res[w]}")
    with open(st["out"], "a") as fh:
        fh.write(dumps(res) + "\n")
    print(dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
