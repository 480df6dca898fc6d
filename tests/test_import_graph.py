"""The package's import graph, read from the source with ``ast`` (imports inside functions
count): no cycle between modules, every module in one layer of :data:`LAYERS`, and each module
importing only from its own layer or the layers below it (docs/design.md, "Layers")."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "gpcbf_gym"

#: The package's layers, bottom to top. An entry names a package (with everything under it) or a
#: module; a module belongs to its longest entry, and ``gpcbf_gym`` is the package root's
#: ``__init__`` alone. A module may import from its own layer and the layers below, never above.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("gpcbf_gym._checks", "gpcbf_gym._extras", "gpcbf_gym._compile_cache", "gpcbf_gym.grid2d", "gpcbf_gym.dynamics"),  # leaf helpers, the robot
    ("gpcbf_gym.worlds",),
    ("gpcbf_gym.footprint",),  # the robot's shape: its clearance in a world, the filter's bound
    ("gpcbf_gym.envs", "gpcbf_gym.registration"),  # the Gymnasium envs (ROS 2 backend included), their ids
    ("gpcbf_gym.mapping",),
    ("gpcbf_gym.reachability",),
    ("gpcbf_gym.barriers", "gpcbf_gym.certified"),
    ("gpcbf_gym.filters",),
    ("gpcbf_gym.planning",),
    ("gpcbf_gym.policies",),  # every policy a run can drive with, learned ones included, and their registry
    ("gpcbf_gym.wrappers",),
    ("gpcbf_gym.baselines",),
    ("gpcbf_gym.methods",),
    ("gpcbf_gym.episode",),
    ("gpcbf_gym.bench",),
    ("gpcbf_gym.training",),  # the trainer (train, safe_rl); it evaluates through the episode loop
    ("gpcbf_gym.replay",),
    ("gpcbf_gym",),  # the package root: envs registered, the public names re-exported
    ("gpcbf_gym.cli",),
)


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
    assert "gpcbf_gym.policies.learned" in graph["gpcbf_gym.policies.registry"]
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_a_cycle_is_found_when_there_is_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def layer_of(module: str) -> int | None:
    """The index in :data:`LAYERS` of ``module``'s longest entry (None: in no layer)."""
    best, best_len = None, -1
    for index, entries in enumerate(LAYERS):
        for entry in entries:
            inside = module == entry or (entry != "gpcbf_gym" and module.startswith(entry + "."))
            if inside and len(entry) > best_len:
                best, best_len = index, len(entry)
    return best


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """``"module -> target"`` for every import of a higher layer than the importer's."""
    bad = []
    for m in sorted(graph):
        lm = layer_of(m)
        for t in sorted(graph[m]):
            lt = layer_of(t)
            if lm is not None and lt is not None and lt > lm:
                bad.append(f"{m} -> {t}")
    return bad


def test_every_module_is_in_one_layer():
    graph = import_graph()
    assert not [m for m in sorted(graph) if layer_of(m) is None]
    entries = [e for layer in LAYERS for e in layer]
    assert len(entries) == len(set(entries))
    assert not [e for e in entries if e not in graph]  # no entry names a module that is gone


def test_imports_only_go_down_the_layers():
    bad = upward_imports(import_graph())
    assert not bad, "\n".join(["upward imports:"] + bad)


def test_an_upward_import_is_found():
    assert upward_imports({"gpcbf_gym.envs.make": {"gpcbf_gym", "gpcbf_gym.worlds"}, "gpcbf_gym": set(),
                           "gpcbf_gym.worlds": set()}) == ["gpcbf_gym.envs.make -> gpcbf_gym"]
    assert layer_of("gpcbf_gym.policies.learned") == layer_of("gpcbf_gym.policies.registry") < layer_of("gpcbf_gym.training.train")
    assert layer_of("gpcbf_gym.nope") is None and layer_of("gpcbf_gym.cli.bench") == len(LAYERS) - 1


def test_importing_the_front_end_loads_no_heavy_extra():
    """The command line (its parser built, as every command builds it), the registries, the
    baselines, the policies and the training package import without torch, stable-baselines3,
    rclpy or Ray (those load in the code path that needs them), so a command's start, each bench
    worker and each sub-env stay light."""
    import json
    import subprocess
    import sys

    code = ("import json, sys; import gpcbf_gym.cli, gpcbf_gym.methods, gpcbf_gym.baselines, gpcbf_gym.policies; "
            "import gpcbf_gym.training; from gpcbf_gym.policies import learned; gpcbf_gym.cli.build_parser(); "
            "print(json.dumps(sorted(m for m in ('torch', 'stable_baselines3', 'rclpy', 'ray') if m in sys.modules)))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []
