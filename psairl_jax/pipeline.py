"""The whole job as one function of a config: expert -> demonstrations -> PS-AIRL / BC -> evaluation.

Shared by `python -m psairl_jax.run`, the sweeps and the experiment scripts, so they cannot drift
apart. Every stage writes its output under the run directory and is reused by `resume`, so a
killed job loses at most the chunk in progress.
"""

from __future__ import annotations

import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax import demos as demos_io
from psairl_jax.checkpoint import Checkpointer, start_over_if_unreadable
from psairl_jax.config import (  # noqa: F401  (re-exported: callers read the job's defaults here too)
    LEARNERS,
    RESULT_KEYS,
    JobConfig,
    airl_config,
    apply_overrides,
    default_airl_config,
    default_expert_config,
    envs_for,
    job_keys,
    with_budget,
)
from psairl_jax.engine.program import TrainConfig, Trainer, expert_from_demos
from psairl_jax.engine.runs import fit
from psairl_jax.envs import param_dict
from psairl_jax.evaluate import METRICS, evaluate, expert_act, normalised, random_act, reward_map
from psairl_jax.io import atomic_write, write_json
from psairl_jax.rollout import run_episodes


def collect_demos(env, params, act, key, n_episodes: int, *, seed: int, score: float | None, source: str):
    """Run the expert for `n_episodes` full episodes and package them as Demonstrations."""
    ep = jax.jit(lambda k: run_episodes(env, params, act, k, n_episodes))(key)
    ep = jax.device_get(ep)
    meta = demos_io.make_meta(
        scenario=env.name,
        n_agents=env.n_agents,
        n_neighbours=env.n_neighbours,
        obs_size=env.obs_size,
        env_params=param_dict(params),
        seed=seed,
        expert_score=score,
        source=source,
    )
    return demos_io.Demonstrations(
        obs=np.asarray(ep.obs, np.float32),
        actions=np.asarray(ep.actions, np.float32),
        next_obs=np.asarray(ep.next_obs, np.float32),
        states=np.asarray(ep.states, np.float32),
        truncated=np.asarray(ep.truncated, bool),
        meta=meta,
    )


def train_bc_policy(
    demos, env_params, key, out_dir: str | None, hidden=(64, 64), resume: bool = False, likelihood: str = "gaussian"
):
    """The job's BC stage: `bc.clone_demos` with the job's settings (`defaults.BC_JOB`), the
    parameters checkpointed for reuse.

    `likelihood` is the PS-AIRL policy's (`TrainConfig.action_likelihood`); validation holds out
    whole episodes.
    """
    from psairl_jax.bc import clone_demos
    from psairl_jax.defaults import BC_JOB

    ckpt_dir = os.path.join(out_dir, "ckpt") if out_dir else None
    if ckpt_dir and resume and os.path.isdir(ckpt_dir):
        with Checkpointer(ckpt_dir) as ck, start_over_if_unreadable(ck.report):  # damaged: BC again
            if ck.latest_step() is not None:
                template = jax.eval_shape(lambda: _bc_template(hidden, demos.obs.shape[-1]))
                params, _, extra = ck.restore(template)
                return params, extra
    params, info = clone_demos(key, demos, env_params, hidden=hidden, settings=BC_JOB, likelihood=likelihood)
    if ckpt_dir:
        with Checkpointer(ckpt_dir) as ck:
            ck.save(0, params, {"bc": {"hidden": list(hidden)}}, info)
    return params, info


def _bc_template(hidden, obs_size: int):
    from psairl_jax.networks import PolicyNet

    return PolicyNet(tuple(hidden)).init(jax.random.key(0), jnp.zeros((1, obs_size)))


def default_expert_dir(out: str, job: JobConfig, cfg: TrainConfig) -> str:
    """Experts are cached beside the run directory and shared by runs with the same settings."""
    import hashlib

    digest = hashlib.sha1(json.dumps(cfg.to_dict(), sort_keys=True).encode()).hexdigest()[:8]
    name = f"rendezvous_N{job.agents}_K{job.neighbours}_seed{job.seed}_{digest}"
    return os.path.join(os.path.dirname(os.path.abspath(out)), "experts", name)


def get_expert(job: JobConfig, out: str, expert_dir: str | None, progress: bool, log):
    """The expert's config (None for a rule expert) and its ActFn; a PS-PPO expert is trained once and cached.

    Runs side by side share the cache entry: it is trained under an inter-process lock (a process
    that finds it being trained waits, with a line saying for whom), in a hidden sibling directory
    that is renamed into place when training ends (see psairl_jax.cache), and reused by the others.
    """
    import contextlib

    from psairl_jax.cache import building, entry_lock

    if job.scenario != "rendezvous":
        trainer = Trainer(airl_config(job))
        return None, expert_act(trainer.env, trainer.env_params)
    cfg = default_expert_config(job.agents, job.neighbours, job.expert_budget)
    trainer = Trainer(cfg)
    where = os.path.abspath(expert_dir or default_expert_dir(out, job, cfg))
    with entry_lock(where, f"the expert of {os.path.abspath(out)}", log):
        # an entry present was published whole (or filled in place before entries were built aside:
        # resuming from its checkpoints completes it)
        fresh = not os.path.exists(where)
        if fresh:
            log(f"[expert] PS-PPO on the true reward: {cfg.n_iterations} iterations, cached in {where}")
        else:
            log(f"[expert] reusing the expert cached in {where}")
        with building(where) if fresh else contextlib.nullcontext(where) as directory:
            runner, _, _ = fit(
                trainer,
                jax.random.key(job.seed),
                ckpt_dir=os.path.join(directory, "ckpt"),
                resume=True,
                log_path=os.path.join(directory, "metrics.jsonl"),
                progress=progress,
                desc="expert",
                checkpoint_every=job.checkpoint_every,
            )
    return cfg, trainer.act_fn(runner.params, runner.norm)


def run_expert_job(
    job: JobConfig, out: str, *, resume: bool = False, progress: bool = True, log=print, expert_dir: str | None = None
) -> dict:
    """`--algo expert`: train (or reuse) the PS-PPO expert and score it against scripted and random."""
    del resume  # the expert stage always resumes from its cache
    os.makedirs(out, exist_ok=True)
    expert_cfg = default_expert_config(job.agents, job.neighbours, job.expert_budget)
    write_json(os.path.join(out, "config.json"), {"job": job.to_dict(), "expert": expert_cfg.to_dict()})
    t = time.perf_counter()
    cfg, act = get_expert(job, out, expert_dir or os.path.join(out, "expert"), progress, log)
    timings = {"expert_train": time.perf_counter() - t}
    trainer = Trainer(cfg)
    env, params = trainer.env, trainer.env_params
    k_eval = job_keys(job.seed).eval
    t = time.perf_counter()
    ev = lambda a: evaluate(env, params, a, k_eval, job.eval_seeds, job.eval_episodes)  # noqa: E731
    results = {"scenario": job.scenario, "agents": job.agents, "seed": job.seed, "metric": METRICS[job.scenario]}
    results.update(expert=ev(act), scripted=ev(expert_act(env, params)), random=ev(random_act(env, params)))
    results["normalised"] = {
        "expert": normalised_or_none(results["expert"]["mean"], results["random"]["mean"], results["scripted"]["mean"])
    }
    timings["evaluate"] = time.perf_counter() - t
    results["timings_s"] = timings
    results["config"] = {"job": job.to_dict(), "expert": cfg.to_dict()}
    atomic_write(os.path.join(out, "summary.md"), summary_markdown(dict(results, demos=None)))
    write_json(os.path.join(out, "results.json"), results)
    return results


def run_job(
    job: JobConfig,
    out: str,
    *,
    resume: bool = False,
    progress: bool = True,
    log=print,
    expert_dir: str | None = None,
    accept_env_mismatch: bool = False,
) -> dict:
    """Run the whole job into directory `out` and return the results dict (also written to results.json).

    A `job.demos_file` must have been recorded with this job's environment parameters unless
    `accept_env_mismatch`. Missing values (an expert score the demonstrations do not carry, a
    normalised score without an expert-random gap) are None, written as null.
    """
    os.makedirs(out, exist_ok=True)
    timings: dict[str, float] = {}
    k_demo, k_airl, k_bc, k_eval, k_map = job_keys(job.seed)
    cfg = airl_config(job)
    trainer = Trainer(cfg)
    env, env_params = trainer.env, trainer.env_params
    write_json(os.path.join(out, "config.json"), {"job": job.to_dict(), "ps_airl": cfg.to_dict()})

    # 1. expert
    t = time.perf_counter()
    expert_config, expert_act_fn = None, None
    if job.demos_file is None:
        expert_config, expert_act_fn = get_expert(job, out, expert_dir, progress, log)
    timings["expert"] = time.perf_counter() - t

    # 2. evaluate the references (expert, random, scripted) before they are needed for scores
    t = time.perf_counter()
    ev = lambda act: evaluate(env, env_params, act, k_eval, job.eval_seeds, job.eval_episodes)  # noqa: E731
    results: dict = {
        "scenario": job.scenario,
        "agents": job.agents,
        "demos": job.demos,
        "seed": job.seed,
        "metric": METRICS[job.scenario],
    }
    results["random"] = ev(random_act(env, env_params))
    if job.scenario == "rendezvous":
        results["scripted"] = ev(expert_act(env, env_params))
    if expert_act_fn is not None:
        results["expert"] = ev(expert_act_fn)
    timings["evaluate_references"] = time.perf_counter() - t

    # 3. demonstrations
    t = time.perf_counter()
    demos_path = os.path.join(out, "demos.npz")
    recorded_for = param_dict(env_params)
    if job.demos_file:
        demos = demos_io.load_demos(
            job.demos_file,
            scenario=job.scenario,
            n_agents=job.agents,
            n_neighbours=job.neighbours,
            obs_size=env.obs_size,
            env_params=None if accept_env_mismatch else recorded_for,
        )
        if demos.n_episodes < job.demos:
            raise demos_io.DemosError(
                f"{job.demos_file} holds {demos.n_episodes} episodes but {job.demos} demonstrations were asked for"
            )
        demos = demos.subset(job.demos)
        if "expert" not in results:
            results["expert"] = demo_score(env, env_params, demos)
    elif resume and os.path.exists(demos_path):
        demos = demos_io.load_demos(
            demos_path,
            scenario=job.scenario,
            n_agents=job.agents,
            n_neighbours=job.neighbours,
            obs_size=env.obs_size,
            env_params=recorded_for,
        )
    else:
        log(f"[demos] collecting {job.demos} expert episodes")
        source = "expert" if expert_config else "rule"
        demos = collect_demos(
            env,
            env_params,
            expert_act_fn,
            k_demo,
            job.demos,
            seed=job.seed,
            score=results["expert"]["mean"],
            source=source,
        )
        demos_io.save_demos(demos_path, demos)
    timings["demos"] = time.perf_counter() - t

    # 4. learners
    histories = {}
    if "ps-airl" in job.algos:
        t = time.perf_counter()
        expert = expert_from_demos(demos, env_params)
        log(f"[ps-airl] {cfg.n_iterations} iterations of {cfg.agent_steps_per_iteration} agent-steps")
        runner, hist, tm = fit(
            trainer,
            k_airl,
            None,
            expert,
            ckpt_dir=os.path.join(out, "ps_airl", "ckpt"),
            resume=resume,
            log_path=os.path.join(out, "ps_airl", "metrics.jsonl"),
            progress=progress,
            desc="ps-airl",
            checkpoint_every=job.checkpoint_every,
        )
        histories["ps_airl"] = (hist, math.ceil(env.max_steps / cfg.n_steps))
        timings["ps_airl_train"] = time.perf_counter() - t
        timings["ps_airl_compile"] = tm["compile_s"]
        results["ps_airl_agent_steps_per_s"] = tm["agent_steps_per_s"]
        t = time.perf_counter()
        results["ps_airl"] = ev(trainer.act_fn(runner.params, runner.norm, job.eval_deterministic))
        timings["ps_airl_evaluate"] = time.perf_counter() - t
        _reward_maps(out, trainer, runner, demos, k_map)
        from psairl_jax.exploit import after_ps_airl  # is g exploited on the policy's own rollouts?

        results["exploitation"] = after_ps_airl(trainer, runner, demos, jax.random.fold_in(k_map, 1), results)
    if "bc" in job.algos:
        t = time.perf_counter()
        log("[bc] behavioural cloning")
        bc_params, _ = train_bc_policy(
            demos, env_params, k_bc, os.path.join(out, "bc"), cfg.ppo.hidden, resume, cfg.action_likelihood
        )
        bc_trainer = Trainer(cfg.with_fields(normalize_obs=False))
        results["bc"] = ev(bc_trainer.act_fn({"policy": bc_params}, None, job.eval_deterministic))
        timings["bc"] = time.perf_counter() - t

    lo, hi = results["random"]["mean"], results["expert"]["mean"]
    results["normalised"] = {
        k: normalised_or_none(results[k]["mean"], lo, hi) for k in ("ps_airl", "bc") if k in results
    }
    timings["total"] = sum(v for k, v in timings.items() if not k.endswith("compile"))
    results["timings_s"] = timings
    results["config"] = {
        "job": job.to_dict(),
        "ps_airl": cfg.to_dict(),
        "expert": expert_config.to_dict() if expert_config else None,
    }
    _learning_curve(out, histories, results)
    atomic_write(os.path.join(out, "summary.md"), summary_markdown(results))
    write_json(os.path.join(out, "results.json"), results)
    return results


def normalised_or_none(score: float, lo: float, hi: float | None) -> float | None:
    """`normalised`, or None where it is undefined: no expert score, or expert and random equal."""
    if hi is None or score is None:
        return None
    value = normalised(score, lo, hi)
    return value if math.isfinite(value) else None


def demo_score(env, env_params, demos) -> dict:
    """Expert score measured from the demonstrations themselves (for --demos-file).

    Vicsek: the order parameter after each step, summed over the episode, as `rollout.score_episodes`
    scores a policy. The recorded states are those before each step, so each one is stepped by its
    recorded (executed) action under the parameters the file was recorded with. Rendezvous: the
    file's `expert_score`, or None (null) when it carries none: the true reward needs no scoring.
    """
    from psairl_jax.envs import PARAM_FIELDS, EnvParams, EnvState, order_parameter

    if env.name != "vicsek":
        score = demos.meta.get("expert_score")
        return {"mean": score, "std": None if score is None else 0.0}
    recorded = demos.meta["env_params"]
    params = EnvParams(**recorded) if set(recorded) == set(PARAM_FIELDS) else env_params

    def after(s, a):  # s [N, 4] (x, y, phi, v) before the step, a [N, 2] -> order parameter after it
        state = EnvState(s[:, :2], s[:, 2], s[:, 3], a[:, 1], jnp.zeros((), jnp.int32))
        return order_parameter(env.dynamics(state, a, params).heading)

    order = jax.jit(jax.vmap(jax.vmap(after)))(jnp.asarray(demos.states), jnp.asarray(demos.actions))  # [M, T]
    scores = np.asarray(jnp.sum(order, axis=1), np.float64)
    return {"mean": float(scores.mean()), "std": float(scores.std())}


def _learning_curve(out: str, histories: dict, results: dict) -> None:
    from psairl_jax.plots import plot_learning_curves

    if not histories:
        return
    curves = {}
    for name, (hist, first_done) in histories.items():
        rows = hist[first_done - 1 :]  # before the first finished episode there is no return to show
        curves[name] = (np.array([h["agent_steps"] for h in rows]), np.array([h["mean_return"] for h in rows]))
    hlines = {k: results[k]["mean"] for k in ("expert", "random", "bc") if k in results}
    plot_learning_curves(
        os.path.join(out, "learning_curve.png"),
        curves,
        xlabel="agent-steps",
        ylabel=results["metric"].replace("_", " "),
        hlines=hlines,
        title=f"{results['scenario']}, N = {results['agents']}",
        diagnostics=diagnostic_series(histories.get("ps_airl", ([], 0))[0]),
    )


# (panel, series, metrics key) of the PS-AIRL diagnostics drawn under the learning curve
DIAGNOSTICS = (
    ("discriminator accuracy", "on expert", "disc_expert_accuracy"),
    ("discriminator accuracy", "on policy", "disc_policy_accuracy"),
    ("learned reward", "r = f - log pi", "airl_reward"),
    ("learned reward", "f", "learned_f"),
    ("policy entropy", "entropy", "entropy"),
)


def diagnostic_series(history: list[dict]) -> dict:
    """{panel: {series: (agent_steps [S], values [S])}} from PS-AIRL metrics rows (those present)."""
    panels: dict = {}
    for panel, label, key in DIAGNOSTICS:
        rows = [h for h in history if h.get(key) is not None]
        if rows:
            xy = (np.array([h["agent_steps"] for h in rows]), np.array([h[key] for h in rows], float))
            panels.setdefault(panel, {})[label] = xy
    return panels


def _reward_maps(out: str, trainer: Trainer, runner, demos, key) -> None:
    """Figures 3 / 5: learned g and f over the focal agent's (v, omega), beside the snapshot."""
    from psairl_jax.envs.swarm import EnvState
    from psairl_jax.plots import plot_reward_map

    env, params = trainer.env, trainer.env_params
    t = min(20, demos.n_steps - 1)
    s = jnp.asarray(demos.states[0, t])
    a = jnp.asarray(demos.actions[0, t])
    state = EnvState(s[:, :2], s[:, 2], s[:, 3], a[:, 1] * 0.0, jnp.asarray(t, jnp.int32))
    gamma = trainer.config.hparams.gamma
    dp = runner.disc_params
    others = trainer.act_fn(runner.params, runner.norm, deterministic=True)
    g_fn = lambda o, u, o2: trainer.reward_g(dp, o, u)  # noqa: E731
    f_fn = lambda o, u, o2: trainer.disc_apply(dp, o, u, o2, gamma)  # noqa: E731
    bounds = (0.0, float(params.world_size), 0.0, float(params.world_size))
    for name, fn in (("g", g_fn), ("f", f_fn)):
        v, w, vals = reward_map(env, params, state, 0, fn, others, key)
        plot_reward_map(
            os.path.join(out, f"reward_map_{name}.png"),
            v,
            w,
            vals,
            pos=np.asarray(state.pos),
            heading=np.asarray(state.heading),
            bounds=bounds,
            focal=0,
            title=f"learned reward {name} for the focal agent",
            label=f"learned {name}",
        )


def summary_markdown(results: dict) -> str:
    """A table laid out like the paper's Tables I and II (one cell: this run's N and demonstrations)."""
    fmt = lambda r: "unknown" if r["mean"] is None else f"{r['mean']:.2f} ± {r['std']:.2f}"  # noqa: E731
    expert_only = results["demos"] is None  # --algo expert: normalised against the scripted controller
    score_header = "episode return" if expert_only else f"{results['demos']} expert trajectories"
    rows = [
        ("Expert", "expert"),
        ("PS-AIRL", "ps_airl"),
        ("Behavioral cloning", "bc"),
        ("Random", "random"),
        ("Scripted centroid", "scripted"),
    ]
    lines = [
        f"# {results['scenario']}: {results['metric'].replace('_', ' ')}",
        "",
        f"| #Agents | Algorithm | {score_header} | normalised |",
        "|---|---|---|---|",
    ]
    expert_known = results.get("expert", {}).get("mean") is not None
    # the ends of the scale, shown where no normalised value is stored
    ends = {"random": "0"} if expert_only else ({"expert": "1", "random": "0"} if expert_known else {})
    for label, k in rows:
        if k in results:
            norm = results.get("normalised", {}).get(k)
            norm_s = f"{norm:.3f}" if norm is not None else ends.get(k, "")
            lines.append(f"| {results['agents']} | {label} | {fmt(results[k])} | {norm_s} |")
    scale = "random 0, scripted controller 1" if expert_only else "random 0, expert 1"
    lines += ["", f"Mean ± std over seeds × episodes; normalised: {scale}."]
    if not expert_only and not expert_known:
        lines.append("The demonstrations carry no expert score, so nothing is normalised.")
    from psairl_jax.exploit import summary_line

    if warn := summary_line(results.get("exploitation")):
        lines += ["", warn]
    lines.append("")
    lines.append("Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in results.get("timings_s", {}).items()))
    return "\n".join(lines) + "\n"
