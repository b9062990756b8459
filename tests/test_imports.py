"""The package's imports run one way: logs -> learn -> store -> plan -> execute -> trace, the CLI on top.

Read off the source (every `import`, those inside functions too), not off what happens to be loaded."""

from __future__ import annotations

import ast
from pathlib import Path

import ichain_cli

ROOT = Path(ichain_cli.__file__).parent
LOWER = ("logs", "learn", "store")          # the data layers ...
UPPER = ("sim", "plan", "execute", "trace", "cli")   # ... import none of these


def import_graph() -> dict[str, set[str]]:
    """Module -> the ichain_cli modules it imports (a `from package import module` counts as the module)."""
    modules = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("ichain_cli"):
                for alias in node.names:
                    found.add(f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in modules
                              else node.module)
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.startswith("ichain_cli")}
        graph[name] = {m for m in found if m in modules and m != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                out.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer(module: str) -> str:
    return module.split(".")[1] if "." in module else ""


def test_no_module_imports_itself_round_a_cycle():
    assert cycles(import_graph()) == []


def test_the_data_layers_import_nothing_above_them():
    graph = import_graph()
    wrong = sorted((m, t) for m, targets in graph.items() if layer(m) in LOWER
                   for t in targets if layer(t) in UPPER)
    assert wrong == []


def test_plan_files_are_plain_data():
    """The plan file format (plan/planfile.py) depends on no runtime object of the planner: plans are data."""
    assert import_graph()["ichain_cli.plan.planfile"] <= {"ichain_cli.errors"}


def test_the_walk_sees_imports_inside_functions():
    """The checker can fail: a cycle put together from a function-level import is found."""
    graph = {"ichain_cli.a": {"ichain_cli.b"}, "ichain_cli.b": {"ichain_cli.a"}, "ichain_cli.c": set()}
    assert cycles(graph) == [["ichain_cli.a", "ichain_cli.b"]]
    graph = import_graph()
    assert "ichain_cli.trace.inspect" in graph["ichain_cli.cli.inspect"]   # imported inside a function there
    assert "ichain_cli.sim.registry" in graph["ichain_cli.sim"]            # the package registers on import
