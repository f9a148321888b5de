"""How far the measured acceleration's noise pulls the learned inertia down, per joint.

Usage::

    .venv/bin/python bench/bench_accel_bias.py --data DATA.h5 [--split val] [--json OUT.json]

The residual DeLaN is fitted to ``tau_res = tau - RNEA_nom(q, qd, qdd_m)`` with ``qdd_m`` the 50
Hz forward difference of the measured velocity, ``qdd_m = qdd + n``. The noise ``n`` is in the
model's input *and*, through ``-H_nom n``, in its target. For one joint with everything else
fixed (a scalar errors-in-variables regression), least squares of ``tau_res`` on ``qdd_m`` gives
the slope

    H~_ii = (ΔH_ii var(qdd_i) - H_nom,ii var(n_i)) / (var(qdd_m,i) + var_aug,i)
          = lambda_i ΔH_ii + pull_i,
    lambda_i = var(qdd_i) / (var(qdd_m,i) + var_aug,i),   var(qdd_i) = var(qdd_m,i) - var(n_i),
    pull_i = -H_nom,ii var(n_i) / (var(qdd_m,i) + var_aug,i)

(``var_aug = 0`` without ``--augment``), so the noise does not only shrink the payload's
``ΔH`` by ``lambda``: it pulls the learned inertia down by a share of ``H_nom,ii``, the
*nominal* inertia (rotor inertia included), which on joints 1-4 is several times the
payload's. This prints, per joint and for the
dataset's ``--split``: ``var(n)`` from the sensor model (white velocity noise ``sigma_qd``
through the forward difference, ``2 sigma_qd² / dt²``, from the dataset's recorded
``sim.qd_noise_std``), ``var(qdd_m)`` of the rows, ``lambda``, the median ``H_nom,ii`` over the
rows' states, the median payload ``ΔH_ii`` over the validation states with a payload >= 1 kg
(as ``bench_inertia.py`` samples them), the pull ``-(1 - lambda) H_nom,ii`` [kg·m²] and the
scalar model's share ``H~_ii / ΔH_ii``. A diagonal, state-independent model: a guide to the
size of the effect, not a prediction of the network's share. The noise augmentation of
training (``noise.var_qdd``, the default ``NoiseConfig``'s) is on the input side only:
``--augment`` adds it as ``var_aug``, which attenuates without a pull of its own.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from cadelac.dynamics.model import ModelConfig
from cadelac.evaluate.inertia import payload_delta_h, sample_val_states
from cadelac.io import open_dataset, validate_dataset
from cadelac.robot import NominalModel, get_robot
from cadelac.training.config import NoiseConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="a collected dataset")
    ap.add_argument("--split", choices=("train", "val"), default="val")
    ap.add_argument("--states", type=int, default=2000, help="rows sampled for H_nom")
    ap.add_argument("--augment", action="store_true", help="add training's var_qdd (see above)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.states < 1:
        ap.error("--states must be >= 1")

    attrs = validate_dataset(args.data)
    spec = get_robot(attrs.robot)
    nominal = NominalModel.for_world(spec, attrs.world)
    sim = dict(attrs.config.get("sim", {}))
    sigma = float(sim.get("qd_noise_std", 0.0))
    with open_dataset(args.data) as ds:
        ep = ds.load_arrays(("q", "qdd"), args.split, dtype=np.float64)
    q, qdd = ep.arrays["q"], ep.arrays["qdd"]
    var_noise = np.full(spec.nq, 2.0 * sigma**2 / attrs.dt**2)
    var_meas = qdd.var(0)
    # training's augmentation noise on the input only: it widens the denominator
    var_aug = np.asarray(NoiseConfig().var_qdd, dtype=float) if args.augment else np.zeros(spec.nq)
    lam = (var_meas - var_noise) / (var_meas + var_aug)
    rng = np.random.default_rng(0)
    idx = rng.choice(q.shape[0], size=min(args.states, q.shape[0]), replace=False)
    h_nom = np.median([np.diag(nominal.mass_matrix(q[i])) for i in idx], axis=0)
    states = sample_val_states(
        args.data, ModelConfig().n_history, min_mass=1.0, samples=200, seed=0
    )
    dh = np.median(
        np.diagonal(
            payload_delta_h(nominal, states.q, states.payload_mass, states.payload_com),
            axis1=1,
            axis2=2,
        ),
        axis=0,
    )
    pull = -h_nom * var_noise / (var_meas + var_aug)
    share = lam + pull / dh

    t = Table(
        title=f"{args.data} ({args.split}, {q.shape[0]} rows; sigma_qd {sigma:g} rad/s, "
        f"dt {attrs.dt:g} s{'; + training var_qdd' if args.augment else ''})",
        title_justify="left",
    )
    cols = ("var(n)", "var(qdd_m)", "lambda", "H_nom,ii", "ΔH_ii", "pull", "share")
    t.add_column("joint")
    for c in cols:
        t.add_column(c, justify="right")
    for i in range(spec.nq):
        t.add_row(
            f"j{i + 1}",
            *(
                f"{x:.3f}"
                for x in (var_noise[i], var_meas[i], lam[i], h_nom[i], dh[i], pull[i], share[i])
            ),
        )
    Console(width=120).print(t)
    if args.json is not None:
        out = {
            "data": str(args.data),
            "split": args.split,
            "augment": args.augment,
            "qd_noise_std": sigma,
            "var_noise": var_noise.tolist(),
            "var_qdd_measured": var_meas.tolist(),
            "lambda": lam.tolist(),
            "h_nom_median": h_nom.tolist(),
            "delta_h_median": dh.tolist(),
            "pull": pull.tolist(),
            "share_scalar_model": share.tolist(),
        }
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
