"""MuJoCo world: torque-controlled arm, payload at the end-effector, zero-order-hold control."""

from cadelac.sim.world import ArmSim, Measurement, SimConfig

__all__ = ["ArmSim", "Measurement", "SimConfig"]
