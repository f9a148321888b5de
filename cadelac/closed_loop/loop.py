"""The control-period loop shared by ``collect`` and ``evaluate``.

One period ``k`` of a simulated closed loop, at the control rate ``1 / dt``:

1. measure ``(q_k, qd_k)`` (with the world's sensor noise) and record it;
2. ``observe(k, q, qd)`` — a caller's look at the states recorded so far (an evaluation
   scores its policy's prediction of sample ``k - 1`` here, once ``qd_k`` closes it);
3. ``u_k = control(k, measurement, tau_{k-1})`` — the controller's torque [N·m];
4. ``tau_k, qdd_true_k = actuate(k, u_k)`` — apply it over ``[t_k, t_k + dt)``:
   :class:`ZeroOrderHold` (the paper's simulation study) or :class:`HardwareLaw` (the
   paper's 1 kHz robot law around a held feed-forward);
5. stop if the world has diverged (:class:`~cadelac.closed_loop.divergence.DivergenceCheck`).

After ``T`` periods the state ``(q_T, qd_T)`` that closes the last period is measured too,
so the trace holds ``T + 1`` states for ``T`` torques, as
:func:`~cadelac.closed_loop.records.measured_record` expects. The order of the calls is
part of the contract: the sensor noise comes from the world's random stream, so a caller
that measured at another point would get other data for the same seed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np

from cadelac.closed_loop.divergence import DivergenceCheck
from cadelac.policies.law import hardware_torque
from cadelac.sim.world import ArmSim, Measurement

Control = Callable[[int, Measurement, "np.ndarray | None"], np.ndarray]
"""``(k, measurement, tau_prev) -> u_k`` [N·m]; ``tau_prev`` is the torque applied over the
previous period (its mean), None at ``k = 0``."""

Observe = Callable[[int, np.ndarray, np.ndarray], None]
"""``(k, q, qd)`` with the states of periods ``0..k`` recorded (rows past ``k`` are not yet)."""


class Reference(Protocol):
    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class Actuate(Protocol):
    def __call__(self, k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply ``u`` over period ``k``; return the mean applied torque [N·m] and the true
        acceleration at the start of the period [rad/s²], both (nq,)."""
        ...


class ZeroOrderHold:
    """``u_k`` held for the whole control period (every physics substep)."""

    def __init__(self, sim: ArmSim) -> None:
        self.sim = sim

    def __call__(self, k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return u, self.sim.step(u)


class HardwareLaw:
    """The paper's robot law simulated at the physics rate around a held feed-forward.

    At each physics step ``i`` of period ``k`` (time ``t_k + i h``, ``h`` the physics step)
    the arm receives ``clip(u_k + Kp (q_ref - q) + Kd (qd_ref - qd), ±tau_max)`` [N·m] with
    the reference at that instant and the true (noise-free) state; the simulator has no
    internal gravity compensation, so nothing is subtracted (``g_nom=None`` in
    :func:`~cadelac.policies.law.hardware_torque`). The logged torque is the mean command
    over the period and ``qdd_true`` the acceleration of its first physics step.

    Args:
        sim: the world.
        reference: the reference trajectory, evaluated at the physics instants.
        t: the control instants ``t_k`` [s] (indexed by ``k``).
        kp, kd: diagonal gains [N·m/rad], [N·m·s/rad], (nq,).
        tau_max: torque limits [N·m], (nq,).
    """

    def __init__(
        self,
        sim: ArmSim,
        reference: Reference,
        t: np.ndarray,
        kp: np.ndarray,
        kd: np.ndarray,
        tau_max: np.ndarray,
    ) -> None:
        self.sim, self.reference, self.t = sim, reference, t
        self.kp, self.kd, self.tau_max = kp, kd, tau_max
        self.substeps = sim.config.substeps
        self.fine_t = np.arange(self.substeps) * sim.config.physics_dt

    def __call__(self, k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sim, nq = self.sim, self.sim.nq
        qr, qdr, _ = self.reference.evaluate(self.t[k] + self.fine_t)
        applied = np.zeros(nq)
        qdd_true = np.zeros(nq)
        for i in range(self.substeps):
            q_i, qd_i = sim.data.qpos[:nq], sim.data.qvel[:nq]
            cmd = hardware_torque(u, q_i, qd_i, qr[i], qdr[i], self.kp, self.kd, g_nom=None)
            cmd = np.clip(cmd, -self.tau_max, self.tau_max)
            acc = sim.step(cmd, substeps=1)
            if i == 0:
                qdd_true = acc
            applied += cmd
        return applied / self.substeps, qdd_true


class Trace(NamedTuple):
    """What a closed loop recorded.

    Attributes:
        q, qd: measured states (T + 1, nq) [rad], [rad/s]; rows past ``periods`` are zero.
        tau: torque applied over each period (T, nq) [N·m].
        qdd_true: the world's acceleration at the start of each period (T, nq) [rad/s²].
        periods: control periods run: ``T``, or ``k + 1`` when the world diverged in
            period ``k`` (then ``q[k + 1]`` is not measured).
        diverged: whether the loop stopped on the divergence check.
    """

    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    qdd_true: np.ndarray
    periods: int
    diverged: bool


def run_closed_loop(
    sim: ArmSim,
    periods: int,
    control: Control,
    actuate: Actuate,
    check: DivergenceCheck,
    *,
    observe: Observe | None = None,
) -> Trace:
    """Run ``periods`` control periods of ``sim`` (the steps of the module docstring)."""
    nq = sim.nq
    T = periods
    q = np.zeros((T + 1, nq))
    qd = np.zeros((T + 1, nq))
    tau = np.zeros((T, nq))
    qdd_true = np.zeros((T, nq))
    for k in range(T + 1):
        meas = sim.measure()
        q[k], qd[k] = meas.q, meas.qd
        if observe is not None:
            observe(k, q, qd)
        if k == T:
            break
        u = control(k, meas, tau[k - 1] if k > 0 else None)
        tau[k], qdd_true[k] = actuate(k, u)
        if check.diverged(sim):
            return Trace(q, qd, tau, qdd_true, k + 1, True)
    return Trace(q, qd, tau, qdd_true, T, False)
