"""The package's import graph has no circle: a room imports only rooms below it."""

import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "psairl_jax"


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """{module: psairl_jax modules it imports (at any depth of the file, lazy imports included)}."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in modules and t != name}
        graph[name] = deps - {n for n in deps if name.startswith(n + ".") or n == "psairl_jax"}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(n):
        state[n] = "open"
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == "open":
                return stack[stack.index(m) :] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = "done"
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_find_cycle_reports_a_circle_and_accepts_a_tree():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_two_modules_of_the_package_import_each_other_even_through_others():
    graph = import_graph()
    assert "psairl_jax.engine.program" in graph and "psairl_jax.networks" in graph["psairl_jax.engine.program"]
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


# the rooms above the engine: the jobs, the commands and what only they use
ABOVE_THE_ENGINE = ("pipeline", "run", "sweep", "tracks_pipeline", "config", "defaults", "cli", "plots", "reward_from")


def test_the_engine_imports_no_room_above_it_and_every_job_trains_through_its_one_dispatcher():
    graph = import_graph()
    engine = {m: deps for m, deps in graph.items() if m.startswith("psairl_jax.engine")}
    assert "psairl_jax.engine.runs" in engine
    for module, deps in engine.items():
        upward = sorted(d for d in deps if d.split(".")[1] in ABOVE_THE_ENGINE)
        assert not upward, f"{module} imports {upward}"
    # run (through pipeline), the tracks job and the sweep train by engine.runs (fit or train_runs)
    for job in ("psairl_jax.pipeline", "psairl_jax.tracks_pipeline", "psairl_jax.sweep.program"):
        assert "psairl_jax.engine.runs" in graph[job], job
    common = (PACKAGE.parent / "experiments" / "common.py").read_text()
    assert "from psairl_jax.engine.runs import" in common  # the experiments' train_many


def test_no_module_imports_a_private_name_of_another():
    private = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("psairl_jax"):
                private += [
                    f"{_module_name(path)}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert not private, private
