"""The hardware control law of the paper (Sec. IV-B): the simulated evaluation's ``robot``
mode and every deploy backend call this one function.

At 1 kHz the robot is commanded

    tau_cmd = tau_MPC + Kp (q_ref - q) + Kd (qd_ref - qd) - g_nom(q)            [N·m]

with the MPC feed-forward ``tau_MPC`` (a full inverse-dynamics torque that includes
gravity) updated at 50 Hz and held in between. A Franka compensates gravity itself, so
``g_nom(q)`` is subtracted to avoid compensating it twice; for a simulator without internal
gravity compensation pass ``g_nom=None``. The gains are small (paper, Appendix B) and only
regularise the command.
"""

from __future__ import annotations

import numpy as np

from cadelac.control.settings import PAPER_KD, PAPER_KP

__all__ = ["PAPER_KD", "PAPER_KP", "hardware_torque"]


def hardware_torque(
    tau_ff: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    q_ref: np.ndarray,
    qd_ref: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    g_nom: np.ndarray | None = None,
) -> np.ndarray:
    """``tau_ff + kp (q_ref - q) + kd (qd_ref - qd) - g_nom`` [N·m], shape (nq,).

    Args:
        tau_ff: feed-forward torque (the MPC's, gravity included) [N·m], (nq,).
        q, qd: measured joint positions [rad] and velocities [rad/s], (nq,).
        q_ref, qd_ref: reference at the current 1 kHz instant, (nq,).
        kp, kd: diagonal gains [N·m/rad], [N·m·s/rad], (nq,).
        g_nom: nominal gravity torque ``g(q)`` the robot already adds itself [N·m], or
            ``None`` when nothing compensates gravity internally.

    Not clamped: the robot backend clamps and rate-limits every command.
    """
    tau = tau_ff + kp * (q_ref - q) + kd * (qd_ref - qd)
    if g_nom is not None:
        tau = tau - g_nom
    return np.asarray(tau, dtype=float)
