"""Benchmark: MPC iteration time of the nominal and the CaDeLaC controller, side by side.

Both run the same closed loop (Panda tracking a sine reference) for ``--steps`` control
steps; the CaDeLaC residual is the exported DeLaN of the paper's architecture (MLPs 30-20
on [cos q, sin q, z], nz = 10) with untrained weights (its cost does not depend on the
weights). The plant is each controller's own prediction model (Pinocchio ABA at 1 ms for
the nominal, the compiled RK4 interval for CaDeLaC): an untrained residual is a large
model error (H~ ≈ 0.5 kg·m² on the wrist) that would make the loop diverge and time
saturated, ill-conditioned QPs instead of the steady RTI regime. Reported per iteration:
total step time, model/discretisation share, QP share, HPIPM iterations, plus the first
build (code generation + C compilation, in a fresh cache directory) and a cached start.

    .venv/bin/python bench/bench_mpc.py [--steps 300] [--threads 1] [--flags "-O2 -march=native"]
        [--sensitivity frozen|exact] [--cache-dir DIR]

Not a test: numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cadelac.control import BuildOptions, MPCController, MPCSettings, make_controller
from cadelac.control.residual import ResidualFunctions, random_delan_residual
from cadelac.robot import NominalModel, get_robot

AMPLITUDE = np.array([0.5, 0.3, 0.5, 0.4, 0.8, 0.5, 0.8])


def _residual() -> tuple[ResidualFunctions, str]:
    try:
        from cadelac.dynamics.casadi_export import export_residual
        from cadelac.dynamics.model import ContextualDeLaN, ModelConfig

        return ResidualFunctions.coerce(export_residual(ContextualDeLaN(ModelConfig()))), "export"
    except ImportError:  # pragma: no cover - the dynamics package is optional here
        return random_delan_residual(), "synthetic"


def _plant(model: NominalModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray):
    h = 1e-3
    for _ in range(20):
        qdd = model.aba(q, qd, tau)
        qd = qd + h * qdd
        q = q + h * qd
    return q, qd


def _loop(ctrl: MPCController, nominal: NominalModel, steps: int, z: np.ndarray | None) -> dict:
    q0 = nominal.spec.q_home.copy()
    q, qd = q0.copy(), np.zeros(7)
    ctrl.reset(q, qd)
    rows = []
    kw = {} if z is None else {"z": z}
    for k in range(steps):
        t = (k + np.arange(ctrl.N + 1)) * ctrl.dt
        w = 2 * np.pi / 2.0
        q_ref = q0 + AMPLITUDE * (1 - np.cos(w * t[:, None]))
        qd_ref = AMPLITUDE * w * np.sin(w * t[:, None])
        out = ctrl.step(q, qd, q_ref, qd_ref, **kw)
        rows.append((out.t_total, out.t_model, out.t_qp, out.qp_iterations, out.status != "ok"))
        if z is None:
            q, qd = _plant(nominal, q, qd, out.tau)
        else:
            x = ctrl.simulate_interval(np.r_[qd, q], out.tau)[0]
            qd, q = x[:7], x[7:]
    a = np.asarray(rows[10:])  # skip the cold start
    return {
        "total": a[:, 0] * 1e3,
        "model": a[:, 1] * 1e3,
        "qp": a[:, 2] * 1e3,
        "iters": a[:, 3],
        "fallbacks": int(a[:, 4].sum()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--flags", default="-O2 -march=native")
    ap.add_argument("--sensitivity", choices=("exact", "frozen"), default="frozen")
    ap.add_argument("--cache-dir", type=Path, default=None, help="default: a fresh temp dir")
    args = ap.parse_args(argv)
    nominal = NominalModel(get_robot("panda"))
    residual, origin = _residual()
    with tempfile.TemporaryDirectory(prefix="cadelac_bench_") as tmp:
        cache = args.cache_dir or Path(tmp)
        build = BuildOptions(flags=tuple(args.flags.split()), threads=args.threads, cache_dir=cache)
        settings = MPCSettings(build=build, residual_sensitivity=args.sensitivity)
        results = {}
        for name in ("nominal", "cadelac"):
            kw = {"residual": residual} if name == "cadelac" else {}
            t0 = time.perf_counter()
            ctrl = make_controller(name, settings=settings, nominal=nominal, **kw)
            first = time.perf_counter() - t0
            assert isinstance(ctrl, MPCController)
            info = ctrl.build_info
            t0 = time.perf_counter()
            ctrl = make_controller(name, settings=settings, nominal=nominal, **kw)
            cached = time.perf_counter() - t0
            assert isinstance(ctrl, MPCController) and ctrl.build_info.cached
            z = np.random.default_rng(0).normal(size=residual.nz) if name == "cadelac" else None
            r = _loop(ctrl, nominal, args.steps, z)
            r.update(first=first, cached=cached, compile=info.compile_s, was_cached=info.cached)
            results[name] = r
    print(
        f"MPC iteration time, N=12, dt=20 ms, RK4, HPIPM; flags {args.flags!r}, "
        f"threads {args.threads}, residual sensitivity {args.sensitivity}, residual {origin}; "
        f"{args.steps} steps"
    )
    hdr = (
        f"{'controller':<10} {'median':>8} {'p90':>8} {'p99':>8} {'model':>8} {'qp':>8} "
        f"{'QP it':>6} {'fallb':>6} {'1st build':>10} {'compile':>8} {'cached':>8}"
    )
    print(hdr)
    print("-" * len(hdr))
    for name, r in results.items():
        tot = r["total"]
        print(
            f"{name:<10} {np.median(tot):8.3f} {np.percentile(tot, 90):8.3f} "
            f"{np.percentile(tot, 99):8.3f} {np.median(r['model']):8.3f} {np.median(r['qp']):8.3f} "
            f"{np.median(r['iters']):6.1f} {r['fallbacks']:6d} {r['first']:9.1f}s "
            f"{r['compile']:7.1f}s {r['cached']:7.3f}s"
        )
    ratio = np.median(results["cadelac"]["total"]) / np.median(results["nominal"]["total"])
    print(f"(times in ms; CaDeLaC / nominal median = {ratio:.2f}x; paper: 10.57 ms, 4.1x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
