"""No import cycles among the modules of the model packages, counting imports inside
functions too (the symbolic RNEA once imported the ODE module that imports it)."""

from __future__ import annotations

import ast
from pathlib import Path

import cadelac

PACKAGES = ("delan", "codegen", "dynamics", "control")


def _graph() -> dict[str, set[str]]:
    root = Path(cadelac.__file__).parent
    modules = {
        f"cadelac.{pkg}.{p.stem}": p
        for pkg in PACKAGES
        for p in (root / pkg).glob("*.py")
        if p.stem != "__init__"
    }
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


def test_the_model_packages_have_no_import_cycle() -> None:
    graph = _graph()
    assert "cadelac.control.sx_linalg" in graph["cadelac.control.symbolic_rnea"]
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            assert state.get(d) != 1, "import cycle: " + " -> ".join([*path, m, d])
            if d not in state:
                visit(d, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
