"""The policies, scenarios and results sit below both closed loops: nothing in them (or in
``control``) imports ``evaluate`` or ``deploy``, and ``deploy`` never imports ``evaluate``.

Checked on the source (every ``import``, also those inside functions), so a lazy import
cannot hide an upward dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import cadelac

ROOT = Path(cadelac.__file__).parent

# package -> packages it must not import
RULES = {
    "control": ("cadelac.policies", "cadelac.evaluate", "cadelac.deploy", "cadelac.scenarios"),
    "policies": ("cadelac.evaluate", "cadelac.deploy", "cadelac_cli"),
    "scenarios": ("cadelac.evaluate", "cadelac.deploy", "cadelac.policies", "cadelac_cli"),
    "results": ("cadelac.evaluate", "cadelac.deploy", "cadelac.policies", "cadelac_cli"),
    "deploy": ("cadelac.evaluate", "cadelac_cli"),
}


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


@pytest.mark.parametrize("package", sorted(RULES))
def test_no_upward_imports(package: str) -> None:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in RULES[package]):
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, bad


def test_the_old_homes_are_gone() -> None:
    for old in (
        "hardware_law.py",
        "deploy/law.py",
        "deploy/fakes.py",
        "evaluate/policy.py",
        "evaluate/mpc_policies.py",
        "evaluate/scenarios.py",
        "evaluate/metrics.py",
        "control/registry.py",
    ):
        assert not (ROOT / old).exists(), old
