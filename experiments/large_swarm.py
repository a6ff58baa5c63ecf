"""PS-AIRL on Vicsek demonstrations of a large swarm (default N = 1,000), end to end on CPU.

    python experiments/large_swarm.py --out DIR [--quick] [--agents 1000] [--demos 2]
        [--n-steps 16] [--budget 3200000] [--disc-batch 512] [--eval-episodes 4]

The world keeps the default density of 10 agents per unit area: world_size = sqrt(N / 10)
(1.0 at N = 10, 10.0 at N = 1,000; radius 0.3, speed 0.03, noise 0.3 unchanged). Above 256
agents the environment picks the cell-list neighbour search by itself. One env (n_envs = 1)
of N agents gives n_steps x N transitions per iteration (16,000 at the defaults, 200 iterations
for the default 3.2M agent-steps); the discriminator takes the pipeline's number of steps (8)
of 512 + 512 samples per iteration (the batch of the experiments' grid profile); everything else is the
pipeline's PS-AIRL default for Vicsek (MLP g, 4 PPO epochs x 4 minibatches). Stages are
timed apart (expert demonstrations, compile, training, evaluation) and written with the scores
to DIR/large_swarm.json and DIR/large_swarm.md.
"""

from __future__ import annotations

import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

from psairl_jax.evaluate import expert_act, random_act  # noqa: E402
from psairl_jax.loop import fit  # noqa: E402
from psairl_jax.pipeline import collect_demos, default_airl_config, with_budget  # noqa: E402
from psairl_jax.rollout import run_episodes  # noqa: E402
from psairl_jax.train import Trainer, expert_from_demos  # noqa: E402

DEFAULTS = {"agents": 1000, "demos": 2, "n_steps": 16, "budget": 3_200_000, "eval_episodes": 4, "disc_batch": 512}
QUICK = {"agents": 300, "demos": 1, "n_steps": 4, "budget": 2_400, "eval_episodes": 1, "disc_batch": 512}


UsageError, _Parser = common.UsageError, common.Parser


def build_parser():
    p = _Parser(prog="python experiments/large_swarm.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true", help="N = 300 and a few iterations (for tests)")
    for k in ("agents", "demos", "n-steps", "budget", "eval-episodes", "disc-batch"):
        p.add_argument(f"--{k}", type=int, default=None)
    return p


def parse(argv):
    a = build_parser().parse_args(argv)
    base = QUICK if a.quick else DEFAULTS
    st = {k: getattr(a, k) if getattr(a, k) is not None else base[k] for k in DEFAULTS}
    for k, v in st.items():
        if v < 1:
            raise UsageError(f"--{k.replace('_', '-')} must be at least 1, got {v}")
    if st["agents"] < 2:
        raise UsageError("--agents must be at least 2")
    st.update(out=a.out, quick=a.quick)
    return st


def order_scores(env, ep, act, key, n_episodes: int):
    """Per episode: the score (sum over 300 steps of the global order parameter, eq. 13) and the
    mean local order |mean heading of the agents within R, self included| over agents and steps; and the
    swarm's mean heading (radians) at the last step (a policy steering to one absolute direction
    ends every episode at the same angle)."""
    import jax.numpy as jnp

    from psairl_jax.envs.swarm import EnvState

    def local(s):  # s [N, 4] = (x, y, phi, v)
        state = EnvState(s[:, :2], s[:, 2], s[:, 3], jnp.zeros_like(s[:, 3]), jnp.zeros((), jnp.int32))
        vals = jnp.stack([jnp.cos(s[:, 2]), jnp.sin(s[:, 2]), jnp.ones_like(s[:, 2])], -1)
        sums, _ = env.neighbour_sums(state, vals, ep)
        return jnp.mean(jnp.hypot(sums[:, 0], sums[:, 1]) / sums[:, 2])

    @jax.jit
    def one(k):
        episodes = run_episodes(env, ep, act, k, 1)
        loc = jax.lax.map(local, episodes.states[0])
        last = episodes.states[0, -1, :, 2]
        heading = jnp.arctan2(jnp.mean(jnp.sin(last)), jnp.mean(jnp.cos(last)))
        return jnp.sum(episodes.order[0]), jnp.mean(loc), heading

    out = [one(k) for k in jax.random.split(key, n_episodes)]
    return tuple(np.array([float(x[i]) for x in out]) for i in range(3))


def run(st: dict, log) -> dict:
    clock = common.Clock()
    n = st["agents"]
    world = math.sqrt(n / 10.0)
    cfg = default_airl_config("vicsek", n)
    cfg = cfg.with_fields(
        n_envs=1, n_steps=st["n_steps"], disc_batch=st["disc_batch"], env_overrides=(("world_size", world),)
    )
    cfg = with_budget(cfg, st["budget"])
    iters = cfg.n_iterations
    trainer = Trainer(cfg)
    env, ep = trainer.env, trainer.env_params
    log(
        f"[large_swarm] N = {n}, world {world:.2f} x {world:.2f}, neighbour search: {env.neighbour_method}, "
        f"{iters} iterations of {cfg.agent_steps_per_iteration:,} agent-steps"
    )
    times = {}
    k_demo, k_train, k_eval = jax.random.split(jax.random.key(0), 3)
    expert = expert_act(env, ep)
    demos = collect_demos(env, ep, expert, k_demo, st["demos"], seed=0, score=None, source="rule")
    times["demos"] = clock.as_dict()
    runner, history, tm = fit(trainer, k_train, None, expert_from_demos(demos, ep), progress=False, desc="large-swarm")
    del demos
    times["train"] = dict(clock.as_dict(), compile_s=round(tm["compile_s"], 1), run_s=round(tm["run_s"], 1))
    e = st["eval_episodes"]
    scores = {}
    for name, act in (
        ("expert", expert),
        ("random", random_act(env, ep)),
        ("ps_airl", trainer.act_fn(runner.params, runner.norm)),
    ):
        glob, local, heading = order_scores(env, ep, act, k_eval, e)
        scores[name] = {
            "mean": float(glob.mean()),
            "std": float(glob.std()),
            "episodes": glob.tolist(),
            "local_order": float(local.mean()),
            "local_order_std": float(local.std()),
            "final_mean_heading": heading.round(3).tolist(),
        }
    times["evaluate"] = clock.as_dict()
    norm = common.normalised(scores["ps_airl"]["mean"], scores["random"]["mean"], scores["expert"]["mean"])
    curve = [(h["agent_steps"], h["mean_return"]) for h in history]
    return {
        "agents": n,
        "world_size": world,
        "neighbour_method": env.neighbour_method,
        "demos": st["demos"],
        "n_envs": 1,
        "n_steps": st["n_steps"],
        "disc_batch": st["disc_batch"],
        "iterations": iters,
        "budget": iters * cfg.agent_steps_per_iteration,
        "scores": scores,
        "normalised": norm,
        "agent_steps_per_s": tm["agent_steps_per_s"],
        "timings": times,
        "total": clock.as_dict(),
        "training_curve": curve[:: max(1, len(curve) // 20)],
    }


def markdown(r: dict) -> str:
    pm = common.fmt_pm
    s, t = r["scores"], r["timings"]
    return "\n".join(
        [
            f"# Large swarm: PS-AIRL on Vicsek demonstrations, N = {r['agents']:,}",
            "",
            f"World {r['world_size']:.2f} x {r['world_size']:.2f} (10 agents per unit area), {r['neighbour_method']} "
            f"neighbour search, {r['demos']} demonstration episodes, n_envs = 1, n_steps = {r['n_steps']}, "
            f"discriminator batches of {r['disc_batch']}, "
            f"{r['iterations']} iterations = {r['budget']:,} agent-steps.",
            "",
            "| policy | episode order parameter (300 steps) | normalised | mean local order (within R) |",
            "|---|---|---|---|",
            f"| expert (rule) | {pm(s['expert']['mean'], s['expert']['std'])} | 1 | {s['expert']['local_order']:.3f} |",
            f"| PS-AIRL | {pm(s['ps_airl']['mean'], s['ps_airl']['std'])} | {r['normalised']:.3f} | "
            f"{s['ps_airl']['local_order']:.3f} |",
            f"| random | {pm(s['random']['mean'], s['random']['std'])} | 0 | {s['random']['local_order']:.3f} |",
            "",
            f"mean ± std over {len(s['expert']['episodes'])} evaluation episodes. Mean heading of the swarm at the "
            f"last step of each episode (rad): expert {s['expert']['final_mean_heading']}, PS-AIRL "
            f"{s['ps_airl']['final_mean_heading']}.",
            "",
            f"Wall time (cumulative, s): demonstrations {t['demos']['wall_s']}, training {t['train']['wall_s']} "
            f"(compile {t['train']['compile_s']}, run {t['train']['run_s']}), evaluation {t['evaluate']['wall_s']}; "
            f"total {r['total']['wall_s']} s wall, {r['total']['cpu_s']} s CPU; "
            f"{r['agent_steps_per_s']:,.0f} agent-steps/s in training.",
            "",
        ]
    )


def main(argv=None) -> int:
    try:
        st = parse(argv)
        os.makedirs(st["out"], exist_ok=True)
    except (ValueError, OSError) as e:
        print(f"large_swarm: {e}", file=sys.stderr)
        return 2
    r = run(st, common.log_to_stderr)
    common.atomic_json(os.path.join(st["out"], "large_swarm.json"), r)
    common.atomic_text(os.path.join(st["out"], "large_swarm.md"), markdown(r))
    common.log_to_stderr(markdown(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
