"""Nonlinear tracking MPC solved by one SQP real-time iteration (RTI) per control step.

Problem (the paper's Eq. (8), Sec. IV-B), ``x = [qd, q]``, ``u = tau``:

    min  Σ_{i=0..N} ||x_ref,i - x_i||²_Q + Σ_{i=0..N-1} ||u_i - u_ref,i||²_R
    s.t. x_0 = x̂,  x_{i+1} = F(x_i, u_i; p),  -tau_max <= u_i <= tau_max

``F`` is RK4 over ``dt`` of the prediction model (:mod:`cadelac.control.prediction_models`)
with ``p`` (payload, ``tau_ext`` or context ``z``) constant over the horizon. Each step:
shift the previous solution (warm start), set ``x_0 = x̂``, linearise every interval in one
compiled call (:mod:`cadelac.control.rti_prep`), solve the Gauss–Newton QP with HPIPM
(:mod:`cadelac.control.ocp_qp`), take the full step and apply ``u_0``.

Torque cost: with ``u_ref = 0`` (the paper's formula read literally) every stage pays
``R·g(q)²`` for merely holding the arm against gravity, so the optimum trades position
error against gravity torque: with R = 0.2 on the 87 N·m joints that is a steady bias of
about 1e-2 rad on the shoulder, and a lag during fast motion where the needed torque is
large. ``torque_cost="feedforward"`` (default) uses ``u_ref`` = the prediction model's own
inverse dynamics of the reference (``qdd_ref`` by forward differences of ``qd_ref``), so R
only regularises the *deviation* from the torque the model says the reference needs; both
are available and ``tests/control/test_mpc_tracking.py`` measures the difference.

Robustness: a failed or non-finite QP (or model evaluation) falls back to the shifted
previous plan while one remains, else to gravity compensation plus PD; every torque is
clamped to the limits, and the result says which path produced it.
"""

from __future__ import annotations

import time
from typing import Literal, NamedTuple

import casadi as ca
import numpy as np

from cadelac.control.ocp_qp import HpipmSolver, OcpQpLayout
from cadelac.control.prediction_models import PredictionModel
from cadelac.control.rti_prep import load_prep_functions
from cadelac.control.settings import MPCSettings
from cadelac.errors import ConfigError

StepStatus = Literal["ok", "fallback_shift", "fallback_pd"]
FailureKind = Literal["status", "nan"]


class MPCStepResult(NamedTuple):
    """What one control step did.

    Attributes:
        tau: applied torque (nq,) [N·m], always within the limits.
        status: ``"ok"`` (QP solved), ``"fallback_shift"`` (previous plan's next input) or
            ``"fallback_pd"`` (gravity compensation + PD).
        qp_success: whether the QP solver reported success with finite data.
        qp_iterations: HPIPM interior-point iterations (summed over SQP iterations).
        sqp_iterations: SQP iterations run this step (1 in steady state).
        t_total: wall time of the whole step [s].
        t_model: model evaluation + discretisation + QP assembly (compiled call) [s].
        t_qp: QP solve [s].
        fallbacks: fallback steps since construction.
        defect: max |x_{k+1} - F(x_k, u_k)| of the warm start before the QP (RTI residual).
        x_pred: predicted states (N+1, 2 nq) = [qd, q] after the step.
        u_pred: planned torques (N, nq) [N·m].
        tau_ext: external torque used by the model (nq,) [N·m], or None.
    """

    tau: np.ndarray
    status: StepStatus
    qp_success: bool
    qp_iterations: int
    sqp_iterations: int
    t_total: float
    t_model: float
    t_qp: float
    fallbacks: int
    defect: float
    x_pred: np.ndarray
    u_pred: np.ndarray
    tau_ext: np.ndarray | None = None


class MPCController:
    """SQP-RTI tracking MPC on a :class:`PredictionModel`.

    Usage::

        ctrl = MPCController(model, MPCSettings())
        ctrl.reset(q, qd)
        out = ctrl.step(q, qd, q_ref, qd_ref, z=z)   # q_ref, qd_ref: (N+1, nq)
        apply(out.tau)
    """

    def __init__(self, model: PredictionModel, settings: MPCSettings | None = None) -> None:
        self.model = model
        self.settings = s = settings or MPCSettings()
        ode = model.ode
        self.nq, self.nx, self.nu = ode.nq, ode.nx, ode.nu
        if len(s.r_weight) != self.nq:
            raise ConfigError(f"settings are for {len(s.r_weight)} joints, the arm has {self.nq}")
        self.N = N = s.horizon
        self.dt = s.dt
        self.tau_max = np.asarray(
            model.nominal.spec.tau_limit if s.tau_max is None else s.tau_max, dtype=float
        ).copy()
        self.kp = np.asarray(s.fallback_kp, dtype=float)
        self.kd = np.asarray(s.fallback_kd, dtype=float)
        fns, self.build_info = load_prep_functions(
            ode,
            N,
            s.dt,
            s.integrator_steps,
            s.residual_sensitivity == "frozen",
            s.build,
            s.jacobian_stride,
        )
        self._fns = fns
        self.layout = OcpQpLayout(N, self.nx, self.nu)
        self.qp = HpipmSolver(
            self.layout,
            self.layout.hessian_diagonal(s.Q, s.R),
            mode=s.qp_mode,
            max_iter=s.qp_max_iter,
            tol=s.qp_tol,
        )
        self._u_idx = self.layout.u_index()
        self._x_idx = self.layout.x_index()
        # Warm start and references, (N+1, nx) / (N, nu) row-major: the flat memory is the
        # column-major (nx, N+1) matrix CasADi expects, so `.ravel()` is free.
        self.X = np.zeros((N + 1, self.nx))
        self.U = np.zeros((N, self.nu))
        self.Xr = np.zeros((N + 1, self.nx))
        self._p = np.zeros(ode.layout.size)
        # Q, R, tau_max and the residual's weights theta (size 0 unless parametric): built
        # once, passed by reference at every call.
        self._consts = [ca.DM(s.Q), ca.DM(s.R), ca.DM(self.tau_max), ca.DM(model.theta)]
        self._w_ff = 1.0 if s.torque_cost == "feedforward" else 0.0
        self._prep = fns["rti_prepare"]
        self._stage_fn = fns["rk4_stage"]
        self.fallback_count = 0
        self._consecutive_failures = 0
        self._has_plan = False
        self._initialised = False
        self._shift_pending = False
        self._inject: list[FailureKind] = []

    # --- public API -------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.model.name

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Forget the previous plan; warm start = hold ``(q, qd)`` with gravity torque."""
        q, qd = self._state(q, qd)
        self.X[:] = np.r_[qd, q]
        self.U[:] = np.clip(self.model.gravity_model().gravity(q), -self.tau_max, self.tau_max)
        self._has_plan = False
        self._initialised = True
        self._shift_pending = False
        self._consecutive_failures = 0

    def inject_failure(self, count: int = 1, kind: FailureKind = "status") -> None:
        """Make the next ``count`` QP solves fail (``"status"``: reported failure; ``"nan"``:
        a non-finite solution) to exercise the fallbacks."""
        if kind not in ("status", "nan") or count < 0:
            raise ConfigError(f"invalid failure injection ({count}, {kind!r})")
        self._inject.extend([kind] * count)

    def step(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        *,
        z: np.ndarray | None = None,
        tau_ext: np.ndarray | None = None,
        qdd_ref: np.ndarray | None = None,
    ) -> MPCStepResult:
        """One control step: the torque to apply now.

        Args:
            q, qd: measured state (nq,) [rad], [rad/s].
            q_ref, qd_ref: reference at the N+1 horizon nodes, (N+1, nq), spaced by dt.
            z: context of the residual model (CaDeLaC only), (nz,).
            tau_ext: external joint torque (EKF model only), (nq,) [N·m].
            qdd_ref: reference accelerations (N, nq) [rad/s²] for the feed-forward torque
                reference; default: forward differences of ``qd_ref``.

        Raises:
            ConfigError: on wrong shapes, non-finite inputs or a context the model rejects.
        """
        t0 = time.perf_counter()
        q, qd = self._state(q, qd)
        q_ref, qd_ref = self._reference(q_ref, qd_ref)
        self._p[:] = self.model.parameters(z=z, tau_ext=tau_ext)
        if not self._initialised:
            self.reset(q, qd)
        if self._shift_pending:
            self._shift()
        self.X[0, : self.nq] = qd
        self.X[0, self.nq :] = q
        self.Xr[:, : self.nq] = qd_ref
        self.Xr[:, self.nq :] = q_ref
        t_model = t_qp = 0.0
        a_ref = self._accelerations(qd_ref, qdd_ref)
        n_sqp = self.settings.first_iterations if not self._has_plan else 1
        ok = True
        iters = 0
        defect = 0.0
        for it in range(n_sqp):
            tm = time.perf_counter()
            a, b, g, lbx, ubx, check, dfct, _ = self._prep.call(
                [self.X.T, self.U.T, self._p, self.Xr.T, a_ref.T, self._w_ff, *self._consts]
            )
            t1 = time.perf_counter()
            t_model += t1 - tm
            finite = bool(np.isfinite(float(check)))
            if it == 0:
                defect = float(dfct) if finite else float("inf")
            injected = self._inject.pop(0) if self._inject else None
            if finite and injected != "status":
                solved, k, dx = self.qp.solve(g, a, b, lbx, ubx)
                iters += max(k, 0)
            else:
                solved, dx = False, np.full(self.layout.n_var, np.nan)
            if injected == "nan":
                dx = np.full(self.layout.n_var, np.nan)
            t_qp += time.perf_counter() - t1
            ok = finite and solved and bool(np.isfinite(dx).all())
            if not ok:
                break
            self.U += dx[self._u_idx]
            self.X[1:] += dx[self._x_idx]
        if ok:
            tau = self.U[0].copy()
            status: StepStatus = "ok"
            self._has_plan = True
            self._consecutive_failures = 0
        else:
            tau, status = self._fallback(q, qd, q_ref[0], qd_ref[0])
        tau = np.clip(tau, -self.tau_max, self.tau_max)
        self._shift_pending = True
        return MPCStepResult(
            tau=tau,
            status=status,
            qp_success=ok,
            qp_iterations=iters,
            sqp_iterations=n_sqp if ok else it + 1,
            t_total=time.perf_counter() - t0,
            t_model=t_model,
            t_qp=t_qp,
            fallbacks=self.fallback_count,
            defect=defect,
            x_pred=self.X.copy(),
            u_pred=self.U.copy(),
            tau_ext=None if tau_ext is None else np.asarray(tau_ext, dtype=float).copy(),
        )

    def simulate_interval(self, x: np.ndarray, u: np.ndarray, p: np.ndarray | None = None):
        """The model's discrete step ``(x_next, A, B)`` at ``x = [qd, q]``, ``u`` [N·m] with
        parameters ``p`` (default: this step's), as numpy arrays."""
        pp = self._p if p is None else p
        xn, A, B = self._stage_fn(x, u, pp, self._consts[3])
        return np.asarray(xn).ravel(), np.asarray(A), np.asarray(B)

    # --- internals --------------------------------------------------------------------------
    def _state(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(q, dtype=float).reshape(-1)
        qd = np.asarray(qd, dtype=float).reshape(-1)
        if q.shape != (self.nq,) or qd.shape != (self.nq,):
            raise ConfigError(f"q and qd must have shape ({self.nq},), got {q.shape}, {qd.shape}")
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise ConfigError("the measured state is not finite")
        return q, qd

    def _reference(self, q_ref: np.ndarray, qd_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = (self.N + 1, self.nq)
        q_ref = np.asarray(q_ref, dtype=float)
        qd_ref = np.asarray(qd_ref, dtype=float)
        if q_ref.shape != shape or qd_ref.shape != shape:
            raise ConfigError(
                f"q_ref and qd_ref must have shape {shape} (N+1 nodes at dt), got "
                f"{q_ref.shape}, {qd_ref.shape}"
            )
        if not (np.isfinite(q_ref).all() and np.isfinite(qd_ref).all()):
            raise ConfigError("the reference is not finite")
        return q_ref, qd_ref

    def _accelerations(self, qd_ref: np.ndarray, qdd_ref: np.ndarray | None) -> np.ndarray:
        """Reference accelerations (N, nq) [rad/s²]: given, or forward differences."""
        if qdd_ref is None:
            return np.diff(qd_ref, axis=0) / self.dt
        qdd_ref = np.asarray(qdd_ref, dtype=float)
        if qdd_ref.shape != (self.N, self.nq) or not np.isfinite(qdd_ref).all():
            raise ConfigError(f"qdd_ref must be finite with shape {(self.N, self.nq)}")
        return qdd_ref

    def _shift(self) -> None:
        """Warm start: drop the first node, repeat the last."""
        self.X[:-1] = self.X[1:]
        self.U[:-1] = self.U[1:]
        self._shift_pending = False

    def _fallback(
        self, q: np.ndarray, qd: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray
    ) -> tuple[np.ndarray, StepStatus]:
        self.fallback_count += 1
        self._consecutive_failures += 1
        # After the shift, U[0] of the warm start is the previous plan's input for *now*.
        usable = (
            self._has_plan
            and self._consecutive_failures < self.N
            and np.isfinite(self.U).all()
            and np.isfinite(self.X).all()
        )
        if usable:
            return self.U[0].copy(), "fallback_shift"
        g = self.model.gravity_model().gravity(q)
        tau = g + self.kp * (q_ref - q) + self.kd * (qd_ref - qd)
        # Restart the plan from the measurement; the next step re-linearises from scratch.
        self.X[:] = np.r_[qd, q]
        self.U[:] = np.clip(g, -self.tau_max, self.tau_max)
        self._has_plan = False
        return tau, "fallback_pd"
