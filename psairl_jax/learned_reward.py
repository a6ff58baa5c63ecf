"""The frozen learned reward that PS-PPO trains on (`--reward-from`, the experiments), and the checks
both kinds of `--reward-from` source share (`reward_from`: simulated runs; `tracks_reward_from`: tracks
runs). REWARD names the part of the discriminator used: g, not f (reward_from's docstring says why).
"""

from __future__ import annotations

import functools
import json
import os

import jax
import jax.numpy as jnp

from psairl_jax.errors import UsageError

REWARD = "g"  # which learned reward the command trains on


def reward_params(disc_params, scale, shaping) -> dict:
    return {"disc": disc_params, "scale": jnp.asarray(scale, jnp.float32), "shaping": jnp.asarray(shaping, jnp.float32)}


def learned_reward(airl_trainer, rp: dict, obs, u, next_obs):
    """scale * (g(o, a) + shaping * (gamma h(o') - h(o))) for obs [B, D], u [B, 2], next_obs [B, D] -> [B]."""
    gamma = airl_trainer.config.hparams.gamma
    g = airl_trainer.reward_g(rp["disc"], obs, u)
    f = airl_trainer.disc_apply(rp["disc"], obs, u, next_obs, gamma)
    return rp["scale"] * (g + rp["shaping"] * (f - g))


def learned_reward_trainer(config, airl_trainer):
    """PS-PPO (config.algo "ppo") on a frozen learned reward of `airl_trainer`'s discriminator.

    The reward's parameters ride in `RunnerState.disc_params` (see `Trainer`'s `reward_fn`) as
    {"disc": discriminator params, "scale": [], "shaping": []}:
        r = scale * (g(o, a) + shaping * (gamma h(o') - h(o)))
    so shaping 0 trains on g alone and 1 on f, and runs with different learned rewards (seeds, g or
    f) share one vmapped program. The environment stays the original scenario, for scoring.
    """
    from psairl_jax.train import Trainer

    # a partial of a module-level function, not a lambda: the trainer pickles, so worker processes get it
    return Trainer(config, reward_fn=functools.partial(learned_reward, airl_trainer))


def g_scale(airl_trainer, disc_params, obs, u) -> float:
    """1 / std of g over the demonstrations' rows (obs [R, D], u [R, 2])."""
    g = jax.jit(airl_trainer.reward_g)(disc_params, jnp.asarray(obs), jnp.asarray(u))
    return 1.0 / (float(jnp.std(g)) + 1e-8)


def check_budget_and_resume(cfg, max_iterations: int, out: str, resume: bool, now: dict) -> None:
    """UsageError for a PS-PPO config of more than max_iterations iterations, or for a --resume of `out`
    whose config.json was written with other settings (`now`: {name: value} of its reward_from part)
    or another PS-PPO config."""
    if cfg.n_iterations > max_iterations:
        raise UsageError(f"the budget asks for {cfg.n_iterations} iterations, more than {max_iterations}")
    path = os.path.join(out, "config.json")
    if not (resume and os.path.isfile(path)):
        return
    try:
        with open(path, encoding="utf-8") as f:
            saved = json.load(f)
        settings, ppo = saved["reward_from"], saved["ppo"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        why = type(e).__name__
        raise UsageError(f"cannot resume {out}: its config.json is not a --reward-from run's ({why})") from None
    differ = sorted(k for k in now if settings.get(k) != now[k])
    if differ or ppo != json.loads(json.dumps(cfg.to_dict())):
        detail = ", ".join(f"{k} {settings.get(k)!r} -> {now[k]!r}" for k in differ) or "the training settings"
        raise UsageError(f"cannot resume {out} with different settings ({detail}); rerun with the original flags")
