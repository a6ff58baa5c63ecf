"""benchmarks/scaling.py and train_throughput.py: the training measurements' configuration (bounded
demonstrations, minibatch sizes, the training density) and the PS-AIRL target's verdict, on
hand-computed values (no jax program is compiled)."""

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import scaling  # noqa: E402
import train_throughput as tt  # noqa: E402


@pytest.mark.parametrize(
    "n, rows, expected",
    [
        (10, None, (10, 300)),  # 20,000 // 10 = 2,000 episodes, capped at 10, full length
        (1000, None, (10, 300)),  # unbounded: the pipeline's full episodes (3 M transitions)
        (10, 200_000, (10, 300)),  # 10 x 300 x 10 = 30,000 rows: under the bound, full length
        (100, 200_000, (10, 200)),  # 200,000 // (10 x 100)
        (1000, 200_000, (10, 20)),
        (10_000, 200_000, (2, 10)),  # at least 2 episodes; 200,000 // (2 x 10,000)
        (100_000, 200_000, (2, 1)),  # never below one step
    ],
)
def test_demonstrations_are_bounded_to_about_the_requested_rows(n, rows, expected):
    episodes, steps = tt.demo_shape(n, 300, rows)
    assert (episodes, steps) == expected
    if rows is not None and steps > 1:
        assert episodes * steps * n <= rows


def test_minibatches_of_about_the_requested_rows_and_the_training_density():
    # N = 10,000, E = 1, T = 8: 80,000 rows / 10,240 = 7.8 -> 8 minibatches of 10,000 rows
    cfg = tt.make_config("ps-airl", 10_000, 1, 8, density=10.0, minibatch_rows=10_240)
    assert cfg.ppo.n_minibatches == 8 and cfg.batch_size // cfg.ppo.n_minibatches == 10_000
    assert dict(cfg.env_overrides)["world_size"] == pytest.approx(math.sqrt(1000.0))  # 10 agents per unit area
    # a small batch keeps the 4 minibatches of the default (8 x 128 = 1,024 rows: 0.1 -> at least 4)
    assert tt.make_config("ppo", 8, 1, 128, minibatch_rows=10_240).ppo.n_minibatches == 4
    # train_throughput's own default: 4 minibatches, 20 agents per unit area
    cfg = tt.make_config("ps-airl", 1000, 1, 64)
    assert cfg.ppo.n_minibatches == 4 and dict(cfg.env_overrides)["world_size"] == pytest.approx(math.sqrt(50.0))


@pytest.mark.parametrize(
    "batch, expected",
    [(40_960, 4), (51_200, 5), (80_000, 8), (64_000, 8), (1_024, 4)],  # 64,000: 6 does not divide, 5 gives 12,800
)
def test_minibatch_counts_divide_the_batch_nearest_the_requested_size(batch, expected):
    m = tt.split(batch, 10_240)
    assert m == expected and batch % m == 0


def _airl(rate, peak_gib):
    return dict(
        benchmark="train",
        algo="ps-airl",
        impl="psairl_jax",
        scenario="vicsek",
        n_agents=10_000,
        n_envs=1,
        threads=1,
        agent_steps_per_s=rate,
        peak_rss_bytes=int(peak_gib * 2**30),
    )


@pytest.mark.parametrize(
    "rate, peak, verdict",
    [(56_000, 1.7, "met"), (49_000, 1.7, "missed"), (56_000, 4.2, "missed"), (50_000, 4.0, "met")],
)
def test_the_ps_airl_target_needs_both_the_rate_and_the_memory_bound(rate, peak, verdict):
    rows = [t for t in scaling.targets([_airl(rate, peak)]) if t[0].startswith("PS-AIRL training at N = 10,000")]
    assert len(rows) == 1
    assert rows[0][2] == verdict
    assert f"{peak:.1f} GiB" in rows[0][1]


def test_the_ps_airl_target_without_a_record_is_missed_and_says_not_measured():
    (row,) = [t for t in scaling.targets([]) if t[0].startswith("PS-AIRL")]
    assert row[1:] == ("not measured", "missed")
