"""`python -m psairl_jax.sweep`: hyperparameter sweeps as jitted, vmapped, sharded programs.

    python -m psairl_jax.sweep --scenario vicsek --agents 10 \\
        --grid ppo.lr=1e-4,3e-4,1e-3 --grid airl.disc_lr=1e-4,3e-4 --seeds 8 --out runs/sweep
    python -m psairl_jax.sweep --scenario vicsek --grid ppo.lr=1e-4,1e-2 --grid airl.disc_lr=1e-5,1e-3 \\
        --random 32 --seeds 4 --out runs/random_sweep
    python -m psairl_jax.sweep --scenario rendezvous --demos-file runs/rdv/demos.npz --grid n_envs=4,8 ...

Every combination of the `--grid` values (or `--random K` samples, log-uniform between the smallest
and largest value given for each field) is trained for every seed. Traced fields (the `HParams`
leaves: lr, clip_eps, ent_coef, vf_coef, vf_clip, gamma, lam, max_grad_norm, disc_lr,
grad_penalty, reward_scale; prefixes `ppo.` and `airl.` are accepted and dropped) become a batch
of runs over configurations x seeds. On one CPU device the batch goes to the batching engine
(`psairl_jax.engine.runs`: each run by the one host loop with the single-run program, spread over worker
processes, one per core; measured faster there, benchmarks/sweep_speedup.py); with several devices
or on an accelerator the whole training is one `jax.jit(jax.vmap(Trainer.run))` program, followed
by a vmapped evaluation of the final policies. Each run starts as `run` starts
it, `Trainer.init` with the expert (the BC warm start of `bc_warm_start` steps included), run by
run on its own device by a single-device program (`BatchedStart`), so a sweep's run and a `run`
with the same configuration and key start from the same policy. Fields that
change shapes or loop counts (n_envs, n_steps, n_epochs, n_minibatches, disc_steps, disc_batch,
hidden, g_hidden, h_hidden, agents, neighbours) are grouped: one compiled set of programs per
distinct combination. Widths are written `64x64` (`linear` for an empty g_hidden).

Devices (the vmapped strategy): the batch axis is sharded over `jax.devices()` with a one-axis `Mesh` and
`NamedSharding(mesh, PartitionSpec("batch"))`; the batch is padded to a multiple of the device
count (the padding runs are dropped) and the expert data is replicated. The device count changes
results only through the float reduction order of the batched training and evaluation: the trained
parameters agree to about 1e-6 (relative), while the scores of a few stochastic 300-step episodes
of a warm-started (aligning) swarm can differ by about as much as between seeds. Memory: the memory
of one run is estimated from the batch sizes, checked against XLA's `compiled.memory_analysis()`,
and the batch is split into chunks that fit `--max-memory-gb` (default: half the available RAM, or
80 % of the accelerators' memory); chunks reuse the programs.

Multi-host: start the same command on every host with `--distributed`, which calls
`jax.distributed.initialize(...)` before any backend starts, with `--coordinator HOST:PORT
--num-processes P --process-id I` when given (else JAX's cluster auto-detection: SLURM, Open MPI,
Kubernetes, Cloud TPU). `jax.devices()` then lists every host's devices and the mesh spans them
all; each process supplies only its own shards (`jax.make_array_from_callback`), results are
gathered with `multihost_utils.process_allgather`, and only process 0 writes the output directory.
`--max-memory-gb` is then per host.

Output in --out: results.jsonl (one line per configuration x seed: config, seed, score,
normalised, curve), leaderboard.md (mean ± std over seeds, best first), sweep.png (learning
curves of the best configurations), best_config.json (accepted by `python -m psairl_jax.run
--config`) and sweep.json (references, groups, timings). Bad input gets one sentence and exit
status 2 before anything compiles.

Modules: grid (fields, values, configurations, groups), program (the vmapped, sharded, chunked
training and evaluation), plan (flags, validation, references and expert), report (rows,
leaderboard, output files), command (`main`); this package re-exports their public names.
"""

from psairl_jax.engine.vmapped import chunking, default_memory_budget, estimate_run_bytes
from psairl_jax.errors import EXIT_BAD_INPUT
from psairl_jax.sweep.command import main, run_plan
from psairl_jax.sweep.grid import (
    ALIASES,
    DISC_ONLY,
    INT_FIELDS,
    NOT_SWEPT,
    PREFIXES,
    STATIC_FIELDS,
    WIDTH_FIELDS,
    ZERO_OK,
    SweepError,
    describe,
    expand,
    group_configs,
    parse_grid,
    run_budget,
    stack_hparams,
    static_key,
    train_config,
)
from psairl_jax.sweep.plan import EVAL_MODES, SCENARIOS, Plan, build_parser, plan_from_args, references_and_expert
from psairl_jax.sweep.program import Pieces, make_program, run_keys, summarise_metrics, train_group
from psairl_jax.sweep.report import best_config_json, leaderboard_markdown, leaderboard_rows, result_row, write_outputs

__all__ = [
    "ALIASES",
    "DISC_ONLY",
    "EVAL_MODES",
    "EXIT_BAD_INPUT",
    "INT_FIELDS",
    "NOT_SWEPT",
    "PREFIXES",
    "SCENARIOS",
    "STATIC_FIELDS",
    "WIDTH_FIELDS",
    "ZERO_OK",
    "Pieces",
    "Plan",
    "SweepError",
    "best_config_json",
    "build_parser",
    "chunking",
    "default_memory_budget",
    "describe",
    "estimate_run_bytes",
    "expand",
    "group_configs",
    "leaderboard_markdown",
    "leaderboard_rows",
    "main",
    "make_program",
    "parse_grid",
    "plan_from_args",
    "references_and_expert",
    "result_row",
    "run_budget",
    "run_keys",
    "run_plan",
    "stack_hparams",
    "static_key",
    "summarise_metrics",
    "train_config",
    "train_group",
    "write_outputs",
]
