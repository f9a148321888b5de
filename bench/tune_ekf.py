"""Tune the EKF baseline's noise levels on *training* environments only (issue 15).

Usage::

    .venv/bin/python bench/tune_ekf.py --data paper_realistic.h5 [--episodes 24] [--json out.json]

The EKF-MPC is only as good as its filter, and the paper's noise levels (Appendix B:
``Q = diag(1, 0.1, 100)``, ``R = 0.01``) were chosen for another robot. This script picks them
the way a careful user would, without touching an evaluation seed: it replays recorded
closed-loop episodes of the dataset's **train** split (measured ``q, qd``, applied ``tau``)
through the filter, open loop, and scores its residual-torque estimate against the measured
residual of the same sample, exactly the ``residual_rmse`` metric of ``cadelac eval``:

    score = mean_j  RMSE_j(tau_ext - tau_res) / RMS_j(tau_res)                   [-]

(1 = no better than the nominal model's zero estimate). ``--episodes`` episodes are taken
evenly over the training environments that carry a payload. The grid covers the force-only
filter (the paper's form) and the wrench filter, and per filter the process noise of the
wrench (``q_force`` [N²], ``q_torque`` [(N·m)²]), of the velocity (``q_velocity`` [(rad/s)²], which
has to absorb the friction the nominal model lacks) and the measurement noise
(``r_measurement``: the paper's 0.01, or 1e-4 nearer the simulated sensors' 2.5e-5 rad²/s² on
``qd``); ``q_position`` and the initial covariances stay at the paper's values. It prints every
configuration's score per filter form, the best of each, and the ``-o`` options that select
the best on top of ``cadelac eval --controller ekf-paper`` (``ekf``'s defaults,
``cadelac.control.settings.TUNED_EKF``, are this script's result).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from dataclasses import asdict

import numpy as np
from rich.console import Console
from rich.table import Table

from cadelac.control import BuildOptions, EKFMPCController, MPCSettings, ekf_mpc
from cadelac.control.ekf import ExternalForceEKF
from cadelac.control.settings import EKFSettings
from cadelac.io import EpisodeRecord, open_dataset
from cadelac.robot import NominalModel, get_robot

Q_FORCE = (0.01, 0.1, 1.0, 10.0, 100.0)
Q_TORQUE = (0.001, 0.01, 0.1, 1.0)
Q_VELOCITY = (0.001, 0.01, 0.1)
R_MEASUREMENT = (0.01, 1e-4)


def training_episodes(path: str, count: int) -> list[EpisodeRecord]:
    """``count`` episodes of the train split, spread evenly over its loaded environments."""
    with open_dataset(path) as ds:
        names = [n for n in ds.episode_names_in("train")]
        by_env: dict[int, list[str]] = {}
        for name in names:
            ep = ds.episode(name, dtype=np.float64)
            if ep.payload_mass > 0.0:
                by_env.setdefault(ep.env_id, []).append(name)
        envs = sorted(by_env)
        picks = [envs[i] for i in np.linspace(0, len(envs) - 1, count).round().astype(int)]
        chosen, used = [], {e: 0 for e in envs}
        for env in picks:
            chosen.append(by_env[env][used[env] % len(by_env[env])])
            used[env] += 1
        return [ds.episode(n, dtype=np.float64) for n in chosen]


def replay(ekf: ExternalForceEKF, ep: EpisodeRecord) -> np.ndarray:
    """The filter's residual-torque estimate ``-tau_ext`` at every sample (T, nq), fed the
    recorded measurements (an external torque *helps* the motors: ``tau_res = -tau_ext``, as
    ``cadelac eval`` scores it)."""
    out = np.empty_like(ep.tau_res)
    ekf.reset(ep.q[0], ep.qd[0])
    tau_prev = None
    for k in range(ep.num_samples):
        est = ekf.update(ep.q[k], ep.qd[k], tau_prev)
        out[k] = -est.tau_ext
        tau_prev = ep.tau[k]
    return out


def score(ekf: ExternalForceEKF, episodes: list[EpisodeRecord]) -> tuple[float, np.ndarray]:
    """Mean over joints of the episode-mean RMSE ratio, and the per-joint ratios."""
    ratios = []
    for ep in episodes:
        est = replay(ekf, ep)
        if not np.all(np.isfinite(est)):
            return float("inf"), np.full(ep.tau_res.shape[1], np.inf)
        rmse = np.sqrt(np.mean(np.square(est - ep.tau_res), axis=0))
        rms = np.sqrt(np.mean(np.square(ep.tau_res), axis=0))
        ratios.append(rmse / np.maximum(rms, 1e-9))
    per_joint = np.mean(ratios, axis=0)
    return float(per_joint.mean()), per_joint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", required=True, help="a collected dataset (its train split is used)")
    ap.add_argument("--episodes", type=int, default=24)
    ap.add_argument("--json", default=None, help="write every configuration's score here")
    args = ap.parse_args()

    with open_dataset(args.data) as ds:
        attrs = ds.attrs
    spec = get_robot(attrs.robot)
    nominal = NominalModel.for_world(spec, attrs.world)
    ctrl = ekf_mpc(nominal, MPCSettings(build=BuildOptions()))
    assert isinstance(ctrl, EKFMPCController)
    mpc = ctrl.mpc
    episodes = training_episodes(args.data, args.episodes)
    con = Console()
    con.print(
        f"{len(episodes)} training episodes of {args.data} "
        f"(envs {sorted({e.env_id for e in episodes})}), world {attrs.world}"
    )

    grid: list[EKFSettings] = [EKFSettings()]  # the paper's, first
    for qf, qv, r in itertools.product(Q_FORCE, Q_VELOCITY, R_MEASUREMENT):
        grid.append(EKFSettings(q_force=qf, q_velocity=qv, r_measurement=r))
    for qf, qt, qv, r in itertools.product(Q_FORCE, Q_TORQUE, Q_VELOCITY, R_MEASUREMENT):
        grid.append(
            EKFSettings(wrench=True, q_force=qf, q_torque=qt, q_velocity=qv, r_measurement=r)
        )

    rows = []
    t0 = time.perf_counter()
    for settings in grid:
        ekf = ExternalForceEKF(nominal, mpc.simulate_interval, mpc.model.ode.layout, settings)
        s, per_joint = score(ekf, episodes)
        rows.append({"settings": asdict(settings), "score": s, "per_joint": per_joint.tolist()})
    con.print(f"{len(grid)} configurations in {time.perf_counter() - t0:.0f} s")

    table = Table(
        title="residual-torque RMSE / RMS(tau_res) on training episodes (lower is better)"
    )
    for c in ("filter", "q_force", "q_torque", "q_velocity", "r", "score", "per joint"):
        table.add_column(c, justify="right")
    paper = rows[0]
    best = {
        form: min((r for r in rows if r["settings"]["wrench"] == form), key=lambda r: r["score"])
        for form in (False, True)
    }
    for label, r in (("paper", paper), ("best force", best[False]), ("best wrench", best[True])):
        st = r["settings"]
        table.add_row(
            label,
            f"{st['q_force']:g}",
            f"{st['q_torque']:g}" if st["wrench"] else "-",
            f"{st['q_velocity']:g}",
            f"{st['r_measurement']:g}",
            f"{r['score']:.3f}",
            ", ".join(f"{x:.2f}" for x in r["per_joint"]),
        )
    con.print(table)
    st = (
        best[True]["settings"]
        if best[True]["score"] <= best[False]["score"]
        else best[False]["settings"]
    )
    keys = ("wrench", "q_force", "q_torque", "q_velocity", "r_measurement")
    flags = " ".join(
        f"-o ekf.{k}={str(st[k]).lower() if isinstance(st[k], bool) else st[k]}" for k in keys
    )
    con.print(f"select it with: cadelac eval --controller ekf-paper {flags}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"data": args.data, "episodes": [e.name for e in episodes], "rows": rows},
                f,
                indent=1,
            )


if __name__ == "__main__":
    main()
