"""Generated C is compiled once and then loaded from the cache by hash."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cadelac.control import BuildOptions, MPCController, MPCSettings, nominal_mpc
from cadelac.robot import NominalModel, get_robot


def test_compiled_nominal_mpc_is_cached_and_matches_the_vm(tmp_path: Path) -> None:
    nominal = NominalModel(get_robot("panda"))
    cheap = BuildOptions(flags=("-O0",), cache_dir=tmp_path)
    first = nominal_mpc(settings=MPCSettings(build=cheap), nominal=nominal)
    assert isinstance(first, MPCController)
    assert not first.build_info.cached and first.build_info.path is not None
    assert first.build_info.path.exists()
    t0 = time.perf_counter()
    second = nominal_mpc(settings=MPCSettings(build=cheap), nominal=nominal)
    assert isinstance(second, MPCController)
    assert second.build_info.cached and time.perf_counter() - t0 < 2.0
    assert second.build_info.path == first.build_info.path
    # A different horizon is a different library.
    other = nominal_mpc(settings=MPCSettings(build=cheap, horizon=5), nominal=nominal)
    assert isinstance(other, MPCController) and not other.build_info.cached
    vm = nominal_mpc(settings=MPCSettings(build=BuildOptions(compile=False)), nominal=nominal)
    q0 = nominal.spec.q_home.copy()
    t = np.arange(13)[:, None] * 0.02
    q_ref, qd_ref = q0 + 0.2 * np.sin(3 * t), 0.6 * np.cos(3 * t) * np.ones(7)
    for c in (second, vm):
        c.reset(q0, np.zeros(7))
    for _ in range(3):
        a = second.step(q0, np.zeros(7), q_ref, qd_ref)
        b = vm.step(q0, np.zeros(7), q_ref, qd_ref)
        np.testing.assert_allclose(a.tau, b.tau, atol=1e-8)
