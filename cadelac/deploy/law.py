"""The hardware control law, re-exported for the robot backends.

It lives in :mod:`cadelac.hardware_law` so that the simulated evaluation (``robot`` mode)
and every deploy backend call the same function without importing each other.
"""

from cadelac.hardware_law import PAPER_KD, PAPER_KP, hardware_torque

__all__ = ["PAPER_KD", "PAPER_KP", "hardware_torque"]
