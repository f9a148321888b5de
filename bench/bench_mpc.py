"""Benchmark: MPC iteration time of the nominal and the CaDeLaC controller, side by side.

CaDeLaC runs in both residual-weight forms (``--weights``): ``parameter`` (the weights are
an input of the compiled code: one library per architecture) and ``constant`` (weights baked
into the C: one library per trained model). All run the same closed loop (Panda tracking a
sine reference) for ``--steps`` control steps; the CaDeLaC residual is the exported DeLaN of
the paper's architecture (MLPs 30-20 on [cos q, sin q, z], nz = 10) with untrained weights
(its cost does not depend on the weights). The plant is each controller's own prediction
model (Pinocchio ABA at 1 ms for the nominal, the compiled RK4 interval for CaDeLaC): an
untrained residual is a large model error (H~ ≈ 0.5 kg·m² on the wrist) that would make the
loop diverge and time saturated, ill-conditioned QPs instead of the steady RTI regime.
Reported per iteration: total step time, model/discretisation share, QP share, HPIPM
iterations, plus the first build (code generation + C compilation, in a fresh cache
directory) and a cached start: for ``parameter`` the cached start is with a *different*
model of the same architecture (the case of a retrained model), for the others with the same
one. The loops run ``--repeat`` times, alternating the controllers (the statistics pool the
rounds), so a noisy machine biases none of them.

    .venv/bin/python bench/bench_mpc.py [--steps 300] [--repeat 3] [--threads 1]
        [--flags "-O2 -march=native"] [--sensitivity frozen|exact] [--stride S]
        [--weights parameter,constant] [--cache-dir DIR]

Not a test: numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from cadelac.control import BuildOptions, MPCController, MPCSettings, cadelac_mpc, nominal_mpc
from cadelac.control.residual import random_delan_residual
from cadelac.robot import NominalModel, get_robot

AMPLITUDE = np.array([0.5, 0.3, 0.5, 0.4, 0.8, 0.5, 0.8])


def _residual(seed: int) -> tuple[Any, str]:
    """An exported untrained DeLaN of the paper's architecture (weights from ``seed``)."""
    try:
        import torch

        from cadelac.dynamics.export import export_residual
        from cadelac.dynamics.model import ContextualDeLaN, ModelConfig

        torch.manual_seed(seed)
        return export_residual(ContextualDeLaN(ModelConfig())), "export"
    except ImportError:  # pragma: no cover - the dynamics package is optional here
        return random_delan_residual(seed=seed), "synthetic"


def _plant(model: NominalModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray):
    h = 1e-3
    for _ in range(20):
        qdd = model.aba(q, qd, tau)
        qd = qd + h * qdd
        q = q + h * qd
    return q, qd


def _loop(
    ctrl: MPCController, nominal: NominalModel, steps: int, z: np.ndarray | None
) -> np.ndarray:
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
    return np.asarray(rows[10:])  # skip the cold start


def _build(name: str, nominal: NominalModel, settings: MPCSettings, kw: dict[str, Any]):
    """The controller of one benchmark run: ``nominal``, or ``cadelac`` with ``kw["residual"]``."""
    if name == "cadelac":
        return cadelac_mpc(nominal, kw["residual"], settings)
    return nominal_mpc(nominal, settings)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3, help="rounds of loops, alternating")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--flags", default="-O2 -march=native")
    ap.add_argument("--sensitivity", choices=("exact", "frozen"), default="frozen")
    ap.add_argument("--stride", type=int, default=None, help="default: once per step")
    ap.add_argument("--weights", default="parameter,constant", help="CaDeLaC weight forms")
    ap.add_argument("--cache-dir", type=Path, default=None, help="default: a fresh temp dir")
    args = ap.parse_args(argv)
    forms = [w for w in args.weights.split(",") if w]
    nominal = NominalModel(get_robot("panda"))
    residual, origin = _residual(0)
    retrained, _ = _residual(1)  # same architecture, other weights
    ctrls: dict[str, MPCController] = {}
    starts: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="cadelac_bench_") as tmp:
        cache = args.cache_dir or Path(tmp)
        build = BuildOptions(flags=tuple(args.flags.split()), threads=args.threads, cache_dir=cache)
        runs: list[tuple[str, str, dict[str, Any]]] = [("nominal", "nominal", {})]
        for w in forms:
            runs.append((f"cadelac/{w[:5]}", "cadelac", {"weights": w}))
        for label, name, extra in runs:
            settings = MPCSettings(
                build=build,
                residual_sensitivity=args.sensitivity,
                residual_jacobian_stride=args.stride,
                residual_weights=extra.get("weights", "parameter"),
            )
            kw = {"residual": residual} if name == "cadelac" else {}
            t0 = time.perf_counter()
            ctrl = _build(name, nominal, settings, kw)
            first = time.perf_counter() - t0
            assert isinstance(ctrl, MPCController)
            info = ctrl.build_info
            if extra.get("weights") == "parameter":
                kw = {"residual": retrained}  # a retrained model: should be a cache hit
            t0 = time.perf_counter()
            ctrl = _build(name, nominal, settings, kw)
            cached = time.perf_counter() - t0
            assert isinstance(ctrl, MPCController)
            starts[label] = {
                "first": first,
                "compile": info.compile_s,
                "cached": cached,
                "hit": ctrl.build_info.cached,
            }
            ctrls[label] = ctrl
        rows: dict[str, list[np.ndarray]] = {k: [] for k in ctrls}
        for _ in range(args.repeat):
            for label, ctrl in ctrls.items():
                z = None
                if label != "nominal":
                    z = np.random.default_rng(0).normal(size=ctrl.model.ode.layout.nz)
                rows[label].append(_loop(ctrl, nominal, args.steps, z))
    print(
        f"MPC iteration time, N=12, dt=20 ms, RK4, HPIPM; flags {args.flags!r}, "
        f"threads {args.threads}, residual sensitivity {args.sensitivity} "
        f"(stride {args.stride}), residual {origin}; "
        f"{args.steps} steps x {args.repeat} rounds"
    )
    hdr = (
        f"{'controller':<14} {'median':>7} {'p90':>7} {'p99':>7} {'model':>7} {'qp':>7} "
        f"{'QP it':>5} {'fallb':>5} {'1st build':>9} {'compile':>8} {'cached':>7} {'hit':>4}"
    )
    print(hdr)
    print("-" * len(hdr))
    medians = {}
    for label, rs in rows.items():
        a = np.concatenate(rs)
        tot, st = a[:, 0] * 1e3, starts[label]
        medians[label] = float(np.median(tot))
        rounds = "/".join(f"{np.median(r[:, 0]) * 1e3:.2f}" for r in rs)
        print(
            f"{label:<14} {np.median(tot):7.3f} {np.percentile(tot, 90):7.3f} "
            f"{np.percentile(tot, 99):7.3f} {np.median(a[:, 1]) * 1e3:7.3f} "
            f"{np.median(a[:, 2]) * 1e3:7.3f} {np.median(a[:, 3]):5.1f} {int(a[:, 4].sum()):5d} "
            f"{st['first']:8.1f}s {st['compile']:7.1f}s {st['cached']:6.3f}s "
            f"{'yes' if st['hit'] else 'NO':>4}   (round medians {rounds})"
        )
    print("(times in ms; paper: CaDeLaC 10.57 ms, 4.1x nominal)")
    for label, m in medians.items():
        if label != "nominal":
            print(f"{label} / nominal median = {m / medians['nominal']:.2f}x")
    if "cadelac/param" in medians and "cadelac/const" in medians:
        r = medians["cadelac/param"] / medians["cadelac/const"]
        print(f"parametric / constant weights median = {r:.3f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
