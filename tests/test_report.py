"""tools/render_docs.py: the tables of README.md, docs/ and benchmarks/README.md are what the committed
result files render (CI fails on a stale table), and the rendering itself on small hand-made inputs with
hand-computed markdown."""

import importlib.util
import json
import os
import re
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("render_docs", ROOT / "tools" / "render_docs.py")
report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(report)

# --- the committed tree ----------------------------------------------------------------------------------


def test_the_documents_with_tables_are_the_readme_docs_and_the_benchmarks_readme():
    assert sorted(report.DOCS) == [
        "CONTRIBUTING.md",
        "README.md",
        "benchmarks/README.md",
        "docs/method.md",
        "docs/results.md",
        "docs/reward.md",
        "docs/sweeps.md",
        "docs/tracks.md",
    ]


@pytest.mark.parametrize("readme", report.DOCS)
def test_every_readme_table_is_what_its_result_files_render(readme):
    text = (ROOT / readme).read_text(encoding="utf-8")
    new, changed, problems = report.update(text, readme, warn=lambda msg: None)
    assert not problems, problems
    assert not changed, f"{readme}: tables {changed} differ from their result files; run python tools/render_docs.py"
    assert new == text


def test_every_table_names_its_command_machine_and_date():
    warnings = []
    for name in report.TABLES:
        caption = report.render(name, warn=warnings.append).rstrip("\n").rsplit("\n", 1)[1]
        if caption.startswith("Files:"):  # a summary of other tables: theirs name them
            continue
        assert caption.startswith("Command: ") and "Machine: not recorded" not in caption, (name, caption)
        assert "Date: not recorded" not in caption, (name, caption)
    assert not warnings, warnings  # a re-run file: record its date and machine (PINNED, or a `date` field)


def test_check_exits_1_and_names_the_stale_table_and_the_write_mode_repairs_it(tmp_path, monkeypatch, capsys):
    # the result files through links; the documents copies, benchmarks/README.md a stale one
    (tmp_path / "experiments").symlink_to(ROOT / "experiments")
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "results").symlink_to(ROOT / "benchmarks" / "results")
    for doc in report.DOCS:
        (tmp_path / doc).parent.mkdir(exist_ok=True)
        shutil.copyfile(ROOT / doc, tmp_path / doc)
    bench = tmp_path / "benchmarks" / "README.md"
    good = bench.read_text(encoding="utf-8")
    # the PS-AIRL N = 20 row of the training-speed table, whatever its measured rate, made wrong
    stale = re.sub(
        r"\| PS-AIRL \| 20 \| 16 × 128 \| [\d.]+ k \|", "| PS-AIRL | 20 | 16 × 128 | 999.0 k |", good, count=1
    )
    assert stale != good
    bench.write_text(stale, encoding="utf-8")
    monkeypatch.setattr(report, "ROOT", str(tmp_path))
    assert report.main(["--check"]) == 1
    err = capsys.readouterr().err
    assert [line for line in err.splitlines() if "differs" in line] == [
        "benchmarks/README.md: table 'train_throughput' differs from what its result files give "
        "(python tools/render_docs.py rewrites it):"
    ]
    row = re.search(r"\| PS-AIRL \| 20 \| 16 × 128 \| [\d.]+ k \|", good).group(0)
    assert "+" + row in err and "-| PS-AIRL | 20 | 16 × 128 | 999.0 k |" in err
    assert bench.read_text(encoding="utf-8") == stale  # --check writes nothing
    assert report.main([]) == 0 and bench.read_text(encoding="utf-8") == good
    assert report.main(["--check"]) == 0
    for doc in report.DOCS:
        assert (tmp_path / doc).read_text(encoding="utf-8") == (ROOT / doc).read_text(encoding="utf-8")


def test_markers_that_name_no_table_or_are_missing_are_reported():
    text = "a\n<!-- report:nonsense -->\nx\n<!-- /report:nonsense -->\n"
    out, changed, problems = report.update(text, report.RES, warn=lambda msg: None)
    assert out == text and changed == []
    assert problems[0] == "docs/results.md: no table 'nonsense' belongs here (TABLES in tools/render_docs.py)"
    assert {p.split("'")[1] for p in problems[1:]} == {n for n, t in report.TABLES.items() if t[0] == report.RES}
    # a table of another document is refused here, and left as it is
    text = "<!-- report:scaling -->\nold\n<!-- /report:scaling -->\n"
    out, changed, problems = report.update(text, report.R, warn=lambda msg: None)
    assert out == text and changed == [] and "README.md: no table 'scaling' belongs here" in problems[0]


# --- reading and formatting ------------------------------------------------------------------------------


def test_load_is_strict_json_and_reads_json_lines(tmp_path):
    (tmp_path / "a.json").write_text('{"x": NaN}')
    (tmp_path / "b.jsonl").write_text('{"x": 1}\n\n{"x": null}\n')
    with pytest.raises(ValueError, match="NaN is not JSON"):
        report.load(str(tmp_path / "a.json"))
    assert report.load(str(tmp_path / "b.jsonl")) == [{"x": 1}, {"x": None}]


def test_numbers_and_tables():
    assert report.pm(-24.1289, 9.8991) == "−24.13 ± 9.90" and report.pm(0.4091, None, 3) == "0.409"
    assert report.span([0.9601, 0.988, 0.97]) == "0.960–0.988" and report.span([1.0, 1.0001]) == "1.000"
    assert report.md_table(["a", "b"], [[1, "x"]], "rl") == "| a | b |\n|---:|---|\n| 1 | x |"
    assert report.seed_grid({20: {1: 1.0}, 10: {0: 0.95, 1: 0.9}}, {"w": {10: "a", 20: "b"}}) == (
        "| N | seed 0 | seed 1 | min | w |\n"
        "|---:|---:|---:|---:|---:|\n"
        "| 10 | 0.950 | 0.900 | **0.900** | a |\n"
        "| 20 | - | 1.000 | **1.000** | b |"
    )


def test_run_command_names_the_flags_that_differ_from_the_defaults():
    job = {
        "scenario": "vicsek",
        "agents": 10,
        "neighbours": 10,
        "demos": 50,
        "seed": 3,
        "algos": ["ps-airl"],
        "budget": 200000,
        "airl_overrides": {"bc_warm_start": 0},
    }
    assert report.run_command(job, {}) == (
        "python -m psairl_jax.run --scenario vicsek --demos 50 --seed 3 --algos ps-airl --budget 200000 --config C"
    )
    assert report.run_command(job, {"agents": "N", "seed": "S"}) == (
        "python -m psairl_jax.run --scenario vicsek --agents N --demos 50 --seed S --algos ps-airl --budget 200000 "
        "--config C"
    )
    with pytest.raises(ValueError, match="different commands"):
        report.one_command(
            [("a", {"config": {"job": job}}), ("b", {"config": {"job": {**job, "demos": 80}}})],
            {"agents": "N", "seed": "S"},
        )


# --- render functions on hand-made result files ----------------------------------------------------------


def run_result(agents, seed, norm, overrides=None):
    job = {
        "scenario": "vicsek",
        "agents": agents,
        "seed": seed,
        "algos": ["ps-airl"],
        "airl_overrides": overrides or {},
    }
    return {"agents": agents, "seed": seed, "normalised": {"ps_airl": norm}, "config": {"job": job}}


def test_vicsek_seeds():
    runs = [("f", run_result(10, 1, 0.85)), ("f", run_result(10, 0, 0.9514)), ("f", run_result(20, 0, 1.0))]
    text, command, machine = report.vicsek_seeds({"runs": runs})
    assert text == (
        "| N | seed 0 | seed 1 | min |\n|---:|---:|---:|---:|\n| 10 | 0.951 | 0.850 | **0.850** |\n"
        "| 20 | 1.000 | - | **1.000** |\n\nTarget (≥ 0.9 on every seed): missed (lowest 0.850)."
    )
    assert command == "`python -m psairl_jax.run --scenario vicsek --agents N --seed S --algos ps-airl`"
    assert machine is None
    runs = [("f", run_result(10, s, 0.95, {"policy_freeze": 10})) for s in (0, 1)]
    text, command, _ = report.vicsek_seeds({"runs": runs})
    assert text.endswith('met (lowest 0.950). The file C: `{"ps_airl": {"policy_freeze": 10}}`.')
    assert command.endswith("--algos ps-airl --config C`")


def test_main_results():
    ref = lambda m, s: {"mean": m, "std": s}
    rdv = {
        "agents": 10,
        "demos": 100,
        "seed": 0,
        "expert": ref(-20, 1),
        "ps_airl": ref(-30, 2),
        "bc": ref(-40, 3),
        "random": ref(-220, 4),
        "scripted": ref(-10, 0.5),
        "normalised": {"ps_airl": 0.95, "bc": None},
        "timings_s": {"expert": 100.4, "ps_airl_train": 200.6, "ps_airl_compile": 50.2, "bc": 80, "total": 500},
        "config": {"job": {"scenario": "rendezvous", "eval_seeds": 5, "eval_episodes": 10}},
    }
    vic = {
        **rdv,
        "scripted": None,
        "agents": 20,
        "expert": ref(296, 1),
        "random": ref(85, 2),
        "ps_airl": ref(290, 3),
        "bc": ref(294, 4),
        "normalised": {"ps_airl": 0.97156, "bc": 0.99052},
        "timings_s": {"expert": 0.0, "ps_airl_train": 150, "ps_airl_compile": 36, "bc": 62, "total": 240.5},
        "config": {"job": {"scenario": "vicsek", "agents": 20, "eval_seeds": 5, "eval_episodes": 10}},
    }
    text, command, machine = report.main_results({"rendezvous": rdv, "vicsek": vic})
    assert text == (
        "`python -m psairl_jax.run --scenario rendezvous` (N = 10, 100 demonstrations, seed 0): **500 s wall** in "
        "all (expert 100 s, PS-AIRL 201 s of which 50 s compile, BC 80 s; evaluations and demonstrations the rest)."
        "\n\n| Algorithm | episode return (5 seeds × 10 episodes) | normalised |\n|---|---|---|\n"
        "| Expert (PS-PPO, stochastic) | −20.00 ± 1.00 | 1 |\n| PS-AIRL | −30.00 ± 2.00 | **0.950** |\n"
        "| Behavioural cloning | −40.00 ± 3.00 | n/a |\n| Random | −220.00 ± 4.00 | 0 |\n"
        "| Scripted centroid | −10.00 ± 0.50 |  |\n\n"
        "The expert normalised between random (0) and the scripted controller (1): 0.952.\n\n"
        "`python -m psairl_jax.run --scenario vicsek --agents 20` (N = 20, 100 demonstrations, seed 0): "
        "**240 s wall** in all (PS-AIRL 150 s of which 36 s compile, BC 62 s; evaluations and demonstrations the "
        "rest).\n\n| Algorithm | episode order parameter (5 seeds × 10 episodes) | normalised |\n|---|---|---|\n"
        "| Expert (rule) | 296.00 ± 1.00 | 1 |\n| PS-AIRL | 290.00 ± 3.00 | **0.972** |\n"
        "| Behavioural cloning | 294.00 ± 4.00 | 0.991 |\n| Random | 85.00 ± 2.00 | 0 |"
    )
    assert command == "as stated above each table" and machine is None


def test_reward_transfer():
    cell = lambda m, s, n=None: {"mean": m, "std": s} | ({} if n is None else {"normalised": n})
    row = {
        "agents": 50,
        "density_factor": 2,
        "expert": cell(291.19, 1.29),
        "random": cell(37.74, 0.41),
        "ps_airl_transferred": cell(221.87, 56.39, 0.7265),
        "bc_transferred": cell(230.34, 29.48, 0.759),
        "ppo_on_learned_g": cell(207.91, 16.28, 0.6714) | {"seed_means": [37.74, 291.19, 164.465]},
        "retrain_budget": 1600000,
        "timings": {"wall_s": 400.4, "cpu_s": 120.6},
    }
    doc = {"settings": {"train_agents": 10, "demos": 100, "seeds": 5}, "rows": [row]}
    text, command, _ = report.reward_transfer({"transfer": doc})
    assert text == (
        "| N | density × | expert | random | PS-AIRL transferred | BC transferred | PS-PPO on the learned reward "
        "| PS-PPO per seed |\n"
        "|---:|---:|---|---|---|---|---|---|\n"
        "| 50 | 2 | 291.19 ± 1.29 | 37.74 ± 0.41 | 0.73 (221.87 ± 56.39) | 0.76 (230.34 ± 29.48) | "
        "0.67 (207.91 ± 16.28) | 0.00 / 1.00 / 0.50 |\n\n"
        "Learned at N = 10 from 100 demonstrations, 5 seeds; re-training budget 1,600,000 agent-steps. The rows' "
        "timings add up to 400 s wall (121 s CPU) at density × 2."
    )
    assert command == "`python experiments/reward_transfer.py --eval-agents 50 --densities 2`"


def test_table2_and_its_wall_times():
    def cell(n, algo, m, mean, std, norm, seeds):
        return {
            "scenario": "vicsek",
            "agents": n,
            "demos": m,
            "algo": algo,
            "mean": mean,
            "std": std,
            "normalised": norm,
            "seed_means": seeds,
            "seeds": 2,
            "settings": {"profile": "pipeline"},
        }

    cells = [
        cell(5, "expert", None, 300.0, 1.0, 1.0, [299, 301]),
        cell(5, "random", None, 100.0, 0.5, 0.0, [100, 100]),
        cell(5, "ps-airl", 100, 290.0, 2.0, 0.95, [280, 300]),
        cell(5, "bc", 100, 295.0, 3.0, 0.975, [295, 295]),
    ]
    row = (
        "| N | expert | random | PS-AIRL (M = 100) | normalised | seeds (normalised) | BC | normalised |\n"
        "|---:|---|---|---|---|---|---|---|\n"
        "| 5 | 300.00 ± 1.00 | 100.00 ± 0.50 | 290.00 ± 2.00 | **0.950** | 0.900, 1.000 | 295.00 ± 3.00 | 0.975 |"
        "\n\n"
    )
    two = {
        "a_vicsek_N5": {},
        "a_this_invocation": {"wall_s": 1955.5, "cpu_s": 645.4},
        "b_vicsek_N10": {},
        "b_this_invocation": {"wall_s": 1620.2, "cpu_s": 546.0},
    }
    text, command, _ = report.table2({"cells": cells, "timings": two})
    assert text == row + (
        "Wall time: the 2 processes took 1,956 s (N = 5; 645 s CPU) and 1,620 s (N = 10; 546 s CPU) "
        "side by side, 1,191 CPU-s in all."
    )
    assert command == (
        "`python experiments/paper_tables.py --scenarios vicsek --profile pipeline --demos 100 "
        "--seeds 2 --agents 5`, in the processes above"
    )
    # one invocation (the batching engine's workers): its own wording, and no "processes above"
    one = {"vicsek_N5": {}, "vicsek_N20": {}, "this_invocation": {"wall_s": 3001.4, "cpu_s": 800.0}}
    text, command, _ = report.table2({"cells": cells, "timings": one})
    assert text == row + (
        "Wall time: 3,001 s in one process (N = 5, 20) on the batching engine's worker processes; "
        "800 CPU-s in the main process (the workers' not counted)."
    )
    assert command.endswith("--seeds 2 --agents 5`")
    # Table I renders the rendezvous cells of its own file the same way
    rdv = [dict(c, scenario="rendezvous") for c in cells]
    text, command, _ = report.table1({"cells": rdv, "timings": one})
    assert text.startswith(row) and "--scenarios rendezvous" in command
    # a grid run with --set names it in its command
    warm = [dict(c, settings={"profile": "pipeline", "overrides": {"policy_warmup": 20}}) for c in cells]
    _, command, _ = report.table2({"cells": warm, "timings": one})
    assert command.endswith("--seeds 2 --agents 5 --set policy_warmup=20`")


def test_time_to_score_and_sweep_speedup():
    rec = {
        "scenario": "vicsek",
        "n_agents": 10,
        "demos": 50,
        "target": 0.9,
        "reached": False,
        "agent_steps": 80000,
        "train_wall_s": 30.44,
        "compile_s": 10.5,
        "overrides": {"policy_freeze": 20},
        "quick": False,
        "curve": [{"agent_steps": 40000, "normalised": 0.5}, {"agent_steps": 80000, "normalised": 0.8549}],
    }
    held = {**rec, "overrides": {}, "reached": True, "min_after_reached": 0.8812, "final_normalised": 0.9549}
    text, command, _ = report.time_to_score({"records": [held, rec]})
    assert text == (
        "| settings | reached | agent-steps to the target | wall s | of which compile s | lowest after | final |\n"
        "|---|---|---:|---:|---:|---:|---:|\n"
        "| shipped defaults | yes | **80,000** | 30 | 10 | 0.88 | 0.95 |\n"
        "| `--set policy_freeze=20` | no | — | — | 10 | — | — |\n\n"
        "vicsek, N = 10, 50 demonstrations, target 0.9; normalised score every 40 k agent-steps:\n"
        "- shipped defaults: 0.50, 0.85.\n- `--set policy_freeze=20`: 0.50, 0.85."
    )
    assert command == (
        "`python benchmarks/time_to_score.py --demos 50 --json PATH`; "
        "`python benchmarks/time_to_score.py --demos 50 --set policy_freeze=20 --json PATH`"
    )
    run = {
        "quick": True,
        "agents": 10,
        "iterations": 2,
        "n_envs": 8,
        "n_steps": 100,
        "repeats": 1,
        "configs": 16,
        "agent_steps_per_config": 16000,
        "strategy": "processes",
        "workers": 2,
        "batched_s": 12.34,
        "sequential_s": 25.72,
        "speedup": 2.0843,
        "speedup_with_compile": 1.051,
        "max_score_difference": 0.0,
        "vmapped_s": 46.28,
        "vmapped_speedup": 0.5558,
        "vmapped_max_score_difference": 3.971,
        "seed_std_of_scores": 2.345,
        "device": "1 x cpu",
        "cpu_count": 2,
        "jax": "0.10.2",
        "load_average": 7.25,
    }
    text, command, machine = report.sweep_speedup({"runs": [("f", run), ("g", {**run, "quick": False, "n_envs": 2})]})
    row = "| 16 | 16,000 | 2 processes | 12.3 | 25.7 | **2.08×** | **1.05×** | 0.00 | 46.3 (0.56×) | 3.97 | 2.35 |"
    assert text.splitlines()[2:] == [f"| 8 envs × 100 steps {row}", f"| 2 envs × 100 steps {row}"]
    assert command == (
        "`python benchmarks/sweep_speedup.py --quick`; "
        "`python benchmarks/sweep_speedup.py --iterations 2 --n-envs 2 --repeats 1`"
    )
    assert machine == "1 x cpu, 2 CPUs, jax 0.10.2, load average 7.2 at the end"


# --- captions: command, machine, date ---------------------------------------------------------------------


@pytest.fixture
def one_table(tmp_path, monkeypatch):
    """A table `t` in README.md rendered from tmp_path/r.json, whose render names a command and a machine."""
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"x": 1.5}))
    fn = lambda docs: (f"x = {docs['doc']['x']}", "`cmd`", "box, 2 CPUs")
    monkeypatch.setattr(report, "TABLES", {"t": (report.R, {"doc": str(path)}, fn)})
    monkeypatch.setattr(
        report, "PINNED", {"t": (report.digest([os.path.relpath(path, report.ROOT)]), "2026-01-02", "the lab machine")}
    )
    return path


def test_the_caption_takes_date_and_machine_from_the_pin_while_the_file_is_unchanged(one_table):
    warnings = []
    assert report.render("t", warnings.append) == (
        "x = 1.5\n\nCommand: `cmd`. Machine: box, 2 CPUs (recorded); the lab machine. Date: 2026-01-02 (not "
        f"recorded in the files: the day they were committed). Files: `{one_table}`.\n"
    )
    assert warnings == []


def test_a_changed_file_says_not_recorded_and_asks_for_a_pin_unless_it_records_its_date(one_table):
    one_table.write_text(json.dumps({"x": 2.5}))
    warnings = []
    assert report.render("t", warnings.append) == (
        f"x = 2.5\n\nCommand: `cmd`. Machine: box, 2 CPUs (recorded). Date: not recorded. Files: `{one_table}`.\n"
    )
    assert len(warnings) == 1 and 'PINNED["t"] = ("' in warnings[0]
    one_table.write_text(json.dumps({"x": 2.5, "meta": {"date": "2027-03-04"}}))
    assert "Date: 2027-03-04. Files" in report.render("t", lambda msg: None)


def test_a_grid_written_by_several_runs_of_its_groups_sums_every_run_whose_cells_stand():
    timings = {
        "this_invocation": {"wall_s": 9.0, "cpu_s": 1.0},  # a later invocation that ran little
        "vicsek_N5": {"total": {"wall_s": 2304.5}, "demos_run": [50, 150]},
        "vicsek_N10": {"total": {"wall_s": 606.3}, "demos_run": [50, 80, 100, 150]},
        "earlier": {"vicsek_N5": [{"total": {"wall_s": 300.2}, "demos_run": [100]}]},
    }
    assert report.group_runs(timings) == [(5, 300.2, [100]), (5, 2304.5, [50, 150]), (10, 606.3, [50, 80, 100, 150])]
    assert report.wall_line(timings) == (
        "Wall time, one (scenario, N) group after another on the batching engine's worker processes: "
        "N = 5 (M = 100) 300 s; N = 5 (M = 50, 150) 2,304 s; N = 10 (M = 50, 80, 100, 150) 606 s; 3,211 s in all."
    )


# --- the tables added with docs/ --------------------------------------------------------------------------


def grid_cell(scenario, n, m, algo, mean, norm=None, seeds=5):
    return {
        "scenario": scenario,
        "agents": n,
        "demos": m,
        "algo": algo,
        "mean": mean,
        "normalised": norm,
        "seeds": seeds,
    }


def test_paper_headline_ranges_the_shares_of_the_expert_over_the_grid_beside_the_papers():
    table1 = [
        grid_cell("rendezvous", 5, None, "expert", -20.0),
        grid_cell("rendezvous", 5, 50, "ps-airl", -25.0, 0.97),
        grid_cell("rendezvous", 5, 50, "bc", -40.0, 0.9),
    ]
    table2 = [
        grid_cell("vicsek", 10, None, "expert", 300.0),
        grid_cell("vicsek", 10, 100, "ps-airl", 291.0, 0.955),
        grid_cell("vicsek", 10, 100, "bc", 270.0, 0.8),
        grid_cell("vicsek", 20, None, "expert", 296.0),
        grid_cell("vicsek", 20, 150, "ps-airl", 296.0, 1.0),
        grid_cell("vicsek", 20, 150, "bc", 281.2, 0.93),
    ]
    text, command, machine = report.paper_headline({"table1": table1, "table2": table2})
    # paper: rendezvous N = 5, M = 50: 38.86 / 56.78 = 0.684, 38.86 / 78.83 = 0.493; Vicsek N = 10, M = 100:
    # 263.01 / 293.53 = 0.896, 236.59 / 293.53 = 0.806; N = 20, M = 150: 262.77 / 288.42 = 0.911, 243.62 / 288.42
    # = 0.845. Ours: 20 / 25, 20 / 40; 291 / 300, 270 / 300; 296 / 296, 281.2 / 296
    assert text.split("\n\n")[0] == (
        "|  | learner | paper: share of the expert's score | ours: share of the expert's score | ours: normalised |\n"
        "|---|---|---:|---:|---:|\n"
        "| Table I (rendezvous) | PS-AIRL | 0.68 | **0.80** | 0.970 |\n"
        "| Table I (rendezvous) | BC | 0.49 | **0.50** | 0.900 |\n"
        "| Table II (Vicsek) | PS-AIRL | 0.90–0.91 | **0.97–1.00** | 0.955–1.000 |\n"
        "| Table II (Vicsek) | BC | 0.81–0.84 | **0.90–0.95** | 0.800–0.930 |"
    )
    assert text.split("\n\n")[1].startswith(
        "Ranges over the cells of Table I (N = 5 × M = 50, 5 seeds per cell); Table II (N = 10, 20 × M = 100, 150, "
        "5 seeds per cell), with the shipped defaults."
    )
    assert command is None and machine is None


def test_policy_step_screen_groups_the_seeds_of_each_setting_and_n():
    row = lambda n, seed, o, w, f, low: {  # noqa: E731
        "n": n,
        "seed": seed,
        "overrides": o,
        "warm": w,
        "final": f,
        "min_order_after_freeze": low,
    }
    gentle = {"policy_warmup": 20, "bc_warm_start": 5000}
    rows = [
        row(10, 1, {}, 0.7948, 0.9911, 0.5739),
        row(10, 0, {}, 0.7909, 0.9752, 0.3893),
        row(10, 0, gentle, 0.98, 0.96, 0.84),
        row(10, 1, gentle, 0.97, 0.971, 0.805),
    ]
    text, command, machine = report.policy_step_screen({"rows": rows})
    assert text == (
        "| settings | N | warm start (seeds 0–1) | final (seeds 0–1) | lowest rollout order after the freeze |\n"
        "|---|---:|---|---|---|\n"
        "| shipped defaults | 10 | 0.79 / 0.79 | 0.98 / 0.99 | 0.39 / 0.57 |\n"
        "| `bc_warm_start=5000`, `policy_warmup=20` | 10 | 0.98 / 0.97 | 0.96 / 0.97 | 0.84 / 0.81 |"
    )
    assert command == (
        "`python experiments/screens/policy_step_screen.py --agents N --seeds 0,1 --out FILE`; "
        "`python experiments/screens/policy_step_screen.py --agents N --seeds 0,1 --set bc_warm_start=5000 "
        "--set policy_warmup=20 --out FILE`"
    )
    assert machine is None


def test_reward_recovery_and_the_tracks_screen(tmp_path, monkeypatch):
    scored = lambda x: {"normalised": x}  # noqa: E731
    row = {
        "scenario": "vicsek",
        "agents": 10,
        "demos": 150,
        "seeds": 2,
        "ps_airl": scored(0.9812),
        "retrain": {"budget": 3200000, "g": scored(0.8749), "f": scored(0.8851)},
    }
    text, command, _ = report.reward_recovery({"rows": [row]})
    assert text.splitlines()[2] == "| vicsek | 10 | 150 | 2 | 0.98 | **0.87** | **0.89** | 3,200,000 |"
    assert (
        command
        == "`python experiments/reward_recovery.py --out experiments/results/reward_recovery --profile pipeline`"
    )
    seed = lambda d, t: {
        "mean_normalised_distance": {"ps_airl": d, "bc": 0.9, "vicsek": 1.0},
        "turning_side_accuracy": {"ps_airl": t, "bc": 0.56},
    }  # noqa: E731,E501
    screen = {
        "recording": "fish8",
        "setting": "lr",
        "overrides": {"lr": 0.001},
        "per_seed": [seed(0.7, 0.5), seed(0.8, 0.6)],
    }
    path = tmp_path / report.TRACKS_SCREEN
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(screen) + "\n")
    monkeypatch.setattr(report, "ROOT", str(tmp_path))
    text, command, _ = report.tracks_screen_table({"rows": [screen]})
    assert (
        text.splitlines()[2]
        == '| fish8 | lr `{"lr": 0.001}` | 2 | 0.750 (0.700, 0.800) | 0.900 | 1.000 | 0.550 | 0.560 |'
    )
    assert command.startswith("`python experiments/screens/tracks_screen.py --recording fish8 --seeds 2 --out ")


def test_script_loads_a_module_from_its_file_and_leaves_sys_path_as_it_was(tmp_path, monkeypatch):
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "sibling_for_render_test.py").write_text("VALUE = 41\n")
    (tmp_path / "lib" / "main_for_render_test.py").write_text(
        "from sibling_for_render_test import VALUE\nX = VALUE + 1\n"
    )
    monkeypatch.setattr(report, "ROOT", str(tmp_path))
    before = list(sys.path)
    try:
        module = report.script("lib/main_for_render_test.py")
        assert module.X == 42 and sys.path == before
        assert report.script("lib/main_for_render_test.py") is module  # loaded once
    finally:
        for name in ("main_for_render_test", "sibling_for_render_test"):
            sys.modules.pop(name, None)


def test_ablations_sit_beside_the_shipped_run_of_their_n_and_seed():
    def run(n, seed, norm, overrides, likelihood="censored", warm=2000, freeze=10):
        r = run_result(n, seed, norm, overrides)
        r["config"]["ps_airl"] = {"action_likelihood": likelihood, "bc_warm_start": warm, "policy_freeze": freeze}
        return r

    shipped = {"action_likelihood": "censored"}
    docs = {
        "runs": [("x/ablations/gauss/a.json", run(20, 1, 0.99551, {"action_likelihood": "gaussian"}, "gaussian"))],
        "shipped": [
            ("x/seeds/b.json", run(20, 1, 0.9949, shipped)),
            ("x/seeds/c.json", run(20, 2, 1.0, shipped)),  # no ablation at seed 2: left out
        ],
    }
    text, command, machine = report.ablations(docs)
    assert text == (
        "| N | seed | run | likelihood | BC warm start | freeze | the file C | PS-AIRL normalised |\n"
        "|---:|---:|---|---|---:|---:|---|---|\n"
        '| 20 | 1 | shipped defaults | censored | 2000 | 10 | `{"action_likelihood": "censored"}` | **0.995** |\n'
        '| 20 | 1 | `gauss/` | gaussian | 2000 | 10 | `{"action_likelihood": "gaussian"}` | **0.996** |'
    )
    assert command == "`python -m psairl_jax.run --scenario vicsek --agents N --seed S --algos ps-airl --config C`"
    assert machine is None


def test_grid_runs_name_the_first_unfrozen_and_the_largest_step():
    def run(overrides, kls, score, norm):
        its = [{"iteration": i + 1, "approx_kl": kl} for i, kl in enumerate(kls)]
        return {
            "agents": 5,
            "demos": 150,
            "seed": 1,
            "overrides": overrides,
            "policy_freeze": 2,
            "score": score,
            "normalised": norm,
            "iterations": its,
        }

    runs = [
        ("b", run({"policy_warmup": 20}, [0.0, 0.0, 0.01, 0.094, 0.05], 284.3, 0.9481)),
        ("a", run({}, [0, 0, 49.68, 0.4], 106.84, -0.0767)),
    ]
    text, command, _ = report.grid_runs({"runs": runs})
    assert text.splitlines()[2:] == [
        "| 5 | 150 | 1 | no `--set` | 49.68 | 49.68 (iteration 3) | 106.84 | **−0.077** |",
        "| 5 | 150 | 1 | `policy_warmup=20` | 0.01 | 0.09 (iteration 4) | 284.30 | **0.948** |",
    ]
    assert command == (
        "`python experiments/screens/grid_run_metrics.py --agents N --demos M --seed S --out FILE` with no `--set`, "
        "`--set policy_warmup=20`"
    )
