"""The hardware law: tau_MPC + Kp (q_ref - q) + Kd (qd_ref - qd) - g_nom(q)."""

import numpy as np

from cadelac.control import settings
from cadelac.policies.law import PAPER_KD, PAPER_KP, hardware_torque
from cadelac.robot import NominalModel, get_robot


def test_law_matches_the_paper_equation() -> None:
    rng = np.random.default_rng(0)
    tau_ff, q, qd, q_ref, qd_ref, g = (rng.normal(size=7) for _ in range(6))
    kp, kd = np.asarray(PAPER_KP), np.asarray(PAPER_KD)
    expected = tau_ff + kp * (q_ref - q) + kd * (qd_ref - qd) - g
    np.testing.assert_allclose(hardware_torque(tau_ff, q, qd, q_ref, qd_ref, kp, kd, g), expected)
    # Without internal gravity compensation nothing is subtracted.
    np.testing.assert_allclose(
        hardware_torque(tau_ff, q, qd, q_ref, qd_ref, kp, kd), expected + g, atol=1e-12
    )


def test_paper_gains() -> None:
    assert PAPER_KP == (10, 10, 10, 10, 5, 5, 2)
    assert PAPER_KD == (2.5, 2.5, 2.5, 2.5, 1.5, 1.5, 1.5)
    # One definition: the MPC's PD fallback and the 1 kHz law share it.
    assert PAPER_KP is settings.PAPER_KP and PAPER_KD is settings.PAPER_KD


def test_at_rest_on_reference_the_robot_frame_command_is_the_non_gravity_part() -> None:
    nominal = NominalModel(get_robot("panda"))
    q = nominal.spec.q_home
    g = nominal.gravity(q)
    z = np.zeros(7)
    # An MPC holding the arm at rest asks for exactly g: the robot already adds it.
    tau = hardware_torque(g, q, z, q, z, np.asarray(PAPER_KP), np.asarray(PAPER_KD), g)
    np.testing.assert_allclose(tau, 0.0, atol=1e-12)
