"""The torch-free layers stay torch-free: what the MPC and the kernels need imports no torch,
and the DeLaN's own package imports nothing above it."""

from __future__ import annotations

import subprocess
import sys

import pytest

LOWER_THAN = {
    "cadelac.delan": ("torch", "cadelac.dynamics", "cadelac.codegen", "cadelac.control"),
    "cadelac.codegen": ("torch", "cadelac.dynamics", "cadelac.control"),
    "cadelac.control": ("torch", "cadelac.dynamics"),
}


@pytest.mark.parametrize("module", list(LOWER_THAN))
def test_importing_does_not_import_torch_or_higher_layers(module: str) -> None:
    code = f"import sys, {module}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    loaded = set(out.stdout.split())
    assert "torch" not in loaded, f"{module} imported torch"
    above = sorted(
        m for m in loaded for top in LOWER_THAN[module] if m == top or m.startswith(top + ".")
    )
    assert not above, f"{module} imported {above}"
