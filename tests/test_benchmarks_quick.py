"""Every benchmark script runs (issue 28 item 5): each `--quick` once, in a subprocess writing its JSON
into a temporary folder, and the JSON has the fields the README tables read (tools/render_docs.py's
renderers and the scripts' own table functions, called here on the output where the README uses them).

Marked slow: each script compiles its training or environment programs (a smoke run is seconds of
arithmetic but 10-60 s of XLA compilation per script on the 2-core machine). The subprocesses run with
JAX_DISABLE_MOST_OPTIMIZATIONS=1, which compiles about a third faster: the numbers are not looked at,
only the files' shape. The peers (pyvicsek, esquilax) are optional: a missing one is a skipped record.
"""

import ast
import functools
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
sys.path.insert(0, str(BENCH))
import bench_io  # noqa: E402

# script: extra arguments of its quick run (each writes JSON to --json PATH)
QUICK = {
    "demos_disk.py": [],
    "env_scaling.py": [],
    "first_run.py": [],
    "penalty_skip.py": [],
    "peer_throughput.py": ["--peer-python", sys.executable, "--peer-script", "{tmp}/peer.py"],
    "iteration_profile.py": ["--plot", "{tmp}/profile.png"],
    "scaling.py": [],
    "sweep_speedup.py": [],
    "thread_policy.py": [],
    "time_to_score.py": [],
    "train_throughput.py": [],
}
NOT_SCRIPTS: set = set()  # files with a __main__ block that are not benchmarks (none today)
# a stand-in for the imitation + SB3 peer (its venv is optional): the line the real one prints
FAKE_PEER = (
    "import sys\n"
    "print(f'N={sys.argv[1]} E={sys.argv[2]}: imitation AIRL 12,345 agent-steps/s over 81920 steps (6.6s); "
    "numpy env+expert alone 99,999 agent-steps/s')\n"
)


def _refuse(token):
    raise ValueError(f"{token} is not JSON")


def run_quick(script: str, tmp_path: Path):
    out = tmp_path / "out.json"
    args = [a.replace("{tmp}", str(tmp_path)) for a in QUICK[script]]
    (tmp_path / "peer.py").write_text(FAKE_PEER)
    env = dict(os.environ, JAX_DISABLE_MOST_OPTIMIZATIONS="1", MPLBACKEND="Agg")
    env.pop("XLA_FLAGS", None)  # a test before this one in the worker may have set it; the scripts record it
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), "--quick", "--json", str(out), *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, f"{script} --quick exited {proc.returncode}: {proc.stderr[-2000:]}"
    return json.loads(out.read_text(), parse_constant=_refuse)  # strict: no NaN / Infinity


@functools.cache
def renderer():
    """tools/render_docs.py, which renders the README tables from the result files."""
    spec = importlib.util.spec_from_file_location("render_docs", ROOT / "tools" / "render_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def has(rec: dict, *fields):
    missing = [f for f in fields if f not in rec]
    assert not missing, f"{rec.get('benchmark', '?')} record lacks {missing}"


MACHINE = ("machine", "cpus", "jax", "load_average", "quick", "date", "total_s")


def check_train_throughput(recs, tmp_path):
    kinds = {}
    for r in recs:
        kinds.setdefault(r["benchmark"], []).append(r)
        has(r, *MACHINE)
        assert r["quick"] is True
    (m,) = kinds["matmul_peak"]
    has(m, "size", "flop_per_s", "xla_flags")
    assert m["flop_per_s"] > 0
    train = {r["algo"]: r for r in kinds["train_throughput"]}
    assert set(train) == {"ppo", "ps-airl"}  # the README's N = 20 target reads both
    for r in train.values():
        has(r, "n_envs", "n_steps", "agent_steps_per_s", "compile_s", "iteration_s", "rollout_s", "disc_s")
        has(r, "ppo_update_s", "flops_fraction", "peak_rss_mb", "update_flops")
        assert r["n_agents"] == 20 and (r["n_envs"], r["n_steps"]) == (1, 16)
        assert r["agent_steps_per_s"] == pytest.approx(320 / r["iteration_s"])  # 1 x 16 x 20 per iteration
        assert 0 < r["flops_fraction"] and r["compile_s"] > 0
    (v,) = kinds["vmap_seeds"]
    has(v, "seeds", "ratio", "cpu_ratio", "agent_steps_per_s")
    assert v["seeds"] == 2 and v["ratio"] > 0
    text, command, _ = renderer().train_throughput({"records": recs})
    assert "| PS-AIRL | 20 | 1 × 16 |" in text and "| PS-PPO | 20 | 1 × 16 |" in text
    assert command == "`python benchmarks/train_throughput.py --quick --json PATH`"


def check_time_to_score(recs, tmp_path):
    (r,) = recs
    has(r, "scenario", "n_agents", "demos", "target", "overrides", "quick", "reached", "agent_steps")
    has(r, "train_wall_s", "compile_s", "min_after_reached", "final_normalised", "curve", "load_average")
    # 2 chunks of 5 iterations of 1 env x 16 steps x 10 agents = 160 agent-steps
    assert [c["agent_steps"] for c in r["curve"]] == [800, 1600]
    assert r["final_normalised"] == r["curve"][-1]["normalised"] and r["demos"] == 5
    text, command, _ = renderer().time_to_score({"records": recs})
    assert text.startswith("| settings |") and "| shipped defaults |" in text
    assert command == "`python benchmarks/time_to_score.py --demos 5 --quick --json PATH`"


def check_scaling(d, tmp_path):
    import scaling

    has(d["meta"], *MACHINE, "command", "load_average_start", "load_average_end")
    ran = [r for r in d["records"] if r.get("agent_steps_per_s")]
    for r in ran:
        has(r, "benchmark", "scenario", "impl", "threads", "n_agents", "n_envs", "peak_rss_bytes")
    assert {r["benchmark"] for r in ran} == {"step_obs", "step_env", "vicsek_dynamics", "train"}
    impls = {r["impl"] for r in d["records"] if r["benchmark"] == "vicsek_dynamics"}
    assert impls == {"psairl_jax", *scaling.PEERS}  # a missing peer is there as a skipped record
    skipped = {r["impl"] for r in d["records"] if r.get("skipped")}
    assert skipped == set(scaling.missing_peers())
    assert not any(r.get("failed") for r in d["records"])
    text, command, _ = renderer().scaling_tables({"scaling": d})
    assert "1 thread: agent-steps/s" in text and command.startswith("`python benchmarks/scaling.py --quick")


def check_thread_policy(d, tmp_path):
    import thread_policy

    has(d["meta"], *MACHINE, "command")
    modes = {r["mode"] for r in d["records"]}
    assert modes == set(thread_policy.MODES)  # every mode ran
    best = {(b["mode"], b["config"]): b["agent_steps_per_s"] for b in d["best"]}
    assert set(best) == {(m, c) for m in thread_policy.MODES for c in thread_policy.QUICK_CONFIGS}
    text, command, _ = renderer().thread_policy_table({"thread_policy": d})
    assert "Vicsek N = 10, 1 env" in text and command.startswith("`python benchmarks/thread_policy.py --quick")


def check_sweep_speedup(r, tmp_path):
    has(r, *MACHINE, "agents", "iterations", "n_envs", "n_steps", "repeats", "configs", "agent_steps_per_config")
    has(r, "workers", "strategy", "batched_s", "sequential_s", "speedup", "speedup_with_compile")
    has(r, "max_score_difference", "vmapped_s", "vmapped_speedup", "vmapped_max_score_difference")
    has(r, "seed_std_of_scores", "device", "cpu_count")
    assert r["agent_steps_per_config"] == r["iterations"] * r["n_envs"] * r["n_steps"] * r["agents"]
    text, command, _ = renderer().sweep_speedup({"runs": [("f", r)]})
    assert "| 1 envs × 16 steps | 2 |" in text
    assert command == "`python benchmarks/sweep_speedup.py --quick --n-envs 1 --n-steps 16`"


def check_env_scaling(recs, tmp_path):
    for r in recs:
        has(r, "benchmark", "scenario", "impl", *MACHINE)
    ran = [r for r in recs if not r.get("skipped")]
    assert {r["benchmark"] for r in ran} == {"step_obs", "vicsek_dynamics", "memory"}
    for r in ran:
        if r["benchmark"] != "memory":
            assert r["agent_steps_per_s"] == pytest.approx(r["n_agents"] * r["n_envs"] * r["steps"] / r["run_s"])


def check_demos_disk(r, tmp_path):
    has(r, *MACHINE, "command", "scenario", "n_agents", "episodes", "steps", "obs_size", "layout", "members")
    has(r, "bytes_v2", "bytes_v3", "ratio", "save_s", "load_v2_s", "load_s", "first_load_s", "rebuild_compile_s")
    assert (r["scenario"], r["n_agents"], r["episodes"], r["steps"], r["quick"]) == ("vicsek", 6, 4, 20, True)
    assert r["bit_identical"] is True and r["layout"] == "rebuilt"
    assert "obs" not in r["members"] and "next_obs" not in r["members"] and "states" in r["members"]
    # version 2 holds obs and next_obs [M, T, N, D] float32 in full, uncompressed
    assert r["bytes_v2"] > 2 * 4 * r["episodes"] * r["steps"] * r["n_agents"] * r["obs_size"] > r["bytes_v3"]
    assert r["ratio"] == pytest.approx(r["bytes_v2"] / r["bytes_v3"])
    assert r["first_load_s"] >= r["load_s"] > 0 and r["rebuild_compile_s"] > 0
    text, command, _ = renderer().demos_disk({"record": r})
    assert f"{r['bytes_v3'] / 1e6:,.1f} MB" in text and command == f"`{r['command']}`"


def check_iteration_profile(d, tmp_path):
    import iteration_profile as ip

    has(d["meta"], *MACHINE, "command", "phases")
    (r,) = d["records"]
    has(r, "iteration_s", "iteration_compile_s", "matmul_flop_per_s", "iteration_flops", "phases", "unaccounted_s")
    assert (r["scenario"], r["n_agents"], r["threads"], r["batch"], r["chunk"]) == ("vicsek", 5, 1, 40, 2)
    assert list(r["phases"]) == list(ip.PHASES)
    for name, ph in r["phases"].items():
        has(ph, "s", "compile_s", "flops", "flop_per_s", "matmul_fraction", "share")
        if name not in ("host", "rollout_other"):
            assert ph["s"] > 0 and ph["flops"] > 0, name
            assert ph["matmul_fraction"] == pytest.approx(ph["flops"] / ph["s"] / r["matmul_flop_per_s"])
    # the device phases and the host, plus what they leave unaccounted, make up the iteration
    total = sum(ph["s"] for ph in r["phases"].values()) + r["unaccounted_s"]
    assert total == pytest.approx(r["iteration_s"])
    assert (tmp_path / "profile.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def check_first_run(d, tmp_path):
    has(d["meta"], *MACHINE, "command")
    cold, warm = d["records"]
    assert (cold["case"], cold["cache"], warm["case"], warm["cache"]) == ("vicsek4", "cold", "vicsek4", "warm")
    for r in (cold, warm):
        has(r, "wall_s", "timings_s", "written_bytes", "cache_bytes", "cache_entries", "normalised")
        assert r["wall_s"] > r["timings_s"]["ps_airl_train"] > 0 and r["written_bytes"] > 0
    # the first run filled the cache; the second read its programs back: it wrote no entry of its own
    # (its compile time is not compared: here it is mostly the BC warm start, run unoptimised)
    assert cold["cache_entries"] > 0 and warm["cache_entries"] == cold["cache_entries"]
    text, command, _ = renderer().first_run({"report": d})
    assert "`--scenario vicsek --agents 4 " in text and command == "`python benchmarks/first_run.py --quick`"


def check_peer_throughput(d, tmp_path):
    has(d["meta"], *MACHINE, "command", "peer_python", "peer_script")
    by = {(r["side"], r["shape"]): r for r in d["records"]}
    assert set(by) == {("peer", "peer"), ("ours", "shipped"), ("ours", "peer_shape")}
    peer = by["peer", "peer"]
    assert (peer["skipped"], peer["agent_steps_per_s"], peer["agent_steps"]) == (None, 12345.0, 81920)
    assert peer["n_agents"] == 6 and peer["n_envs"] == 32
    for shape in ("shipped", "peer_shape"):
        ours = by["ours", shape]
        assert ours["agent_steps_per_s"] > 0
        assert d["ratio_to_peer"][f"ours_{shape}"] == pytest.approx(ours["agent_steps_per_s"] / 12345.0)
    assert (by["ours", "peer_shape"]["disc_steps"], by["ours", "peer_shape"]["disc_batch"]) == (4, 1024)
    text, command, _ = renderer().peer_throughput({"report": d})
    assert "12.3 k" in text and command == "`python benchmarks/peer_throughput.py --quick`"


def check_penalty_skip(d, tmp_path):
    has(d["meta"], *MACHINE, "command")
    (r,) = d["records"]
    assert (r["scenario"], r["n_agents"], r["threads"], r["disc_batch"]) == ("vicsek", 5, 1, 256)
    assert r["on_s"] > 0 and r["off_s"] > 0 and r["saving"] == pytest.approx(1 - r["off_s"] / r["on_s"])
    text, command, _ = renderer().penalty_skip({"report": d})
    assert "| vicsek | 5 | 1 |" in text and command == "`python benchmarks/penalty_skip.py --quick`"


CHECKS = {
    "demos_disk.py": check_demos_disk,
    "penalty_skip.py": check_penalty_skip,
    "first_run.py": check_first_run,
    "peer_throughput.py": check_peer_throughput,
    "env_scaling.py": check_env_scaling,
    "iteration_profile.py": check_iteration_profile,
    "scaling.py": check_scaling,
    "sweep_speedup.py": check_sweep_speedup,
    "thread_policy.py": check_thread_policy,
    "time_to_score.py": check_time_to_score,
    "train_throughput.py": check_train_throughput,
}


def test_every_benchmark_script_has_a_quick_run_here():
    """A script (a file with a __main__ block) added to benchmarks/ without a quick run here fails."""
    scripts = set()
    for path in BENCH.glob("*.py"):
        tree = ast.parse(path.read_text())
        if any(isinstance(n, ast.If) and "__main__" in ast.unparse(n.test) for n in tree.body):
            scripts.add(path.name)
    assert scripts - NOT_SCRIPTS == set(QUICK) == set(CHECKS)
    for name in QUICK:
        assert '"--quick"' in (BENCH / name).read_text(), name


def test_run_info_takes_a_callers_own_field_over_its_default():
    # train_throughput passed load_average itself: dict(load_average=..., **extra) raised TypeError
    info = bench_io.run_info(True, 0.0, load_average=123.5, command="x")
    assert info["load_average"] == 123.5 and info["command"] == "x" and info["quick"] is True
    assert list(info)[-1] == "total_s" and info["total_s"] > 0  # seconds since perf_counter() = 0
    assert bench_io.run_info(False, 0.0)["load_average"] >= 0.0  # its own, where the caller gives none


@pytest.mark.parametrize(
    "args, message",
    [
        (["--threads", "3"], "--threads must list values from 1, 2, got '3'"),
        (["--sizes", "5,x"], "--sizes takes comma-separated integers, got '5,x'"),
        (["--sizes", "0"], "--sizes must list positive integers, got '0'"),
        (["--scenarios", "tracks"], "--scenarios must list values from vicsek, rendezvous, got 'tracks'"),
    ],
)
def test_iteration_profile_refuses_bad_flags_in_one_line(args, message, tmp_path):
    out = tmp_path / "p.json"
    proc = subprocess.run(
        [sys.executable, str(BENCH / "iteration_profile.py"), *args, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (proc.returncode, proc.stderr) == (2, f"iteration_profile.py: {message}\n")
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(QUICK))
def test_quick_run_writes_the_fields_the_tables_read(script, tmp_path):
    CHECKS[script](run_quick(script, tmp_path), tmp_path)
