"""Splitting generated C into parallel units changes nothing numerically."""

from __future__ import annotations

import re
from pathlib import Path

import casadi as ca
import numpy as np

from cadelac.codegen.build import FAST_BUILD, _compile
from cadelac.codegen.split import split_functions


def _heavy(x: ca.SX, shift: float) -> ca.SX:
    heavy = ca.vertcat(*[ca.sin(x[i] * x[(i + 1) % 6] + shift) ** (i + 2) for i in range(6)])
    for _ in range(4):  # grow the function so that it dominates the file
        heavy = ca.tanh(ca.mtimes(ca.DM(np.arange(36).reshape(6, 6) / 36.0), heavy) + x)
    return ca.jacobian(heavy, x)


def _functions() -> list[ca.Function]:
    x = ca.SX.sym("x", 6)
    light = ca.cos(x) * 2.0
    return [
        ca.Function("heavy_f", [x], [_heavy(x, 0.0)], ["x"], ["J"]),
        ca.Function("light_f", [x], [light], ["x"], ["y"]),
        ca.Function("heavy_g", [x], [_heavy(x, 0.5)], ["x"], ["J"]),
    ]


def test_split_library_matches_the_single_unit(tmp_path: Path) -> None:
    gen = ca.CodeGenerator("lib_split.c", {"with_header": False, "verbose": False})
    for f in _functions():
        gen.add(f)
    gen.generate(str(tmp_path) + "/")
    source = tmp_path / "lib_split.c"
    text = source.read_text()
    parts = split_functions(text, min_share=0.2)
    # the two heavy functions in units of their own, the rest (and prototypes) in the last
    assert parts is not None and len(parts) == 3
    defined = [re.findall(r"^\S.* (casadi_f\d+)\(.*\) \{$", u, re.MULTILINE) for u in parts]
    assert [len(d) for d in defined[:2]] == [1, 1]
    for d in defined[:2]:  # moved out: declared, not defined, in the last unit
        assert d[0] not in defined[-1] and f"int {d[0]}(" in parts[-1]
    assert split_functions(text, min_share=1.01) is None

    split_lib = tmp_path / "split.so"
    _compile(source, split_lib, FAST_BUILD)
    assert (tmp_path / "lib_split_part2.c").exists()  # it took the three-unit path
    x = np.linspace(-1.0, 1.0, 6)
    for f in _functions():
        ref = np.asarray(f(x))
        got = np.asarray(ca.external(f.name(), str(split_lib))(x))
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
