"""Every shipped setting in one place: PS-AIRL and the rendezvous expert per scenario and N, the
tracks job's settings, the experiments' grid profile and the BC baselines' settings. Each setting
names the measurement that chose it (the details: docs/method.md, docs/results.md).

This room builds configs and runs nothing; `config` (the job), `tracks_pipeline` and the
experiments read it.
"""

from __future__ import annotations

from psairl_jax.engine.config import AIRLConfig, HParams, PPOConfig, TrainConfig, with_budget

# --------------------------------------------------------------------------- budgets (agent-steps)
EXPERT_BUDGET = 2_400_000  # rendezvous PS-PPO expert: trains in a few minutes on 2 CPU cores
# PS-AIRL: the budget of every Table I/II cell and of docs/results.md's main runs
AIRL_BUDGET = {"vicsek": 1_600_000, "rendezvous": 2_400_000}
AGENT_STEPS_PER_ITERATION = 8_000  # envs_for: 8 envs x 100 steps at N = 10, kept as N grows


def envs_for(agents: int) -> int:
    """Parallel envs per iteration: 8 up to N = 10, then fewer so that an iteration stays near
    AGENT_STEPS_PER_ITERATION (N = 15: 5, N = 20: 4, N >= 160: 1) and a fixed budget keeps its number
    of updates (measured: the N = 20 rendezvous expert with 8 envs, 150 iterations, stayed at -162)."""
    return max(1, min(8, round(AGENT_STEPS_PER_ITERATION / 100 / agents)))


def default_expert_config(agents: int, neighbours: int = 10, budget: int | None = None) -> TrainConfig:
    """PS-PPO on the true rendezvous reward, sized to train on 2 CPU cores in a few minutes.

    Each agent trains on its own share of eq. 11 (`reward_split="agent"`): the same objective and
    score as the team reward, but with credit assigned per agent (measured at N = 20: the team
    reward left seeds 2 and 3 at 0.86 and 0.55 of the scripted controller, the shares 0.98 both).
    """
    cfg = TrainConfig(
        scenario="rendezvous",
        n_agents=agents,
        n_neighbours=neighbours,
        env_overrides=(("reward_split", "agent"),),  # per-agent credit (measured at N = 20, above)
        n_envs=envs_for(agents),
        n_steps=100,
        ppo=PPOConfig(n_epochs=4, n_minibatches=4, init_log_std=-1.0),
        hparams=HParams(lr=3e-4, ent_coef=0.0),
    )
    return with_budget(cfg, budget or EXPERT_BUDGET)


def small_swarm_warmup(scenario: str, agents: int) -> int:
    """The shipped `policy_warmup`: 20 iterations for Vicsek below N = 10, else 0 (full steps at once).

    Measured on Table II: at N = 5 full steps collapsed one run in 20 and left the row 0.02-0.03
    below BC, the ramp kept all 20 runs at 0.93 or above, within 0.015 of BC; at N = 10 it cost
    0.01-0.03 (docs/method.md, "The policy ramp below N = 10")."""
    return 20 if scenario == "vicsek" and agents < 10 else 0


def default_airl_config(scenario: str, agents: int, neighbours: int = 10, budget: int | None = None) -> TrainConfig:
    """PS-AIRL defaults per scenario and N (budget in agent-steps; default AIRL_BUDGET).

    PAPER_VARIANT switches off the deviations from the paper (docs/method.md, "Deviations").
    """
    cfg = TrainConfig(
        scenario=scenario,
        n_agents=agents,
        n_neighbours=neighbours,
        n_envs=envs_for(agents),
        n_steps=100,
        # Vicsek N = 20 seeds 1, 2: the censored likelihood with the warm start and freeze 0.995 / 1.00
        action_likelihood="censored",
        ppo=PPOConfig(
            n_epochs=4,
            n_minibatches=4,
            init_log_std=-1.0,
            anneal_lr=True,  # lr 3e-3 decaying linearly to 0 (commit 1bc0b56; lr 1e-3: 0.87 / 0.94 at N = 10)
        ),
        airl=AIRLConfig(
            disc_steps=8,  # 8 discriminator steps per iteration (commit 1bc0b56, benchmarks/train_throughput)
            disc_batch=2048,
            # a 2 x 64 MLP g, not the paper's linear g: linear g stayed at the random score on Vicsek N = 10
            g_hidden=(64, 64),
            bc_warm_start=2000,  # same runs: without warm start and freeze 0.34 / 0.75 (ablations/censored_only)
            policy_freeze=10,  # same runs (ablations/, docs/method.md "BC warm start and a policy freeze")
            policy_warmup=small_swarm_warmup(scenario, agents),
        ),
        hparams=HParams(lr=3e-3, disc_lr=1e-3, ent_coef=0.0),
    )
    return with_budget(cfg, budget or AIRL_BUDGET.get(scenario, AIRL_BUDGET["rendezvous"]))


# The paper's PS-AIRL as published (no BC warm start, the policy trained from the first update, the
# Gaussian density on the unclipped sample): `--config` with {"ps_airl": PAPER_VARIANT} runs it.
PAPER_VARIANT = {"action_likelihood": "gaussian", "bc_warm_start": 0, "policy_freeze": 0, "policy_warmup": 0}

# --------------------------------------------------------------------------- the tracks job
# The tracks job's own PS-AIRL settings on top of default_airl_config (short recordings: a few
# thousand demonstration animal-steps); job.airl_overrides (--config) win over these. A slower
# policy (lr 1e-3, not 3e-3) and a shorter BC warm start (500 Adam steps, not 2000: about 300 epochs
# of 1,600 animal-steps, where 2000 overfit them) measured best in experiments/screens/tracks_screen.py
# on the 8-fish recording (experiments/results/tracks/screen.jsonl; discriminator regularisation was worse).
TRACKS_AIRL_DEFAULTS: dict = {"lr": 1e-3, "bc_warm_start": 500}
# PS-AIRL budget in iterations: the same number of updates whatever the group size; for 8 fish
# about 1M agent-steps, a few minutes on 2 CPU cores
TRACKS_ITERATIONS = 160

# --------------------------------------------------------------------------- BC baselines
# the job's BC (`run --algos bc`): large demonstration sets, so bigger minibatches and fewer epochs
# keep BC to seconds, not minutes; validation on whole held-out episodes
BC_JOB = {"batch_size": 1024, "max_epochs": 60, "patience": 5}
# the tracks job's BC: small tracked data sets (a few thousand transitions), so small minibatches and
# a long patience on its 10 % validation split
BC_TRACKS = {"batch_size": 256, "max_epochs": 400, "patience": 20}
# the experiments' batched BC (common.bc_many, the BC column of Tables I and II, docs/results.md): a
# fixed number of Adam steps so runs on different amounts of data share one program; set with the
# batched grid (commit bd47e61), no screen of the step count is on record
GRID_BC_STEPS = 4000
GRID_BC_BATCH = 256

# --------------------------------------------------------------------------- the experiments' grid profile
PROFILES = ("grid", "pipeline")
# agent-steps per PS-AIRL training in the "grid" profile: about the pipeline default's number of
# iterations at a third of its cost per iteration (measured: the discriminator update dominates an
# iteration, and learning progresses with iterations rather than agent-steps)
GRID_BUDGET = 400_000
GRID_BATCH = 2_000  # agent-steps per iteration the grid profile aims at, whatever N
GRID_DISC_BATCH = 512  # with GRID_BATCH: a third of the pipeline's cost per iteration (measured, above)


def grid_airl_config(scenario: str, n: int, budget: int | None = None, profile: str = "grid") -> TrainConfig:
    """PS-AIRL TrainConfig of the experiments (Tables I and II).

    "pipeline": default_airl_config unchanged (8 envs x 100 steps, discriminator batches of 2048;
    default budget AIRL_BUDGET). "grid": the same networks and optimiser settings with about
    GRID_BATCH agent-steps per iteration (n_envs = max(1, round(GRID_BATCH / (100 N)))) and
    discriminator batches of GRID_DISC_BATCH, default budget GRID_BUDGET agent-steps.
    """
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    if profile == "pipeline":
        return default_airl_config(scenario, n, budget=budget)
    cfg = default_airl_config(scenario, n)
    n_envs = max(1, round(GRID_BATCH / (cfg.n_steps * n)))
    cfg = cfg.with_fields(n_envs=n_envs, disc_batch=GRID_DISC_BATCH)
    return with_budget(cfg, budget or GRID_BUDGET)
