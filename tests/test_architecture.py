"""The package layering holds: the ``[tool.importlinter]`` contracts in pyproject.toml (layers,
independent siblings, a torch-free MPC, no import cycles) are all kept, counting imports
inside functions, and the modules that moved away stay gone."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cadelac

ROOT = Path(cadelac.__file__).parent
REPO = ROOT.parent

LINT = (
    "import sys; from importlinter.cli import lint_imports; "
    "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True, no_logo=True))"
)


def test_the_import_contracts_are_kept() -> None:
    done = subprocess.run(
        [sys.executable, "-c", LINT], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 broken" in done.stdout, done.stdout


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
        "collect/lqr.py",
        "deploy/robots/mock.py",
    ):
        assert not (ROOT / old).exists(), old
