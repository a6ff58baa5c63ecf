"""Tables I and II and Figures 2-5 of the PS-AIRL paper: expert, PS-AIRL, BC and random per
scenario x number of agents N x number of demonstrations M, over several seeds.

    python experiments/paper_tables.py --out DIR [--quick] [--scenarios rendezvous,vicsek]
        [--seeds 5] [--agents 5,10,15,20] [--demos 50,80,100,150] [--budget STEPS]

Per (scenario, N): the expert (Vicsek: the rule expert; rendezvous: a PS-PPO expert trained once
per N on the true reward by `pipeline.get_expert`, cached under --cache) records max(M) episodes
once; the smaller sets are its first M episodes. All PS-AIRL trainings of one (scenario, N) -
every M x every seed - are one compiled program (see common.py), each with its own seed and its
own M; BC (common.bc_many: bc.train_bc's loss and optimiser for a fixed number of steps) is one
program per (scenario, N) too. Every policy is scored on
--eval-episodes episodes per seed (the same episodes for every algorithm of a seed).

Scores: rendezvous, the true episode return (per agent); Vicsek, the sum over 300 steps of the
order parameter. mean ± std are over the seeds' mean scores (seed spread); `std_episodes` in
cells.json is over all seeds x episodes. Normalised: random 0, expert 1.

Outputs in DIR: cells.json (one record per scenario, N, M, algorithm; expert and random have
demos = null since they do not depend on M), tables.md, fig2_rendezvous_vs_agents.png,
fig2_rendezvous_vs_demos.png, fig3_rendezvous_reward_map_{g,f}.png, fig4_vicsek_vs_*.png,
fig5_vicsek_reward_map_{g,f}.png, timings.json. cells.json is rewritten atomically after every
(scenario, N) group; a re-run with the same DIR and settings skips the finished cells.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

from psairl_jax.cache import entry_lock  # noqa: E402
from psairl_jax.cli import field_overrides  # noqa: E402
from psairl_jax.config import apply_overrides, with_overrides  # noqa: E402
from psairl_jax.envs.swarm import EnvState  # noqa: E402
from psairl_jax.evaluate import METRICS, random_act, reward_map  # noqa: E402
from psairl_jax.pipeline import default_expert_config  # noqa: E402
from psairl_jax.train import Trainer  # noqa: E402

ALGOS = ("expert", "ps-airl", "bc", "random")
LABELS = {"expert": "Expert", "ps-airl": "PS-AIRL", "bc": "Behavioral cloning", "random": "Random"}
QUICK = {
    "agents": [5],
    "demos": [3],
    "seeds": 2,
    "budget": 8_000,
    "expert_budget": 8_000,
    "eval_episodes": 2,
    "bc_steps": 200,
}
PAPER = {
    "rendezvous": {"title": "Table I: policy imitating performance in rendezvous tasks", "fig": (2, 3)},
    "vicsek": {"title": "Table II: policy imitating performance for the Vicsek model", "fig": (4, 5)},
}


UsageError, _Parser = common.UsageError, common.Parser


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python experiments/paper_tables.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output directory (re-runs resume from its cells.json)")
    p.add_argument("--quick", action="store_true", help="one tiny cell per scenario (for tests)")
    p.add_argument("--scenarios", default="rendezvous,vicsek")
    p.add_argument("--seeds", type=int, default=None, help="seeds per cell (default 5)")
    p.add_argument("--agents", default=None, help="comma-separated N (default 5,10,15,20)")
    p.add_argument("--demos", default=None, help="comma-separated M (default 50,80,100,150)")
    p.add_argument(
        "--budget",
        type=int,
        default=None,
        help="PS-AIRL agent-steps per training (default: 400k with --profile grid, the pipeline's "
        "1.6M Vicsek / 2.4M rendezvous with --profile pipeline)",
    )
    p.add_argument(
        "--profile",
        default="grid",
        choices=common.PROFILES,
        help="PS-AIRL settings: grid (cheaper iterations, see common.airl_config) or pipeline",
    )
    p.add_argument(
        "--expert-budget",
        type=int,
        default=None,
        help="agent-steps of the rendezvous PS-PPO expert (default: the pipeline's, 2.4M)",
    )
    p.add_argument("--eval-episodes", type=int, default=None, help="evaluation episodes per seed (default 10)")
    p.add_argument("--bc-steps", type=int, default=None, help=f"BC Adam steps (default {common.BC_STEPS})")
    p.add_argument("--algos", default="ps-airl,bc", help="learners to run (ps-airl,bc)")
    p.add_argument("--cache", default=None, help="where rendezvous experts are cached (default DIR/cache)")
    p.add_argument("--figure-agents", type=int, default=10, help="N of the vs-demonstrations figures and maps")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a PS-AIRL TrainConfig / HParams field (JSON value), repeatable; the cells "
        "record it, so a grid with other settings needs its own --out",
    )
    return p


@dataclasses.dataclass
class Settings:
    out: str
    cache: str
    scenarios: list
    agents: list
    demos: list
    seeds: int
    budget: int | None
    profile: str
    expert_budget: int | None
    eval_episodes: int
    algos: tuple
    bc_steps: int
    figure_agents: int
    quick: bool
    overrides: dict = dataclasses.field(default_factory=dict)


def parse(argv) -> Settings:
    a = build_parser().parse_args(argv)
    q = QUICK if a.quick else {}
    scen = [s.strip() for s in a.scenarios.split(",") if s.strip()]
    bad = [s for s in scen if s not in PAPER]
    if not scen or bad:
        raise UsageError(f"--scenarios must name rendezvous and/or vicsek, got {a.scenarios!r}")
    algos = tuple(s.strip() for s in a.algos.split(",") if s.strip())
    if not algos or any(x not in ("ps-airl", "bc") for x in algos):
        raise UsageError(f"--algos must name ps-airl and/or bc, got {a.algos!r}")
    agents = common.parse_int_list("agents", a.agents, 2) if a.agents else q.get("agents", [5, 10, 15, 20])
    demos = common.parse_int_list("demos", a.demos, 1) if a.demos else q.get("demos", [50, 80, 100, 150])
    seeds = a.seeds if a.seeds is not None else q.get("seeds", 5)
    budget = a.budget if a.budget is not None else q.get("budget")
    expert_budget = a.expert_budget if a.expert_budget is not None else q.get("expert_budget")
    episodes = a.eval_episodes if a.eval_episodes is not None else q.get("eval_episodes", 10)
    for name, v in (("seeds", seeds), ("budget", budget), ("eval-episodes", episodes)):
        if v is not None and v < 1:
            raise UsageError(f"--{name} must be at least 1, got {v}")
    if expert_budget is not None and expert_budget < 1:
        raise UsageError(f"--expert-budget must be at least 1, got {expert_budget}")
    cache = a.cache or os.path.join(a.out, "cache")
    bc_steps = a.bc_steps if a.bc_steps is not None else q.get("bc_steps", common.BC_STEPS)
    if bc_steps < 1:
        raise UsageError(f"--bc-steps must be at least 1, got {bc_steps}")
    overrides = field_overrides(a.set)
    try:  # every scenario's config, so a bad field fails before any training
        for sc in scen:
            apply_overrides(common.airl_config(sc, agents[0], budget, a.profile), overrides)
    except ValueError as e:
        raise UsageError(f"--set: {e}") from None
    return Settings(
        a.out,
        cache,
        scen,
        agents,
        demos,
        seeds,
        budget,
        a.profile,
        expert_budget,
        episodes,
        algos,
        bc_steps,
        a.figure_agents,
        a.quick,
        overrides,
    )


# --------------------------------------------------------------------------- the cell store
class CellStore:
    """cells.json: a list of records; a record is finished for the settings stored with it."""

    def __init__(self, path: str):
        self.path = path
        self.records = common.read_json(path, [])

    def reload(self) -> None:
        """Re-read the file: another invocation sharing DIR may have finished cells meanwhile."""
        self.records = common.read_json(self.path, [])

    @staticmethod
    def key(r: dict) -> tuple:
        return (r["scenario"], r["agents"], r["demos"], r["algo"])

    def get(self, scenario, agents, demos, algo, settings: dict):
        for r in self.records:
            if self.key(r) == (scenario, agents, demos, algo) and r.get("settings") == settings:
                return r
        return None

    def put(self, new: list[dict]) -> None:
        # merged into the file as it is now, under its lock: invocations side by side keep each other's cells
        with entry_lock(self.path, f"cells.json of process {os.getpid()}", common.log_to_stderr):
            self.reload()
            keys = {self.key(r) for r in new}
            self.records = [r for r in self.records if self.key(r) not in keys] + new
            order = {a: i for i, a in enumerate(ALGOS)}
            self.records.sort(key=lambda r: (r["scenario"], r["agents"], r["demos"] or 0, order.get(r["algo"], 9)))
            common.atomic_json(self.path, self.records)


def record(scenario, agents, demos, algo, scores, settings, metric, ref=None) -> dict:
    s = common.summarise(scores)
    norm = {"expert": 1.0, "random": 0.0}.get(algo)
    if norm is None and ref is not None:
        norm = common.normalised(s["mean"], ref["random"], ref["expert"])
    return {
        "scenario": scenario,
        "agents": agents,
        "demos": demos,
        "algo": algo,
        "mean": s["mean"],
        "std": s["std"],
        "normalised": norm,
        "seeds": int(np.asarray(scores).shape[0]),
        "metric": metric,
        "std_episodes": s["std_episodes"],
        "seed_means": s["seed_means"],
        "settings": settings,
    }


# --------------------------------------------------------------------------- one (scenario, N)
def eval_keys(seeds: int):
    return jax.random.split(jax.random.key(12345), seeds)


def run_group(st: Settings, store: CellStore, scenario: str, n: int, timings: dict, log) -> bool:
    """Compute the cells of (scenario, n) that `store` lacks; True when anything ran.

    timings[f"{scenario}_N{n}"] gets this run's stage timings and the M it computed (`demos_run`); an
    earlier run of the group whose cells are not all replaced moves to timings["earlier"], so the
    wall time of every cell in the store stays on record."""
    cfg = with_overrides(common.airl_config(scenario, n, st.budget, st.profile), st.overrides)
    trainer = Trainer(cfg)
    env, ep = trainer.env, trainer.env_params
    metric = METRICS[scenario]
    budget = cfg.n_iterations * cfg.agent_steps_per_iteration
    settings = {
        "profile": st.profile,
        "budget": budget,
        "iterations": cfg.n_iterations,
        "eval_episodes": st.eval_episodes,
        "bc_steps": st.bc_steps,
        "expert_budget": st.expert_budget if scenario == "rendezvous" else None,
        "airl_config": common.config_digest(cfg),
        "expert_config": common.config_digest(default_expert_config(n, budget=st.expert_budget))
        if scenario == "rendezvous"
        else None,
    }
    if st.overrides:  # only then, so cells of the shipped settings stay keyed as before
        settings["overrides"] = st.overrides
    todo_refs = [a for a in ("expert", "random") if store.get(scenario, n, None, a, settings) is None]
    todo = {m: [a for a in st.algos if store.get(scenario, n, m, a, settings) is None] for m in st.demos}
    todo = {m: algos for m, algos in todo.items() if algos}
    if not todo_refs and not todo:
        log(f"[{scenario} N={n}] all cells finished; skipped")
        return False
    clock = common.Clock()
    t = {}
    k_eval = eval_keys(st.seeds)

    # 1. expert and references
    act, source = common.expert_for(scenario, n, st.cache, st.expert_budget, env, ep, log)
    t["expert"] = clock.as_dict()
    refs = {}
    new = []
    for algo, a in (("expert", act), ("random", random_act(env, ep))):
        rec = store.get(scenario, n, None, algo, settings)
        if rec is None:
            scores = common.score_fn(env, ep, a, k_eval, st.eval_episodes)
            rec = record(scenario, n, None, algo, scores, settings, metric)
            new.append(rec)
        refs[algo] = rec["mean"]
    if new:
        store.put(new)
    log(f"[{scenario} N={n}] expert {refs['expert']:.2f}, random {refs['random']:.2f}")
    if not todo:
        t["total"] = clock.as_dict()
        keep_group_timing(timings, f"{scenario}_N{n}", t, [])
        return True

    # 2. demonstrations: max(M) episodes once; the cells use their first M episodes
    demos = common.demos_for(env, ep, act, max(st.demos), expert_score=refs["expert"], source=source)
    t["demos"] = clock.as_dict()

    # 3. PS-AIRL: every (M, seed) of this group in one program (models cached for reuse)
    airl_ms = [m for m, algos in todo.items() if "ps-airl" in algos]
    fig_models = None
    if airl_ms:
        models, tm = common.airl_models(
            trainer, demos, airl_ms, st.seeds, st.cache, log=log, desc=f"{scenario} N={n} ps-airl"
        )
        t["ps_airl_train"] = dict(clock.as_dict(), **{k: v for k, v in tm.items() if k.endswith("_s")})
        every = jax.tree.map(lambda *x: jax.numpy.concatenate(x), *[models[m] for m in airl_ms])
        scores = common.score_runners(trainer, every, jax.numpy.concatenate([k_eval] * len(airl_ms)), st.eval_episodes)
        recs = []
        for i, m in enumerate(airl_ms):
            sl = slice(i * st.seeds, (i + 1) * st.seeds)
            recs.append(record(scenario, n, m, "ps-airl", scores[sl], settings, metric, refs))
            log(f"[{scenario} N={n}] ps-airl M={m}: {recs[-1]['mean']:.2f} (normalised {recs[-1]['normalised']:.2f})")
        store.put(recs)
        t["ps_airl_eval"] = clock.as_dict()
        if n == st.figure_agents or len(st.agents) == 1:
            fig_models = common.index_tree(models[max(airl_ms)], 0)
        del models

    # 4. behavioural cloning: every (M, seed) in one program
    bc_ms = [m for m, algos in todo.items() if "bc" in algos]
    if bc_ms:
        bc_trainer = Trainer(cfg.with_fields(normalize_obs=False))
        runs = [(m, s) for m in bc_ms for s in range(st.seeds)]
        keys = jax.numpy.stack([jax.random.fold_in(jax.random.key(s), 2) for _, s in runs])
        n_valid = np.array([common.rows_of(m, demos.n_steps, n) for m, _ in runs], np.int32)
        params, _ = common.bc_many(
            keys,
            demos,
            ep,
            n_valid,
            cfg.ppo.hidden,
            steps=st.bc_steps,
            likelihood=cfg.action_likelihood,
            log=log,
            desc=f"{scenario} N={n} bc",
        )
        act_of = lambda p: bc_trainer.act_fn({"policy": p}, None)  # noqa: E731
        scores = common.score_many(
            env, ep, act_of, params, jax.numpy.concatenate([k_eval] * len(bc_ms)), st.eval_episodes
        )
        recs = []
        for i, m in enumerate(bc_ms):
            recs.append(record(scenario, n, m, "bc", scores[i * st.seeds : (i + 1) * st.seeds], settings, metric, refs))
            log(f"[{scenario} N={n}] bc M={m}: {recs[-1]['mean']:.2f} (normalised {recs[-1]['normalised']:.2f})")
        store.put(recs)
        t["bc"] = clock.as_dict()

    if fig_models is not None:
        fig = PAPER[scenario]["fig"][1]
        reward_maps(st.out, f"fig{fig}_{scenario}", trainer, fig_models, demos)
    t["total"] = clock.as_dict()
    keep_group_timing(timings, f"{scenario}_N{n}", t, sorted(todo))
    common.atomic_json(os.path.join(st.out, "timings.json"), timings)
    log(f"[{scenario} N={n}] done in {t['total']['wall_s']:.0f} s wall, {t['total']['cpu_s']:.0f} s CPU")
    return True


def keep_group_timing(timings: dict, name: str, t: dict, demos_run: list) -> None:
    """timings[name] = t (with the M it computed); the previous run of that group moves to
    timings["earlier"][name] unless this run recomputed every M it had (its cells are all replaced)."""
    t["demos_run"] = demos_run
    prev = timings.get(name)
    if prev is not None and not set(prev.get("demos_run", [])) <= set(demos_run):
        timings.setdefault("earlier", {}).setdefault(name, []).append(prev)
    timings[name] = t


def focal_agent(env, params, state) -> int:
    """The agent that most needs to turn, as in the paper's Figs. 3 and 5: Vicsek, the largest gap
    between its heading and its neighbourhood's mean heading; rendezvous, between its heading and
    the direction to the centroid of the others."""
    import jax.numpy as jnp

    from psairl_jax.envs.swarm import wrap_angle

    if env.name == "vicsek":
        target = env.mean_neighbour_heading(state, params)
    else:
        n = state.pos.shape[0]
        others = (jnp.sum(state.pos, 0)[None] - state.pos) / (n - 1)
        d = others - state.pos
        target = jnp.arctan2(d[:, 1], d[:, 0])
    return int(jnp.argmax(jnp.abs(wrap_angle(target - state.heading))))


def reward_maps(out: str, prefix: str, trainer, runner, demos, step: int = 5) -> list[str]:
    """Figures 3 / 5: learned g and f over the focal agent's (v, omega) in a demonstration snapshot
    (episode 0, step `step`; the focal agent is the one that most needs to turn)."""
    import jax.numpy as jnp

    from psairl_jax.plots import plot_reward_map

    env, params = trainer.env, trainer.env_params
    t = min(step, demos.n_steps - 1)
    s = jnp.asarray(demos.states[0, t])
    state = EnvState(s[:, :2], s[:, 2], s[:, 3], jnp.zeros_like(s[:, 3]), jnp.asarray(t, jnp.int32))
    focal = focal_agent(env, params, state)
    rule = env.expert_action(jax.random.key(0), state, params.replace(noise=0.0))[focal]
    ref = "noise-free Vicsek rule" if env.name == "vicsek" else "scripted controller"
    gamma = trainer.config.hparams.gamma
    dp = runner.disc_params
    others = trainer.act_fn(runner.params, runner.norm, deterministic=True)
    fns = {
        "g": lambda o, u, o2: trainer.reward_g(dp, o, u),
        "f": lambda o, u, o2: trainer.disc_apply(dp, o, u, o2, gamma),
    }
    bounds = (0.0, float(params.world_size), 0.0, float(params.world_size))
    paths = []
    for name, fn in fns.items():
        v, w, vals = reward_map(env, params, state, focal, fn, others, jax.random.key(7))
        path = os.path.join(out, f"{prefix}_reward_map_{name}.png")
        plot_reward_map(
            path,
            v,
            w,
            vals,
            pos=np.asarray(state.pos),
            heading=np.asarray(state.heading),
            bounds=bounds,
            focal=focal,
            label=f"learned {name}",
            title=f"{env.name}, N = {env.n_agents}, step {t}: learned {name}; the {ref} would take "
            f"v = {float(rule[0]):.3g}, ω = {float(rule[1]):.3g}",
        )
        paths.append(path)
    return paths


def ensure_reward_maps(st: Settings, log) -> None:
    """Draw Figures 3 / 5 from cached models when they are missing (e.g. after a resumed run)."""
    n = st.figure_agents if st.figure_agents in st.agents else st.agents[len(st.agents) // 2]
    for scenario in st.scenarios:
        prefix = f"fig{PAPER[scenario]['fig'][1]}_{scenario}"
        if os.path.exists(os.path.join(st.out, f"{prefix}_reward_map_f.png")) or "ps-airl" not in st.algos:
            continue
        cfg = common.airl_config(scenario, n, st.budget, st.profile)
        trainer = Trainer(cfg)
        m = max(st.demos)
        act, source = common.expert_for(scenario, n, st.cache, st.expert_budget, trainer.env, trainer.env_params, log)
        demos = common.demos_for(trainer.env, trainer.env_params, act, m, source=source)
        got = common.load_cached_models(st.cache, cfg, n, m, st.seeds, trainer, demos)
        if got is None:
            continue
        reward_maps(st.out, prefix, trainer, common.index_tree(got, 0), demos)
        log(f"[{scenario} N={n}] reward maps drawn from cached models")


# --------------------------------------------------------------------------- tables and figures
def _find(records, scenario, agents, demos, algo):
    for r in records:
        if (r["scenario"], r["agents"], r["demos"], r["algo"]) == (scenario, agents, demos, algo):
            return r
    return None


def tables_markdown(records: list[dict], st: Settings) -> str:
    lines = []
    for scenario in st.scenarios:
        recs = [r for r in records if r["scenario"] == scenario]
        if not recs:
            continue
        agents = sorted({r["agents"] for r in recs})
        demos = sorted({r["demos"] for r in recs if r["demos"] is not None})
        metric = recs[0]["metric"].replace("_", " ")
        for normed in (False, True):
            head = PAPER[scenario]["title"] + (" — normalised (random 0, expert 1)" if normed else f" ({metric})")
            lines += [
                f"## {head}",
                "",
                "| #Agents | Algorithm | " + " | ".join(f"M = {m}" for m in demos) + " |",
                "|---|---|" + "---|" * len(demos),
            ]
            for n in agents:
                for algo in ALGOS:
                    if algo in ("expert", "random"):
                        r = _find(recs, scenario, n, None, algo)
                        if r is None:
                            continue
                        if normed:
                            cell = "1" if algo == "expert" else "0"
                        else:
                            cell = common.fmt_pm(r["mean"], r["std"])
                        cells = [cell] + [""] * (len(demos) - 1)
                    else:
                        cells = []
                        for m in demos:
                            r = _find(recs, scenario, n, m, algo)
                            if r is None:
                                cells.append("")
                            elif normed:
                                cells.append(f"{r['normalised']:.2f}")
                            else:
                                cells.append(common.fmt_pm(r["mean"], r["std"]))
                        if not any(cells):
                            continue
                    lines.append(f"| {n} | {LABELS[algo]} | " + " | ".join(cells) + " |")
            lines.append("")
        s = next(r["settings"] for r in recs)
        budgets = sorted({r["settings"]["budget"] for r in recs})
        budget = f"{budgets[0]:,}" if len(budgets) == 1 else f"{budgets[0]:,} to {budgets[-1]:,}"
        lines += [
            f"Seeds per cell: {max(r['seeds'] for r in recs)}; PS-AIRL profile {s['profile']}, "
            f"{budget} agent-steps per training; {s['eval_episodes']} evaluation episodes per seed; "
            "mean ± std over the seeds' mean scores.",
            "",
        ]
    return "\n".join(lines)


def _series(recs, scenario, agents, demos) -> dict:
    """{label: (mean [X], std [X])} along the points (agents[i], demos[i]); references ignore demos."""
    out = {}
    for algo in ALGOS:
        refs = algo in ("expert", "random")
        rows = [_find(recs, scenario, n, None if refs else m, algo) for n, m in zip(agents, demos, strict=True)]
        if all(r is not None for r in rows):
            out[LABELS[algo]] = (np.array([r["mean"] for r in rows]), np.array([r["std"] for r in rows]))
    return out


def figures(records: list[dict], st: Settings) -> list[str]:
    from psairl_jax.plots import plot_score_vs

    paths = []
    for scenario in st.scenarios:
        recs = [r for r in records if r["scenario"] == scenario]
        if not recs:
            continue
        fig = PAPER[scenario]["fig"][0]
        ylabel = "episode reward" if scenario == "rendezvous" else "episode order parameter"
        agents = sorted({r["agents"] for r in recs})
        demos = sorted({r["demos"] for r in recs if r["demos"] is not None})
        if not demos:
            continue
        m_max = demos[-1]

        ser = _series(recs, scenario, agents, [m_max] * len(agents))
        if ser and len(agents) > 1:
            p = os.path.join(st.out, f"fig{fig}_{scenario}_vs_agents.png")
            paths.append(
                plot_score_vs(
                    p,
                    agents,
                    ser,
                    xlabel="number of agents N",
                    ylabel=ylabel,
                    title=f"{scenario}: {m_max} demonstrations",
                )
            )
        n_fig = st.figure_agents if st.figure_agents in agents else agents[len(agents) // 2]
        ser = _series(recs, scenario, [n_fig] * len(demos), demos)
        if ser and len(demos) > 1:
            p = os.path.join(st.out, f"fig{fig}_{scenario}_vs_demos.png")
            paths.append(
                plot_score_vs(
                    p,
                    demos,
                    ser,
                    xlabel="number of expert demonstrations M",
                    ylabel=ylabel,
                    title=f"{scenario}: N = {n_fig}",
                )
            )
    return paths


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    try:
        st = parse(argv)
        os.makedirs(st.out, exist_ok=True)
        os.makedirs(st.cache, exist_ok=True)
    except (ValueError, OSError) as e:
        print(f"paper_tables: {e}", file=sys.stderr)
        return 2
    log = common.log_to_stderr
    clock = common.Clock()
    store = CellStore(os.path.join(st.out, "cells.json"))
    timings = common.read_json(os.path.join(st.out, "timings.json"), {})
    ran = []
    for scenario in st.scenarios:
        for n in st.agents:
            # a group is claimed: an invocation sharing DIR waits for it, then finds its cells finished
            group = os.path.join(st.out, f"cells_{scenario}_N{n}")
            with entry_lock(group, f"the {scenario} N={n} cells of the paper grid", log):
                store.reload()
                ran.append(run_group(st, store, scenario, n, timings, log))
    recs = [
        r
        for r in store.records
        if r["scenario"] in st.scenarios and r["agents"] in st.agents and (r["demos"] is None or r["demos"] in st.demos)
    ]
    common.atomic_text(os.path.join(st.out, "tables.md"), tables_markdown(recs, st))
    figures(recs, st)
    ensure_reward_maps(st, log)
    if any(ran):  # a resumed invocation that computed nothing keeps the wall time of the one that did
        timings["this_invocation"] = clock.as_dict()
        common.atomic_json(os.path.join(st.out, "timings.json"), timings)
    log(
        f"[paper_tables] done in {clock.wall():.0f} s wall, {clock.cpu():.0f} s CPU; tables in "
        f"{os.path.join(st.out, 'tables.md')}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
