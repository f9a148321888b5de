"""How far franky-sim's FR3 is from the FR3 that cadelac trains in: the model gap of the
zero-shot transfer, measured before any controller runs.

Three FR3 models meet in a transfer run:

* **ours**: cadelac's nominal model, Pinocchio on franky-sim's ``assets/fr3.urdf`` (arm,
  hand and locked fingers, Franka's ``franka_description`` inertials) plus the rotor
  inertia (armature) of ``cadelac.robot.joints``. Our own MuJoCo world is built from it.
* **franky-sim's world**: the MuJoCo model franky-sim integrates, ``assets/fr3.xml``
  (MuJoCo Menagerie's FR3 inertials, identified armature, damping and friction).
* **franky-sim's gravity compensation**: what it adds to every torque command, as a real
  Franka does: Pinocchio on ``assets/fr3_clean.urdf`` plus a 0.73 kg hand
  (``RobotParameters``).

The deploy sends ``tau - g_ours(q)`` and the robot adds ``g_fs(q)``, so the arm receives
``tau + (g_fs - g_ours)``; the world needs ``g_mj``. The gravity residual the transferred
model never saw is therefore ``g_mj - g_fs`` (``g_ours`` cancels), and the inertia residual is
``M_mj - M_ours``. For scale the script prints what the 2.3 kg payload
adds (``ΔH`` and ``Δg``), the lemniscate's heaviest case
(its centre of mass, ``LEMNISCATE_COM``, in the flange frame).

Statistics are over ``--samples`` configurations drawn uniformly inside the FR3's joint
limits (seed ``--seed``): RMS and max over configurations, per joint. Joint dynamics
(armature, damping, frictionloss) are read from ``fr3.xml`` and set beside ours.

Usage::

    .venv/bin/python bench/bench_world_gap.py [--samples 2000] [--seed 0] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from cadelac.robot import NominalModel, get_robot
from cadelac.robot.fr3 import franky_sim_asset
from cadelac.robot.payload import Payload
from cadelac.scenarios.lemniscate import LEMNISCATE_COM

FS_HAND_MASS = 0.73  # [kg] franky-sim RobotParameters.ee_mass
FS_HAND_COM = (-0.01, 0.0, 0.03)  # [m] in link8, RobotParameters.ee_com
FS_HAND_INERTIA = np.diag([0.001, 0.0025, 0.0017])  # [kg m²] RobotParameters.ee_inertia
PAYLOAD = Payload(2.3, LEMNISCATE_COM)  # the lemniscate's heaviest case


class MujocoFR3:
    """franky-sim's ``fr3.xml``: ``M(q)`` (armature included) and ``g(q)`` of the arm's joints."""

    def __init__(self, xml: Path, joint_names: tuple[str, ...]) -> None:
        spec = mujoco.MjSpec.from_file(str(xml))
        spec.meshdir = str(xml.parent / "meshes")  # franky-sim's scene sets this meshdir too
        self.model = spec.compile()
        self.model.opt.gravity[:] = (0.0, 0.0, -9.81)
        self.data = mujoco.MjData(self.model)
        ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in joint_names]
        if min(ids) < 0:
            raise SystemExit(f"{xml} lacks one of the joints {joint_names}")
        self.qpos = np.array([self.model.jnt_qposadr[i] for i in ids])
        self.dof = np.array([self.model.jnt_dofadr[i] for i in ids])

    def set(self, q: np.ndarray) -> None:
        self.data.qpos[:] = self.model.qpos0
        self.data.qpos[self.qpos] = q
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        self.set(q)
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, self.data, full)
        return full[np.ix_(self.dof, self.dof)]

    def gravity(self, q: np.ndarray) -> np.ndarray:
        self.set(q)  # qvel = 0: the bias force is gravity alone
        return self.data.qfrc_bias[self.dof].copy()

    def joint_dynamics(self) -> dict[str, list[float]]:
        m = self.model
        return {
            "armature": m.dof_armature[self.dof].tolist(),
            "damping": m.dof_damping[self.dof].tolist(),
            "frictionloss": m.dof_frictionloss[self.dof].tolist(),
        }

    def arm_mass(self) -> float:
        return float(np.sum(self.model.body_mass))


class FrankySimGravity:
    """franky-sim's own gravity compensation: ``fr3_clean.urdf`` plus its 0.73 kg hand."""

    def __init__(self, urdf: Path) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf))
        frame = self.model.frames[self.model.getFrameId("link8")]
        hand = pin.Inertia(FS_HAND_MASS, np.array(FS_HAND_COM), FS_HAND_INERTIA)
        self.model.inertias[frame.parentJoint] += frame.placement.act(hand)
        self.model.gravity.linear = np.array([0.0, 0.0, -9.81])
        self.data = self.model.createData()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def arm_mass(self) -> float:
        return float(sum(i.mass for i in self.model.inertias))


def _stats(x: np.ndarray) -> dict[str, list[float]]:
    return {
        "rms": np.sqrt(np.mean(x**2, axis=0)).round(4).tolist(),
        "max": np.max(np.abs(x), axis=0).round(4).tolist(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.samples < 1:
        raise SystemExit("--samples must be >= 1")

    spec = get_robot("fr3")
    ours = NominalModel(spec, armature=True)
    loaded = ours.with_payload(PAYLOAD)
    mj = MujocoFR3(franky_sim_asset("fr3.xml"), spec.joint_names)
    fs = FrankySimGravity(franky_sim_asset("fr3_clean.urdf"))

    rng = np.random.default_rng(args.seed)
    qs = rng.uniform(spec.q_lower, spec.q_upper, size=(args.samples, spec.nq))
    g_ours, g_mj, g_fs, dg_payload = [], [], [], []
    m_ours, m_mj, dm_payload = [], [], []
    for q in qs:
        g_ours.append(ours.gravity(q))
        g_mj.append(mj.gravity(q))
        g_fs.append(fs.gravity(q))
        dg_payload.append(loaded.gravity(q) - g_ours[-1])
        m_ours.append(ours.mass_matrix(q))
        m_mj.append(mj.mass_matrix(q))
        dm_payload.append(loaded.mass_matrix(q) - m_ours[-1])
    g_o, g_m, g_f = np.array(g_ours), np.array(g_mj), np.array(g_fs)
    mo, mm, dmp = np.array(m_ours), np.array(m_mj), np.array(dm_payload)
    diag = np.arange(spec.nq)

    report = {
        "samples": args.samples,
        "seed": args.seed,
        "total_mass_kg": {
            "ours (fr3.urdf, hand and fingers)": round(
                float(sum(i.mass for i in ours.model.inertias)), 4
            ),
            "franky-sim world (fr3.xml, all bodies)": round(mj.arm_mass(), 4),
            "franky-sim gravity model (fr3_clean.urdf + 0.73 kg hand)": round(fs.arm_mass(), 4),
        },
        "joint_dynamics": {
            "ours": {
                "armature": list(spec.joint_dynamics.armature),
                "damping": list(spec.joint_dynamics.damping),
                "frictionloss": list(spec.joint_dynamics.frictionloss),
            },
            "franky-sim fr3.xml": mj.joint_dynamics(),
        },
        "gravity_Nm": {
            "unseen residual g_mj - g_fs": _stats(g_m - g_f),
            "g_mj - g_ours": _stats(g_m - g_o),
            "g_fs - g_ours": _stats(g_f - g_o),
            "2.3 kg payload's Δg": _stats(np.array(dg_payload)),
        },
        "mass_matrix_diag_kgm2": {
            "M_mj - M_ours": _stats(mm[:, diag, diag] - mo[:, diag, diag]),
            "relative (M_mj - M_ours) / M_ours": _stats(
                (mm[:, diag, diag] - mo[:, diag, diag]) / mo[:, diag, diag]
            ),
            "2.3 kg payload's ΔH": _stats(dmp[:, diag, diag]),
        },
        "mass_matrix_frobenius_relative": {
            "median": round(
                float(
                    np.median(
                        np.linalg.norm(mm - mo, axis=(1, 2)) / np.linalg.norm(mo, axis=(1, 2))
                    )
                ),
                4,
            ),
            "payload median": round(
                float(
                    np.median(np.linalg.norm(dmp, axis=(1, 2)) / np.linalg.norm(mo, axis=(1, 2)))
                ),
                4,
            ),
        },
    }
    print(json.dumps(report, indent=2))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
