"""Splitting generated C into two parallel units changes nothing numerically."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from cadelac.control.compiled import FAST_BUILD, _compile, split_largest_function


def _functions() -> list[ca.Function]:
    x = ca.SX.sym("x", 6)
    heavy = ca.vertcat(*[ca.sin(x[i] * x[(i + 1) % 6]) ** (i + 2) for i in range(6)])
    for _ in range(4):  # grow one function so that it dominates the file
        heavy = ca.tanh(ca.mtimes(ca.DM(np.arange(36).reshape(6, 6) / 36.0), heavy) + x)
    light = ca.cos(x) * 2.0
    return [
        ca.Function("heavy_f", [x], [ca.jacobian(heavy, x)], ["x"], ["J"]),
        ca.Function("light_f", [x], [light], ["x"], ["y"]),
    ]


def test_split_library_matches_the_single_unit(tmp_path: Path) -> None:
    gen = ca.CodeGenerator("lib_split.c", {"with_header": False, "verbose": False})
    for f in _functions():
        gen.add(f)
    gen.generate(str(tmp_path) + "/")
    source = tmp_path / "lib_split.c"
    parts = split_largest_function(source.read_text(), min_share=0.0)
    assert parts is not None and len(parts) == 2
    assert split_largest_function(source.read_text(), min_share=1.01) is None

    split_lib = tmp_path / "split.so"
    _compile(source, split_lib, FAST_BUILD)
    assert (tmp_path / "lib_split_part0.c").exists()  # it took the two-unit path
    x = np.linspace(-1.0, 1.0, 6)
    for f in _functions():
        ref = np.asarray(f(x))
        got = np.asarray(ca.external(f.name(), str(split_lib))(x))
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
