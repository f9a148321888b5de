"""Benchmark: how inexact residual sensitivities change the CaDeLaC MPC's torques.

The SQP-RTI step needs ``A_k, B_k`` of the RK4 map on every interval. ``exact`` propagates
the full residual Jacobian through the 4 RK4 points; ``frozen`` evaluates the residual's
Jacobian ``J~ = ∂tau~/∂(q, qd)`` once per interval at its start; ``--strides`` additionally
reuse one ``J~`` for s consecutive intervals (s = N: once per step, at the measured state).
The values (defects, hence the dynamic feasibility of the RTI fixed point) are exact in all
modes; only the QP's linearisation differs.

All controllers run the same closed loop (Panda tracking a sine reference, ``--steps``
steps) with the plant = CaDeLaC's own exact prediction model (so the model is perfect and
only the sensitivities differ), each controller from its *own* closed-loop state. Reported
against ``exact``: the largest torque difference [N·m] and the joint-position tracking RMSE
[rad]. CasADi's virtual machine (no compilation), so it runs anywhere in about a minute.

    .venv/bin/python bench/bench_sensitivity.py [--run runs/demo/run] [--steps 150]
        [--strides 1,2,4,12]

``--run``: a trained run (its DeLaN, z from its encoder on a payload episode of its
dataset, or ``--data``); without it an untrained DeLaN of the paper's architecture and
z ~ N(0, 1).
Not a test: it measures a numerical trade-off, not a pass/fail property.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from cadelac.control import BuildOptions, MPCController, MPCSettings, cadelac_mpc
from cadelac.robot import NominalModel, get_robot

AMPLITUDE = np.array([0.5, 0.3, 0.5, 0.4, 0.8, 0.5, 0.8])


def _residual_and_z(run: Path | None, data: Path | None) -> tuple[Any, np.ndarray, str]:
    import torch

    from cadelac.dynamics.export import export_residual

    if run is None:
        from cadelac.dynamics.model import ContextualDeLaN, ModelConfig

        torch.manual_seed(0)
        z = np.random.default_rng(0).normal(size=ModelConfig().nz)
        return export_residual(ContextualDeLaN(ModelConfig())), z, "untrained"
    from cadelac.dynamics.runtime import ContextEncoderRuntime, load_model
    from cadelac.io import open_dataset

    model = load_model(run)
    enc = ContextEncoderRuntime(model)
    ds = open_dataset(data or run.parent / "dataset.h5")
    heaviest = max(ds.episode_names, key=lambda n: ds.episode(n).payload_mass)
    ep = ds.episode(heaviest)
    k = ep.num_samples // 2
    hist = np.c_[ep.q, ep.qd, ep.tau_res][k - enc.n_history : k]
    return export_residual(model), enc.encode(hist), f"{run} ({heaviest}, {ep.payload_mass:.2f} kg)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, default=None)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--strides", default="1,2,4,12")  # 12 = N: once per step (the default)
    args = ap.parse_args()
    nominal = NominalModel(get_robot("panda"))
    residual, z, origin = _residual_and_z(args.run, args.data)
    vm = BuildOptions(compile=False)
    modes: dict[str, MPCSettings] = {"exact": MPCSettings(build=vm, residual_sensitivity="exact")}
    for s in (int(v) for v in args.strides.split(",") if v):
        modes[f"frozen/{s}"] = MPCSettings(build=vm, residual_jacobian_stride=s)
    ctrls: dict[str, MPCController] = {}
    for name, settings in modes.items():
        c = cadelac_mpc(settings=settings, nominal=nominal, residual=residual)
        assert isinstance(c, MPCController)
        ctrls[name] = c
    plant = ctrls["exact"]
    p = plant.model.parameters(z=z)
    q0 = nominal.spec.q_home.copy()
    results: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, c in ctrls.items():
        q, qd = q0.copy(), np.zeros(7)
        c.reset(q, qd)
        taus, errs = [], []
        for k in range(args.steps):
            t = (k + np.arange(c.N + 1))[:, None] * c.dt
            w = 2 * np.pi / 2.0
            q_ref = q0 + AMPLITUDE * (1 - np.cos(w * t))
            qd_ref = AMPLITUDE * w * np.sin(w * t)
            out = c.step(q, qd, q_ref, qd_ref, z=z)
            taus.append(out.tau)
            errs.append(q - q_ref[0])
            x = plant.simulate_interval(np.r_[qd, q], out.tau, p)[0]
            qd, q = x[:7], x[7:]
        results[name] = (np.asarray(taus), np.asarray(errs))
    print(f"residual: {origin}; {args.steps} steps, sine reference, plant = exact model")
    print(f"{'mode':<12} {'max |dtau| [N·m]':>17} {'pos RMSE [mrad] per joint':>40}")
    tau_ref = results["exact"][0]
    for name, (tau, err) in results.items():
        rmse = 1e3 * np.sqrt(np.mean(err**2, axis=0))
        dtau = np.abs(tau - tau_ref).max()
        print(f"{name:<12} {dtau:17.2e}   " + " ".join(f"{v:5.2f}" for v in rmse))


if __name__ == "__main__":
    main()
