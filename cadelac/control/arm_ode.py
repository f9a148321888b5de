"""The MPC's continuous-time model: forward dynamics of nominal + payload + external torque +
residual, with its *explicit* Jacobian (never differentiated through a symbolic solve).

State ``x = [qd, q]`` (2 nq), input ``u = tau`` (nq) [N·m], parameters ``p`` (see
:class:`ParameterLayout`): ``[tau_ext (nq) [N·m], payload mass [kg], payload CoM (3) [m],
z (nz)]``, all held constant over the horizon. The model is

    M(q) qdd = u + tau_ext - n(q, qd) - n~(q, qd, z),   M = H(q; payload) + H~(q, z)

(``n = C qd + g`` nominal from the symbolic RNEA, ``n~ = c~ + g~ + d~`` the residual). A
parametric residual (weights as an input, see :mod:`cadelac.control.residual`) adds one
last input ``theta`` (``n_theta``,) to every function built here; it is kept out of ``p``
because it is set once per model, not per step. With the
inverse dynamics ``ID(q, qd, a) = RNEA(q, qd, a) + tau~(q, qd, a, z)`` (affine in ``a``) the
Jacobian follows from implicit differentiation at ``a = qdd``:

    d qdd / d(q, qd) = -M^-1 ∂ID/∂(q, qd) |_{a = qdd},     d qdd / d u = M^-1

``M`` is factorised once by a hand-written Cholesky ``M = L Lᵀ``
(:mod:`cadelac.control.sx_linalg`) and every solve reuses it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from cadelac.codegen.delan_kernel import DeLaNKernels
from cadelac.control.residual import ResidualFunctions
from cadelac.control.sx_linalg import cholesky_solve_sx, cholesky_sx
from cadelac.control.symbolic_rnea import flange_projector_expression, rnea_expression
from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import NO_PAYLOAD, Payload


@dataclass(frozen=True)
class ParameterLayout:
    """Positions of the model parameters in ``p``: ``[tau_ext, m_payload, com_payload, z]``."""

    nq: int
    nz: int = 0

    @property
    def size(self) -> int:
        return self.nq + 4 + self.nz

    @property
    def tau_ext(self) -> slice:
        return slice(0, self.nq)

    @property
    def payload_mass(self) -> int:
        return self.nq

    @property
    def payload_com(self) -> slice:
        return slice(self.nq + 1, self.nq + 4)

    @property
    def z(self) -> slice:
        return slice(self.nq + 4, self.nq + 4 + self.nz)

    def pack(
        self,
        tau_ext: np.ndarray | None = None,
        payload: Payload = NO_PAYLOAD,
        z: np.ndarray | None = None,
    ) -> np.ndarray:
        """The parameter vector (size,) for the given context.

        Raises:
            ConfigError: on a wrong shape or non-finite value.
        """
        p = np.zeros(self.size)
        if tau_ext is not None:
            p[self.tau_ext] = _checked(tau_ext, self.nq, "tau_ext")
        p[self.payload_mass] = payload.mass
        p[self.payload_com] = payload.com_array
        if z is not None:
            if self.nz == 0:
                raise ConfigError("this model takes no context z")
            p[self.z] = _checked(z, self.nz, "z")
        elif self.nz:
            raise ConfigError(f"this model needs a context z of size {self.nz}")
        return p


def _checked(v: np.ndarray, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} must be {n} finite numbers, got shape {np.shape(v)}")
    return a


#: Row chunks of the residual Jacobian, each its own generated function (see
#: :meth:`ArmODE._residual_jacobian_function`).
RESIDUAL_JACOBIAN_CHUNKS = 3


class ODEFunctions(NamedTuple):
    """CasADi functions of the model (inputs by name in brackets; all take one more input
    ``theta`` last when the residual is parametric).

    ``residual_jacobian`` and ``ode_frozen`` exist only for a model with a residual: the
    first gives ``J~ = ∂tau~/∂(q, qd)`` (nq, 2nq) at ``(q, qd)`` and ``a = qdd(q, qd, u)``,
    the second the ODE Jacobian with that ``J~`` supplied instead of recomputed:
    ``d qdd/d(q, qd) = -M^-1 (∂RNEA/∂(q, qd) + J~)``.
    """

    ode_jacobian: ca.Function  # (q, qd, u, p[, theta]) -> (qdd, dqdd_dqd, dqdd_dq, Minv)
    inverse_dynamics: ca.Function  # (q, qd, qdd, p[, theta]) -> tau [N·m]
    residual_jacobian: ca.Function | None = None  # (q, qd, u, p[, theta]) -> J_res (nq, 2nq)
    ode_frozen: ca.Function | None = None  # (q, qd, u, p, J_res[, theta]) -> like ode_jacobian


class ArmODE:
    """Symbolic model of one arm: nominal RNEA (+ payload, + tau_ext) and an optional residual.

    One instance without a residual serves the nominal, EKF and oracle predictions (they
    differ only in ``p``); one with a residual serves CaDeLaC.
    """

    def __init__(
        self,
        nominal: NominalModel,
        residual: ResidualFunctions | None = None,
        inertia_scale: float = 1.0,
        flange_projection: bool = False,
    ) -> None:
        if not nominal.payload.is_empty:
            raise ConfigError("build ArmODE on the unloaded arm; the payload is a parameter")
        if residual is not None and residual.nq != nominal.nq:
            raise ConfigError(f"residual has nq={residual.nq}, the arm nq={nominal.nq}")
        self.nominal = nominal
        self.residual = residual
        # beta on H~: tau_res is affine in qdd, so tau_res(q, qd, beta a) = beta H~ a + c~ + g~.
        self.inertia_scale = float(inertia_scale)
        # P tau~(q, qd, beta P a): the residual restricted to flange wrenches (see
        # cadelac.control.symbolic_rnea.flange_projector_expression).
        self.flange_projection = bool(flange_projection) and residual is not None
        self.nq = nominal.nq
        self.nx = 2 * self.nq
        self.nu = self.nq
        self.layout = ParameterLayout(self.nq, residual.nz if residual is not None else 0)
        #: Size of the residual's weight input (0: no residual, or a constant one).
        self.n_theta = residual.n_theta if residual is not None else 0

    @property
    def has_residual(self) -> bool:
        return self.residual is not None

    def fingerprint(self) -> str:
        """Hash of everything the generated code depends on (masses, placements, residual)."""
        h = hashlib.sha256()
        m = self.nominal.model
        for i in range(1, m.njoints):
            h.update(m.joints[i].shortname().encode())
            h.update(np.asarray(m.jointPlacements[i].homogeneous).tobytes())
            I = m.inertias[i]
            h.update(np.r_[I.mass, np.asarray(I.lever), np.asarray(I.inertia).ravel()].tobytes())
        h.update(np.asarray(m.gravity.linear).tobytes())
        armature = np.asarray(m.armature, dtype=float)
        if np.any(armature != 0.0):  # keeps the cache key of the ideal (armature-free) arm
            h.update(b"armature" + armature.tobytes())
        h.update(np.asarray(m.frames[self.nominal.ee_frame_id].placement.homogeneous).tobytes())
        h.update(
            str(m.parents.tolist() if hasattr(m.parents, "tolist") else list(m.parents)).encode()
        )
        if self.residual is not None:
            h.update(self.residual.fingerprint().encode())
            if self.inertia_scale != 1.0:  # keeps the cache key of the paper's form unchanged
                h.update(f"inertia_scale={self.inertia_scale!r}".encode())
            if self.flange_projection:
                h.update(b"flange_projection")
        return h.hexdigest()

    def _projector(self, q: ca.SX) -> ca.SX | None:
        """The flange projector P(q) (nq, nq), or None without the projection."""
        if not self.flange_projection:
            return None
        return flange_projector_expression(self.nominal.model, q)

    def _raw_residual_tau(self, q: ca.SX, qd: ca.SX, a: ca.SX, p: ca.SX, theta: ca.SX) -> ca.SX:
        """The residual model's own ``tau~(q, qd, a; z)`` (no inertia scale, no projection)."""
        assert self.residual is not None
        extra = [theta] if self.n_theta else []
        return self.residual.tau(q, qd, a, p[self.layout.z], *extra)

    def _residual_tau(self, q: ca.SX, qd: ca.SX, a: ca.SX, p: ca.SX, theta: ca.SX) -> ca.SX:
        """The residual as the MPC uses it: ``P tau~(q, qd, beta P a)`` (``P = I`` without
        the projection), so that its inertia is ``beta P H~ P`` (still positive semidefinite)."""
        P = self._projector(q)
        # beta on H~: tau_res is affine in qdd, so tau_res(q, qd, beta a) = beta H~ a + c~ + g~.
        a_eff = a if P is None else ca.mtimes(P, a)
        a_eff = a_eff if self.inertia_scale == 1.0 else self.inertia_scale * a_eff
        tau = self._raw_residual_tau(q, qd, a_eff, p, theta)
        return tau if P is None else ca.mtimes(P, tau)

    def _inverse_dynamics_expr(
        self,
        q: ca.SX,
        qd: ca.SX,
        a: ca.SX,
        p: ca.SX,
        theta: ca.SX,
        with_residual: bool = True,
    ) -> ca.SX:
        lay = self.layout
        tau = rnea_expression(
            self.nominal.model,
            q,
            qd,
            a,
            p[lay.payload_mass],
            p[lay.payload_com],
            self.nominal.ee_frame_id,
        )
        if self.residual is not None and with_residual:
            tau = tau + self._residual_tau(q, qd, a, p, theta)
        return tau

    def _residual_jacobian_function(
        self,
        q: ca.SX,
        qd: ca.SX,
        u: ca.SX,
        a: ca.SX,
        p: ca.SX,
        theta: ca.SX,
        qdd: ca.SX,
        th: list[ca.SX],
        th_name: list[str],
    ) -> ca.Function:
        """``(q, qd, u, p[, theta]) -> J~ = ∂tau~/∂(q, qd)`` at ``a = qdd(q, qd, u)``.

        Built from :data:`RESIDUAL_JACOBIAN_CHUNKS` functions of a few rows each, one
        reverse sweep per row (a smaller graph than ``jacobian``'s forward sweeps over the
        2 nq inputs), and one for ``qdd``. Why chunks: gcc's time on one straight-line
        function grows faster than its length (register allocation and PRE), and separate
        functions compile in parallel (:func:`cadelac.codegen.split.split_functions`).
        Each chunk repeats the forward pass, which costs little where the Jacobian is
        evaluated once per MPC step (the default stride).
        """
        nq = self.nq
        tau_r = self._raw_residual_tau(q, qd, a, p, theta)  # a: the effective acceleration
        fd = ca.Function("forward_dynamics", [q, qd, u, p, *th], [ca.cse(qdd)])
        chunks = np.array_split(np.arange(nq), min(RESIDUAL_JACOBIAN_CHUNKS, nq))
        rows = []
        for i, idx in enumerate(chunks):
            seed = ca.SX.eye(nq)[:, [int(j) for j in idx]]
            J_rows = ca.jtimes(tau_r, ca.vertcat(q, qd), seed, True).T
            rows.append(
                ca.Function(f"residual_jacobian_rows{i}", [q, qd, a, p, *th], [ca.cse(J_rows)])
            )
        mq, mqd, mu = (ca.MX.sym(n, nq) for n in ("q", "qd", "u"))
        mp = ca.MX.sym("p", p.numel())
        mth = [ca.MX.sym("theta", theta.numel())] if th else []
        ma = fd(mq, mqd, mu, mp, *mth)

        def raw_jacobian(a_eff: ca.MX) -> ca.MX:
            return ca.vertcat(*(f(mq, mqd, a_eff, mp, *mth) for f in rows))

        return self._residual_jacobian_mx(mq, mqd, mu, mp, mth, th_name, ma, raw_jacobian)

    def _residual_jacobian_mx(
        self,
        mq: ca.MX,
        mqd: ca.MX,
        mu: ca.MX,
        mp: ca.MX,
        mth: list[ca.MX],
        th_name: list[str],
        qdd: ca.MX,
        raw_jacobian: Callable[[ca.MX], ca.MX],
    ) -> ca.Function:
        """``residual_jacobian(q, qd, u, p[, theta]) -> J~`` from the raw residual's Jacobian
        at an effective acceleration: ``J~ = P ∂tau~/∂(q, qd)|_{a = beta P qdd}`` (``P`` held
        fixed: with the projection these are inexact sensitivities, the values stay exact).
        """
        a_eff = qdd
        P = None
        if self.flange_projection:
            qs = ca.SX.sym("q", self.nq)
            proj = self._projector(qs)
            assert proj is not None
            P = ca.Function("flange_projector", [qs], [ca.cse(proj)])(mq)
            a_eff = ca.mtimes(P, a_eff)
        if self.inertia_scale != 1.0:
            a_eff = self.inertia_scale * a_eff
        J = raw_jacobian(a_eff)
        if P is not None:
            J = ca.mtimes(P, J)
        return ca.Function(
            "residual_jacobian",
            [mq, mqd, mu, mp, *mth],
            [J],
            ["q", "qd", "u", "p", *th_name],
            ["J_res"],
        )

    @property
    def has_kernel_residual(self) -> bool:
        """Whether the residual is a DeLaN the C kernel can evaluate
        (:mod:`cadelac.codegen.delan_kernel`)."""
        return self.residual is not None and self.residual.architecture is not None

    def residual_torque_function(self) -> ca.Function:
        """``(q, qd, qdd, z) -> tau~`` [N·m]: the residual exactly as this model uses it
        (inertia scale and projection included), for logging its predictions (CasADi VM).

        Raises:
            ConfigError: for a model without a residual.
        """
        if self.residual is None:
            raise ConfigError("this model has no residual")
        nq, lay = self.nq, self.layout
        q, qd, a = (ca.SX.sym(n, nq) for n in ("q", "qd", "qdd"))
        z = ca.SX.sym("z", lay.nz)
        p = ca.vertcat(ca.SX.zeros(lay.z.start), z)
        w = self.residual.theta
        theta = ca.DM(w) if w is not None else ca.DM(0, 1)
        tau = self._residual_tau(q, qd, a, p, ca.SX(theta))
        return ca.Function(
            "residual_torque", [q, qd, a, z], [tau], ["q", "qd", "qdd", "z"], ["tau"]
        )

    def _kernel_functions(
        self, kernels: DeLaNKernels
    ) -> tuple[ca.Function, ca.Function, ca.Function]:
        """``(inverse_dynamics, residual_jacobian, ode_frozen)`` of a DeLaN residual with its
        terms and Jacobian from the C kernels (:mod:`cadelac.codegen.delan_kernel`).

        The nominal part stays SX (straight-line code of ~13k instructions) in
        ``ode_frozen_core``, which takes ``H~``, ``n~`` and ``J~`` as inputs; the MX
        functions around it call the kernels.
        """
        assert self.residual is not None and self.residual.delan_weights is not None
        nq, lay, beta = self.nq, self.layout, self.inertia_scale
        q, qd, u, a = (ca.SX.sym(n, nq) for n in ("q", "qd", "u", "a"))
        p = ca.SX.sym("p", lay.size)
        Ht_sym, nt_sym = ca.SX.sym("H_res", nq, nq), ca.SX.sym("n_res", nq)
        Ht, nt = Ht_sym, nt_sym
        J_in = ca.SX.sym("J_res", nq, 2 * nq)
        tau_n = self._inverse_dynamics_expr(q, qd, a, p, ca.SX(0, 1), with_residual=False)
        Jn = ca.jacobian(tau_n, ca.vertcat(q, qd, a))
        P = self._projector(q)
        if P is not None:  # the residual as P tau~(q, qd, beta P a)
            Ht, nt = ca.mtimes(ca.mtimes(P, Ht), P), ca.mtimes(P, nt)
        L = cholesky_sx(Jn[:, 2 * nq :] + beta * Ht)
        bias = ca.substitute(tau_n, a, ca.SX.zeros(nq)) + nt
        qdd = cholesky_solve_sx(L, u + p[lay.tau_ext] - bias)
        dID_n = ca.substitute(Jn[:, : 2 * nq], a, qdd)
        sol = cholesky_solve_sx(L, ca.horzcat(-(dID_n + J_in), ca.SX.eye(nq)))
        core = ca.Function(
            "ode_frozen_core",
            [q, qd, u, p, Ht_sym, nt_sym, J_in],
            ca.cse([qdd, sol[:, nq : 2 * nq], sol[:, :nq], sol[:, 2 * nq :]]),
        )
        # the inverse dynamics with the residual's (projected) terms
        tau_k = tau_n + beta * ca.mtimes(Ht, a) + nt
        inv_core = ca.Function(
            "inverse_dynamics_core", [q, qd, a, p, Ht_sym, nt_sym], [ca.cse(tau_k)]
        )

        mq, mqd, mu, ma = (ca.MX.sym(n, nq) for n in ("q", "qd", "u", "qdd"))
        mp = ca.MX.sym("p", lay.size)
        mJ = ca.MX.sym("J_res", nq, 2 * nq)
        if self.n_theta:
            mth = [ca.MX.sym("theta", self.n_theta)]
            theta: ca.MX | ca.DM = mth[0]
        else:  # constant form: the weights are numbers in the generated code
            mth, theta = [], ca.DM(self.residual.delan_weights)
        th_name = ["theta"] if mth else []
        mz = mp[lay.z]
        H_k, n_k = kernels.terms(mq, mqd, mz, theta)
        ode_frozen = ca.Function(
            "ode_frozen",
            [mq, mqd, mu, mp, mJ, *mth],
            list(core(mq, mqd, mu, mp, H_k, n_k, mJ)),
            ["q", "qd", "u", "p", "J_res", *th_name],
            ["qdd", "dqdd_dqd", "dqdd_dq", "Minv"],
        )
        inv = ca.Function(
            "inverse_dynamics",
            [mq, mqd, ma, mp, *mth],
            [inv_core(mq, mqd, ma, mp, H_k, n_k)],
            ["q", "qd", "qdd", "p", *th_name],
            ["tau"],
        )
        # J~ at a = qdd(q, qd, u) (qdd does not depend on ode_frozen's J~ input).
        a_at = ode_frozen(mq, mqd, mu, mp, ca.MX.zeros(nq, 2 * nq), *mth)[0]
        res_jac = self._residual_jacobian_mx(
            mq,
            mqd,
            mu,
            mp,
            mth,
            th_name,
            a_at,
            lambda a_eff: kernels.jacobian(mq, mqd, a_eff, mz, theta),
        )
        return inv, res_jac, ode_frozen

    def build(self, kernel: DeLaNKernels | None = None) -> ODEFunctions:
        """Build the SX functions (not compiled; see :mod:`cadelac.codegen.build`).

        Args:
            kernel: the compiled DeLaN kernels (:func:`cadelac.codegen.delan_kernel.load_kernel`)
                for a residual with :attr:`has_kernel_residual`: the frozen-sensitivity
                functions and the inverse dynamics then call them (MX functions).
        """
        nq, lay = self.nq, self.layout
        q, qd, u, a = (ca.SX.sym(n, nq) for n in ("q", "qd", "u", "a"))
        p = ca.SX.sym("p", lay.size)
        theta = ca.SX.sym("theta", self.n_theta)
        # The weight input only where there is one (the nominal functions keep 4 inputs).
        th, th_name = ([theta], ["theta"]) if self.n_theta else ([], [])
        tau_id = self._inverse_dynamics_expr(q, qd, a, p, theta)
        J = ca.jacobian(tau_id, ca.vertcat(q, qd, a))
        H = J[:, 2 * nq :]  # RNEA is affine in a, so this does not depend on a
        # n(q, qd) = ID(q, qd, 0) minus the external torque convention: ID includes residual.
        bias = ca.substitute(tau_id, a, ca.SX.zeros(nq))
        L = cholesky_sx(H)
        rhs = u + p[lay.tau_ext] - bias
        qdd = cholesky_solve_sx(L, rhs)
        dID = ca.substitute(J[:, : 2 * nq], a, qdd)
        sol = cholesky_solve_sx(L, ca.horzcat(-dID, ca.SX.eye(nq)))
        dqdd_dq, dqdd_dqd, Minv = sol[:, :nq], sol[:, nq : 2 * nq], sol[:, 2 * nq :]
        outs = ca.cse([qdd, dqdd_dqd, dqdd_dq, Minv])
        ode = ca.Function(
            "ode_jacobian",
            [q, qd, u, p, *th],
            outs,
            ["q", "qd", "u", "p", *th_name],
            ["qdd", "dqdd_dqd", "dqdd_dq", "Minv"],
        )
        inv = ca.Function(
            "inverse_dynamics",
            [q, qd, a, p, *th],
            [ca.cse(tau_id)],
            ["q", "qd", "qdd", "p", *th_name],
            ["tau"],
        )
        if self.residual is None:
            return ODEFunctions(ode, inv)
        if kernel is not None:
            if not self.has_kernel_residual:
                raise ConfigError("the DeLaN kernel needs a residual exported from a DeLaN")
            inv_k, res_jac_k, ode_frozen_k = self._kernel_functions(kernel)
            return ODEFunctions(ode, inv_k, res_jac_k, ode_frozen_k)
        # Frozen-residual-Jacobian variant: the residual's value (hence M, qdd) stays exact
        # at every RK4 point; only its Jacobian (~85 % of the residual's cost) is supplied.
        res_jac = self._residual_jacobian_function(q, qd, u, a, p, theta, qdd, th, th_name)
        J_in = ca.SX.sym("J_res", nq, 2 * nq)
        tau_n = self._inverse_dynamics_expr(q, qd, a, p, theta, with_residual=False)
        dID_n = ca.substitute(ca.jacobian(tau_n, ca.vertcat(q, qd)), a, qdd)
        sol_f = cholesky_solve_sx(L, ca.horzcat(-(dID_n + J_in), ca.SX.eye(nq)))
        outs_f = ca.cse([qdd, sol_f[:, nq : 2 * nq], sol_f[:, :nq], sol_f[:, 2 * nq :]])
        ode_frozen = ca.Function(
            "ode_frozen",
            [q, qd, u, p, J_in, *th],
            outs_f,
            ["q", "qd", "u", "p", "J_res", *th_name],
            ["qdd", "dqdd_dqd", "dqdd_dq", "Minv"],
        )
        return ODEFunctions(ode, inv, res_jac, ode_frozen)
