"""Shared pieces of the experiment scripts: batched training, batched scoring, result files.

Batched training. `train_many` trains B runs of one static configuration by the project's one
training dispatcher (`psairl_jax.engine.runs.train_runs`: on a CPU every run by the one host loop,
`loop.train_run`, spread over worker processes on its cores; on an accelerator one vmapped program).

Demonstrations of different sizes share one program: each run samples its expert rows (for the
discriminator and the BC warm start) from the first `n_valid` rows of one shared `Expert`
(`Expert.with_rows`), `n_valid` being a per-run (traced) count. Demonstrations are collected
once with the largest M and the smaller sets are the first episodes, so the first M * T * N rows
of the flattened array are exactly the flattened first M episodes.

Axes: B runs, M episodes, T time, N agents, D observation features, J episodes per evaluation.
"""

from __future__ import annotations

import dataclasses  # noqa: F401  (reward_transfer.py reads common.dataclasses)
import json
import os
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.cli import Parser, UsageError  # noqa: F401  (re-exported: the scripts read common.Parser)
from psairl_jax.defaults import (  # noqa: F401  (re-exported: the grid profile, read by the scripts as common.*)
    GRID_BATCH,
    GRID_BUDGET,
    GRID_DISC_BATCH,
    PROFILES,
)
from psairl_jax.defaults import GRID_BC_BATCH as BC_BATCH
from psairl_jax.defaults import GRID_BC_STEPS as BC_STEPS
from psairl_jax.defaults import grid_airl_config as airl_config  # noqa: F401  (the scripts' common.airl_config)
from psairl_jax.engine.loop import chunk_length
from psairl_jax.engine.program import Expert, Trainer, expert_from_demos
from psairl_jax.io import atomic_write, write_json
from psairl_jax.rollout import from_env_action, score_episodes


# --------------------------------------------------------------------------- training
def prefix_expert(demos, env_params) -> Expert:
    """Expert transitions of all of `demos`; `Expert.with_rows` restricts a run to a prefix."""
    return expert_from_demos(demos, env_params)


def rows_of(n_episodes: int, n_steps: int, n_agents: int) -> int:
    return n_episodes * n_steps * n_agents


def log_to_stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def stack_trees(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def index_tree(tree, i: int):
    return jax.tree.map(lambda x: x[i], tree)


def train_many(
    trainer: Trainer,
    keys,
    expert=None,
    n_valid=None,
    *,
    log=log_to_stderr,
    desc="train",
    target_chunks: int = 5,
    disc_params=None,
    check_finite: bool = True,
    strategy: str | None = None,
    pool=None,
):
    """Train B = len(keys) runs of trainer.config by the one dispatcher, `engine.runs.train_runs`
    (strategy "sequential", "workers" or "vmap"; None: its choice, each run alone by the one host
    loop on a CPU, vmapped on an accelerator). pool: a `workers.Pool` kept open by the caller.

    keys [B] typed keys; expert: Expert (shared by all runs; n_valid [B] int32 per run) or
    None for PPO on the environment's reward. disc_params (leading [B] axis), when given, replace
    the initial discriminator parameters (a learned-reward trainer keeps its reward there).
    Returns (runners with a leading [B] axis, metrics
    {name: numpy [B, n_iterations]}, timings {compile_s, run_s, cpu_s, wall_s, strategy, workers}).
    check_finite: a diverged run raises loop.DivergenceError naming it.
    """
    from psairl_jax.engine.runs import Run, hp_dict, stack_outputs, stack_runners, to_host, train_runs

    cfg = trainer.config
    b = len(keys)
    hp = hp_dict(cfg.hparams)
    key_data = np.asarray(jax.random.key_data(keys))
    disc = None if disc_params is None else to_host(disc_params)
    runs = [
        Run(
            key_data[i],
            hp,
            None if expert is None or n_valid is None else int(n_valid[i]),
            None if disc is None else jax.tree.map(lambda x, i=i: x[i], disc),
        )
        for i in range(b)
    ]
    log(f"[{desc}] {b} runs x {cfg.n_iterations} iterations of {cfg.agent_steps_per_iteration} agent-steps")
    c0 = time.process_time()
    outs, info = train_runs(
        trainer,
        runs,
        expert,
        strategy=strategy,
        chunk=chunk_length(cfg.n_iterations, target_chunks),
        keep_runner=True,
        guard=check_finite,
        pool=pool,
        devices=jax.devices()[:1],
        log=log,
        desc=desc,
    )
    timings = {
        "compile_s": info["compile_s"],
        "run_s": info["wall_s"] - info["compile_s"],
        "cpu_s": time.process_time() - c0,
        "wall_s": info["wall_s"],
        "strategy": info["strategy"],
        "workers": info["workers"],
    }
    return stack_runners(outs), stack_outputs(outs, "metrics"), timings


# --------------------------------------------------------------------------- scoring
def score_many(env, env_params, act_of, params_batch, keys, n_episodes: int):
    """Scores [B, J] of B policies: act_of(params) -> ActFn, params_batch with a leading [B] axis."""

    def one(p, k):
        return score_episodes(env, env_params, act_of(p), k, n_episodes)

    return np.asarray(jax.jit(jax.vmap(one))(params_batch, keys), dtype=np.float64)


def score_runners(
    trainer: Trainer, runners, keys, n_episodes: int, env=None, env_params=None, deterministic: bool = False
):
    """Scores [B, J] of the trained policies in `runners` (leading [B] axis) on env (default: the trainer's)."""
    env = trainer.env if env is None else env
    env_params = trainer.env_params if env_params is None else env_params
    act_of = lambda pn: trainer.act_fn(pn[0], pn[1], deterministic)  # noqa: E731
    return score_many(env, env_params, act_of, (runners.params, runners.norm), keys, n_episodes)


def score_fn(env, env_params, act, keys, n_episodes: int):
    """Scores [S, J] of one ActFn over S seeds of J episodes."""
    f = jax.jit(jax.vmap(lambda k: score_episodes(env, env_params, act, k, n_episodes)))
    return np.asarray(f(keys), dtype=np.float64)


def summarise(scores) -> dict:
    """scores [S, J] -> mean and std over the S seed means, episode-level std, seed means."""
    s = np.asarray(scores, dtype=np.float64)
    seed_means = s.mean(axis=1)
    return {
        "mean": float(seed_means.mean()),
        "std": float(seed_means.std()),
        "std_episodes": float(s.std()),
        "seed_means": [float(x) for x in seed_means],
    }


def normalised(score: float, random: float, expert: float) -> float:
    gap = expert - random
    return float((score - random) / gap) if abs(gap) > 1e-12 else float("nan")


# --------------------------------------------------------------------------- files
def atomic_json(path: str, obj) -> None:
    """Strict JSON (non-finite floats as null), written atomically (psairl_jax.io, as every result file)."""
    write_json(path, obj, indent=1)


def atomic_text(path: str, text: str) -> None:
    atomic_write(path, text)


def read_json(path: str, default):
    if not os.path.exists(path):
        return default
    with open(path) as f:
        return json.load(f)


def fmt_pm(mean: float, std: float, digits: int = 2) -> str:
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


class Clock:
    """Wall and process CPU time since creation (CPU time sums every thread)."""

    def __init__(self):
        self.t0, self.c0 = time.perf_counter(), time.process_time()

    def wall(self) -> float:
        return time.perf_counter() - self.t0

    def cpu(self) -> float:
        return time.process_time() - self.c0

    def as_dict(self) -> dict:
        return {"wall_s": round(self.wall(), 1), "cpu_s": round(self.cpu(), 1)}


def parse_int_list(name: str, text: str, minimum: int = 1) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--{name} must be a comma-separated list of integers, got {text!r}") from None
    if not vals or any(v < minimum for v in vals):
        raise ValueError(f"--{name} needs integers >= {minimum}, got {text!r}")
    return sorted(set(vals))


# --------------------------------------------------------------------------- trained models
class Models(NamedTuple):
    """What acting and the learned reward need from trained runners (leading [B] axis)."""

    params: dict
    norm: object
    disc_params: object


def models_of(runners) -> Models:
    return Models(runners.params, runners.norm, runners.disc_params)


def save_models(path: str, models: Models) -> None:
    """Write the leaves of `models` to an .npz file atomically (a few hundred kB per run)."""
    leaves = jax.tree.leaves(models)
    atomic_write(path, lambda f: np.savez(f, *[np.asarray(x) for x in leaves]))


def load_models(path: str, trainer: Trainer, n_runs: int) -> Models | None:
    """Models saved by `save_models` for `n_runs` runs of `trainer`'s config, or None if absent/mismatched."""
    if not os.path.exists(path):
        return None
    template = jax.eval_shape(trainer.init, jax.random.key(0))
    tmpl = Models(template.params, template.norm, template.disc_params)
    leaves, treedef = jax.tree.flatten(tmpl)
    with np.load(path) as z:
        arrays = [z[f"arr_{i}"] for i in range(len(z.files))]
    if len(arrays) != len(leaves) or any(a.shape != (n_runs, *t.shape) for a, t in zip(arrays, leaves, strict=True)):
        return None
    return jax.tree.unflatten(treedef, [jnp.asarray(a) for a in arrays])


# --------------------------------------------------------------------------- PPO on a learned reward
# the library's (`python -m psairl_jax.run --reward-from` trains the same way), re-exported for the scripts
from psairl_jax.reward_from import (  # noqa: E402, F401
    VICSEK_RETRAIN,
    VICSEK_RETRAIN_BUDGET,
    learned_reward,
    learned_reward_trainer,
    retrain_config,
    reward_params,
)


# --------------------------------------------------------------------------- experts, demonstrations, PS-AIRL models
def expert_for(scenario: str, n: int, cache: str, expert_budget: int | None, env, env_params, log=log_to_stderr):
    """(ActFn, source): the Vicsek rule expert, or the rendezvous PS-PPO expert trained once per N and
    cached in `cache` by pipeline.get_expert (its directory name carries N and the iteration count)."""
    from psairl_jax.evaluate import expert_act
    from psairl_jax.pipeline import JobConfig, default_expert_config, get_expert

    if scenario != "rendezvous":
        return expert_act(env, env_params), "rule"
    job = JobConfig(scenario="rendezvous", agents=n, seed=0, expert_budget=expert_budget)
    ecfg = default_expert_config(n, budget=expert_budget)
    where = os.path.join(cache, f"expert_rendezvous_N{n}_it{ecfg.n_iterations}")
    _, act = get_expert(job, cache, where, False, log)
    return act, "expert"


def demos_for(env, env_params, act, n_episodes: int, *, expert_score=None, source="expert"):
    """The expert's demonstrations for this N: always the same key, so the first M episodes of
    any longer collection are the same M episodes."""
    from psairl_jax.pipeline import collect_demos

    key = jax.random.key(1000 + env.n_agents)
    return collect_demos(env, env_params, act, key, n_episodes, seed=0, score=expert_score, source=source)


# TrainConfig fields added after results were first keyed by config_digest, with the value that is
# the behaviour from before they existed: at that value a field is left out of the digest, so adding
# an option does not make every finished cell and cached model look stale
ADDED_FIELDS_AT_OLD_BEHAVIOUR = {"adam_through_freeze": False}


def config_digest(cfg) -> str:
    """8 hex digits identifying a TrainConfig (its JSON form, ADDED_FIELDS_AT_OLD_BEHAVIOUR left out
    where they hold that value)."""
    import hashlib

    d = {
        k: v
        for k, v in cfg.to_dict().items()
        if not (k in ADDED_FIELDS_AT_OLD_BEHAVIOUR and v == ADDED_FIELDS_AT_OLD_BEHAVIOUR[k])
    }
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:8]


def demos_digest(demos, m: int) -> str:
    """8 hex digits identifying the first m episodes of a Demonstrations (their actions and states),
    so that models learned from another expert's demonstrations are never taken from the cache."""
    import hashlib

    h = hashlib.sha1()
    for x in (demos.actions[:m], demos.states[:m]):
        h.update(np.ascontiguousarray(np.asarray(x)).tobytes())
    return h.hexdigest()[:8]


def model_path(cache: str, scenario: str, n: int, m: int, cfg, seeds: int, demos, first: int = 0) -> str:
    """Cache file of the PS-AIRL models of one (scenario, N, M, seeds first..first+seeds-1), training
    config and demonstration set (its first M episodes)."""
    digest = config_digest(cfg)
    tag = f"seeds{seeds}" if first == 0 else f"seeds{first}to{first + seeds - 1}"
    return os.path.join(
        cache, f"airl_{scenario}_N{n}_M{m}_it{cfg.n_iterations}_{tag}_{digest}_{demos_digest(demos, m)}.npz"
    )


# --------------------------------------------------------------------------- the experiments' PS-AIRL config


def load_cached_models(cache: str, cfg, n: int, m: int, seeds: int, trainer, demos, first: int = 0):
    """Cached models of seeds first..first+seeds-1: from a file of exactly those seeds or, from seed 0,
    of more (sliced)."""
    import glob

    exact = model_path(cache, cfg.scenario, n, m, cfg, seeds, demos, first)
    got = load_models(exact, trainer, seeds)
    if got is not None or first:
        return got
    head, tail = exact.split(f"_seeds{seeds}_")
    for path in sorted(glob.glob(f"{head}_seeds*_{tail}")):
        more = int(path[len(head) + len("_seeds") :].split("_")[0])
        if more > seeds:
            got = load_models(path, trainer, more)
            if got is not None:
                return jax.tree.map(lambda x: x[:seeds], got)
    return None


def train_key(seed: int):
    return jax.random.fold_in(jax.random.key(seed), 1)


def airl_models(
    trainer: Trainer,
    demos,
    ms: list[int],
    seeds: int,
    cache: str | None,
    *,
    log=log_to_stderr,
    desc="ps-airl",
    first: int = 0,
) -> tuple[dict, dict]:
    """`_airl_models` under the inter-process lock of this config's models in `cache`: invocations
    side by side train each model once, the later ones wait (a line says for whom) and load it."""
    if not cache:
        return _airl_models(trainer, demos, ms, seeds, cache, log=log, desc=desc, first=first)
    from psairl_jax.cache import entry_lock

    cfg = trainer.config
    group = os.path.join(cache, f"airl_{cfg.scenario}_N{cfg.n_agents}_{config_digest(cfg)}")
    with entry_lock(group, f"the PS-AIRL models of {desc}", log):
        return _airl_models(trainer, demos, ms, seeds, cache, log=log, desc=desc, first=first)


def _airl_models(
    trainer: Trainer,
    demos,
    ms: list[int],
    seeds: int,
    cache: str | None,
    *,
    log=log_to_stderr,
    desc="ps-airl",
    first: int = 0,
) -> tuple[dict, dict]:
    """{M: Models [seeds]} of PS-AIRL trained on the first M episodes of `demos`, seeds
    first..first+seeds-1.

    Models found in `cache` (same scenario, N, M, iteration count and seeds) are loaded; the rest are
    trained in one program (every M x seed) and saved there. Returns (models, timings).
    """
    cfg, n = trainer.config, trainer.config.n_agents
    out, todo = {}, []
    for m in ms:
        got = load_cached_models(cache, cfg, n, m, seeds, trainer, demos, first) if cache else None
        if got is not None:
            out[m] = got
        else:
            todo.append(m)
    timings = {"loaded": sorted(out), "trained": todo}
    if todo:
        runs = [(m, s) for m in todo for s in range(first, first + seeds)]
        expert = prefix_expert(demos, trainer.env_params)
        keys = jnp.stack([train_key(s) for _, s in runs])
        n_valid = np.array([rows_of(m, demos.n_steps, n) for m, _ in runs], np.int32)
        runners, _, tm = train_many(trainer, keys, expert, n_valid, log=log, desc=desc)
        timings.update(tm)
        models = models_of(runners)
        for i, m in enumerate(todo):
            out[m] = jax.tree.map(lambda x, i=i: x[i * seeds : (i + 1) * seeds], models)
            if cache:
                save_models(model_path(cache, cfg.scenario, n, m, cfg, seeds, demos, first), out[m])
    return out, timings


# --------------------------------------------------------------------------- behavioural cloning, batched


def bc_many(
    keys,
    demos,
    env_params,
    n_valid,
    hidden=(64, 64),
    *,
    steps: int = BC_STEPS,
    batch: int = BC_BATCH,
    lr: float = 1e-3,
    init_log_std: float = -0.5,
    likelihood: str = "censored",
    log=log_to_stderr,
    desc="bc",
):
    """Behavioural cloning of B runs in one program: policy params with a leading [B] axis.

    `bc.clone_steps` (the BC of the warm start: maximum likelihood of the expert's normalised actions
    under the PolicyNet, Adam 1e-3, minibatches of 256 drawn with replacement) for a fixed number of
    steps, vmapped, so runs on different amounts of data (run b uses the first n_valid[b] rows of the
    flattened demonstrations) share one program. `likelihood` is the PS-AIRL policy's action
    likelihood (`TrainConfig.action_likelihood`); under "censored" the expert actions are clipped
    into [-1, 1] first. Returns (params [B], final loss [B]: the mean of the last 100 steps).
    """
    from psairl_jax.bc import clone_steps
    from psairl_jax.networks import PolicyNet

    obs, actions, _ = demos.flat()
    obs = jnp.asarray(obs)
    u = from_env_action(jnp.asarray(actions), env_params)
    if likelihood == "censored":
        u = jnp.clip(u, -1.0, 1.0)
    policy = PolicyNet(tuple(hidden), 2, init_log_std)

    def one(params, key, count, obs, u):
        kw = {"steps": steps, "batch": batch, "lr": lr, "likelihood": likelihood, "n_rows": count}
        params, losses = clone_steps(params, policy.apply, obs, u, key, **kw)
        return params, losses[-100:].mean()

    @jax.jit
    def run(keys, counts, obs, u):  # the data are arguments, not constants baked into the program
        k_init = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
        params = jax.lax.map(lambda k: policy.init(k, obs[:1]), k_init)  # unbatched QR (see module doc)
        return jax.vmap(one, in_axes=(0, 0, 0, None, None))(params, keys, counts, obs, u)

    clock = Clock()
    params, final_loss = run(keys, jnp.asarray(n_valid, jnp.int32), obs, u)
    jax.block_until_ready(final_loss)
    loss = np.asarray(final_loss).round(3)
    log(f"[{desc}] {len(keys)} runs x {steps} steps in {clock.wall():.0f} s; final loss {loss}")
    return params, np.asarray(final_loss)
