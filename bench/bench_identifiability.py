"""Is the payload's inertia identifiable from a dataset at all? A least-squares check.

Usage::

    .venv/bin/python bench/bench_identifiability.py --data DATA.h5 [--min-mass 1.0]

Issue 13 asks the learned residual to keep >= 70 % of the payload's inertia
(``bench/bench_inertia.py``). Before blaming the learner, this asks the data. For each
validation environment (payload mass >= ``--min-mass`` kg) all its samples are stacked and the
payload's 10 inertial parameters ``pi = (m, m c, I)`` (Pinocchio's order, in the frame of the
last joint) are fitted by ordinary least squares to the measured residual torque, with the
correct structure:

    tau_res = Y_7(q, qd, qdd) pi + D qd + F sign(qd) + e                         [N·m]

``Y_7`` is the last joint's 10 columns of Pinocchio's joint-torque regressor
(``pin.computeJointTorqueRegressor``; a payload on the hand only changes the last link's
inertial parameters), ``D``, ``F`` per-joint viscous and Coulomb friction (the realistic world's
joint model; left out with ``--no-friction``). From the fit, ``ΔH^ = H(q; pi^) - H(q; 0)`` and
the share ``ΔH^_ii / ΔH_ii`` against the exact ``ΔH`` at every sample, reported per joint as
the median over all samples of all environments, beside the estimated and true mass.

It also prints the decomposition of the residual torque that explains the result: the RMS of
the payload's inertial torque ``ΔH qdd``, of its whole rigid-body torque, of what is left
(friction and sensor noise) and of ``qdd`` itself, per joint; then the RMS change of the true
acceleration from one sample to the next (at most what is new in ``qdd`` for a context that saw
the samples before) beside the RMS difference between the measured ``qdd`` (the step's mean
acceleration from noisy velocities) and the true one at the sample; the velocity noise alone
contributes ``sqrt(2) σ_qd / dt`` to it, an acceleration that produces no torque;
``--scenario lemniscate`` adds the RMS acceleration of an evaluation scenario's reference for
comparison.
"""

from __future__ import annotations

import argparse

import numpy as np
import pinocchio as pin
from rich.console import Console
from rich.table import Table

from cadelac.io import open_dataset
from cadelac.robot import NominalModel, Payload, get_robot
from cadelac.scenarios import ScenarioConfig, make_episodes


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--min-mass", type=float, default=1.0)
    ap.add_argument("--no-friction", action="store_true", help="fit without D, F columns")
    ap.add_argument("--stride", type=int, default=1, help="use every STRIDE-th sample")
    ap.add_argument(
        "--window",
        type=int,
        default=0,
        help="fit on windows of WINDOW consecutive samples instead of the whole environment "
        "(e.g. the encoder's n_h = 15): the share is then the median over windows",
    )
    ap.add_argument(
        "--scenario",
        action="append",
        default=[],
        help="also print the RMS joint acceleration of this evaluation scenario's reference "
        "(its default episodes), to set beside the data's; repeatable",
    )
    args = ap.parse_args()

    with open_dataset(args.data) as ds:
        attrs = ds.attrs
        episodes = [
            ep for ep in ds.episodes("val", dtype=np.float64) if ep.payload_mass >= args.min_mass
        ]
    spec = get_robot(attrs.robot)
    world = getattr(attrs, "world", "ideal")
    nominal = NominalModel.for_world(spec, world)
    model, data = nominal.model, nominal.data
    joint = model.frames[nominal.ee_frame_id].parentJoint
    cols = slice(10 * (joint - 1), 10 * joint)

    by_env: dict[int, list] = {}
    for ep in episodes:
        by_env.setdefault(ep.env_id, []).append(ep)
    keys = ("tau", "dhqdd", "rb", "qdd", "step", "meas")
    shares, decomp, masses = [], {k: [] for k in keys}, []
    for env, eps in sorted(by_env.items()):
        true = nominal.with_payload(Payload(eps[0].payload_mass, tuple(eps[0].payload_com)))
        # Per episode: regressor rows (nq, p), targets (nq,) and q of every used sample.
        per_episode = []
        for ep in eps:
            rows, rhs, qs = [], [], []
            for k in range(0, ep.num_samples, args.stride):
                q, qd, qdd = ep.q[k], ep.qd[k], ep.qdd[k]
                Y = pin.computeJointTorqueRegressor(model, data, q, qd, qdd)[:, cols]
                blocks = [Y] if args.no_friction else [Y, np.diag(qd), np.diag(np.sign(qd))]
                rows.append(np.hstack(blocks))
                rhs.append(ep.tau_res[k])
                qs.append(q)
                dH = true.mass_matrix(q) - nominal.mass_matrix(q)
                decomp["tau"].append(ep.tau_res[k])
                decomp["dhqdd"].append(dH @ qdd)
                decomp["rb"].append(true.rnea(q, qd, qdd) - nominal.rnea(q, qd, qdd))
                decomp["qdd"].append(qdd)
                decomp["meas"].append(qdd - ep.qdd_true[k])
                if k > 0:
                    decomp["step"].append(ep.qdd_true[k] - ep.qdd_true[k - 1])
            per_episode.append((rows, rhs, qs))
        if args.window > 0:
            fits = [
                (rows[a : a + args.window], rhs[a : a + args.window], qs[a : a + args.window])
                for rows, rhs, qs in per_episode
                for a in range(0, len(rows) - args.window + 1, args.window)
            ]
        else:
            fits = [
                tuple([item for x in per_episode for item in x[i]] for i in range(3))  # one fit
            ]
        for rows, rhs, qs in fits:
            theta, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
            pi = theta[:10]
            masses.append((env, eps[0].payload_mass, pi[0]))
            fitted = pin.Model(model)
            fitted.inertias[joint] = model.inertias[joint] + pin.Inertia.FromDynamicParameters(pi)
            fdata = fitted.createData()
            for q in qs[:: max(1, len(qs) // 400)]:
                Hf = pin.crba(fitted, fdata, q)
                dH_hat = np.triu(Hf) + np.triu(Hf, 1).T - nominal.mass_matrix(q)
                dH = true.mass_matrix(q) - nominal.mass_matrix(q)
                shares.append(np.diag(dH_hat) / np.diag(dH))
    D = {k: np.asarray(v) for k, v in decomp.items()}
    D["rest"] = D["tau"] - D["rb"]
    share = np.median(np.asarray(shares), axis=0)

    con = Console()
    con.print(
        f"dataset {args.data}: world {world}, {len(by_env)} validation environments with "
        f"payload >= {args.min_mass} kg, {len(D['tau'])} samples; friction columns: "
        f"{'no' if args.no_friction else 'yes'}; fitted on "
        f"{'windows of ' + str(args.window) + ' samples' if args.window else 'all samples'}"
    )
    t = Table(title="per joint")
    for c in ("", *spec.joint_names):
        t.add_column(c.replace("panda_", "").replace("fr3_", ""), justify="right")
    t.add_row("RMS tau_res [N·m]", *(f"{x:.2f}" for x in _rms(D["tau"])))
    t.add_row("RMS ΔH qdd [N·m]", *(f"{x:.2f}" for x in _rms(D["dhqdd"])))
    t.add_row("RMS payload RNEA [N·m]", *(f"{x:.2f}" for x in _rms(D["rb"])))
    t.add_row("RMS rest (friction, noise)", *(f"{x:.2f}" for x in _rms(D["rest"])))
    t.add_row("RMS qdd [rad/s²]", *(f"{x:.2f}" for x in _rms(D["qdd"])))
    t.add_row("RMS qdd_true[k] - qdd_true[k-1]", *(f"{x:.2f}" for x in _rms(D["step"])))
    t.add_row("RMS qdd - qdd_true", *(f"{x:.2f}" for x in _rms(D["meas"])))
    t.add_row("LS share ΔH^_ii/ΔH_ii (median)", *(f"{x:.2f}" for x in share))
    con.print(t)
    for name in args.scenario:
        episodes = make_episodes(name, spec, ScenarioConfig())
        qdd_ref = np.concatenate(
            [e.reference.evaluate(np.arange(0.0, e.duration, 0.02))[2] for e in episodes]
        )
        con.print(
            f"RMS qdd of the {name} reference ({len(episodes)} episodes), rad/s²: "
            + ", ".join(f"{x:.2f}" for x in _rms(qdd_ref))
        )
    m = Table(title="payload mass, least squares (median and IQR over fits)")
    for c in ("env", "true [kg]", "fitted [kg]", "fits"):
        m.add_column(c, justify="right")
    for env in sorted(by_env):
        fm = np.array([mf for e, _, mf in masses if e == env])
        mt = next(mt for e, mt, _ in masses if e == env)
        q25, q50, q75 = np.percentile(fm, [25, 50, 75])
        m.add_row(str(env), f"{mt:.3f}", f"{q50:.3f} ({q25:.2f}-{q75:.2f})", str(fm.size))
    con.print(m)


if __name__ == "__main__":
    main()
