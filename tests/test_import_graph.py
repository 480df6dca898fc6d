"""The package's import graph, read from the source with ``ast`` (imports inside functions
count): no cycle between modules, and each layer imports only the layers below it."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "gpcbf_gym"

#: Top-level parts of the package from which the env layer must import nothing.
ABOVE_ENVS = ("wrappers", "baselines", "methods", "episode", "bench", "training", "cli", "command_line", "replay")


def _module_name(path: Path) -> str:
    parts = ("gpcbf_gym",) + path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """module → the package modules it imports (anywhere in its source)."""
    modules = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # `from pkg import sub` imports the module pkg.sub where it is one
                targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in modules else stem for a in node.names]
            for t in targets:
                while t and t not in modules:  # `import gpcbf_gym.a.b` -> the deepest package module
                    t = t.rpartition(".")[0]
                if t and t != name:
                    graph[name].add(t)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_the_module_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 50 and "gpcbf_gym.envs.nav_env" in graph
    # the reader sees relative, absolute and in-function imports
    assert "gpcbf_gym.filters.compose" in graph["gpcbf_gym.wrappers.filter_wrapper"]
    assert "gpcbf_gym.training.policies" in graph["gpcbf_gym.policies.registry"]
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_a_cycle_is_found_when_there_is_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("layer,forbidden", [
    ("gpcbf_gym.envs", ABOVE_ENVS + ("mapping", "reachability", "filters", "barriers", "certified")),
    ("gpcbf_gym.worlds", ABOVE_ENVS + ("envs", "mapping", "reachability", "filters", "barriers")),
    ("gpcbf_gym.mapping", ABOVE_ENVS),
    ("gpcbf_gym.reachability", ABOVE_ENVS),
    ("gpcbf_gym.filters", ABOVE_ENVS),
    ("gpcbf_gym.wrappers", ("methods", "episode", "bench", "training", "cli", "replay")),
    ("gpcbf_gym.baselines", ("methods", "episode", "bench", "training", "cli", "replay")),
    ("gpcbf_gym.methods", ("episode", "bench", "training", "cli", "replay")),
])
def test_layers_import_downward_only(layer, forbidden):
    graph = import_graph()
    bad = sorted(
        f"{m} -> {t}" for m, targets in graph.items() if m == layer or m.startswith(layer + ".")
        for t in targets if (t.split(".") + [""])[1] in forbidden
    )
    assert not bad, bad
