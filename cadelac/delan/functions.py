"""The residual DeLaN as named CasADi Functions (SX, code-generatable), for the MPC:

    H_res(q, z) -> H            H~ = L Lᵀ                                       [kg·m²]
    c_res(q, qd, z) -> c        c~ = dH~/dt qd - ½ ∇_q (qdᵀ H~ qd)              [N·m]
    g_res(q, z) -> g            g~ = ∇_q V~                                     [N·m]
    d_res(qd) -> d              d~ = b ⊙ qd + f ⊙ tanh(qd / v_s) (or 0)         [N·m]
    tau_res(q, qd, qdd, z) -> tau      tau~ = H~ qdd + c~ + g~ + d~             [N·m]

(the expressions: :mod:`cadelac.delan.expression`). Two forms:

* constant (:func:`residual_casadi`): the weights are numbers in the expressions;
* parametric (:func:`parametric_residual_casadi`): each function takes the flattened
  weights ``theta`` (:meth:`DeLaNWeights.flat`) as one more, last, input, so its code
  depends on the *architecture* only and one compiled library serves every trained model of
  it; the MPC caches it by the architecture and passes ``theta`` as data.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from cadelac.delan.architecture import DeLaNArchitecture
from cadelac.delan.expression import (
    inverse_dynamics_expr,
    residual_friction_parametric_sx,
    residual_friction_sx,
    residual_terms_parametric_sx,
    residual_terms_sx,
)
from cadelac.delan.weights import DeLaNWeights
from cadelac.errors import ConfigError


@dataclass(frozen=True)
class ResidualCasadi:
    """CasADi functions of the learned residual (SX, code-generatable), named I/O:

    * ``H_res(q, z) -> H``          (nq, nq) [kg·m²]
    * ``c_res(q, qd, z) -> c``      (nq,) [N·m]
    * ``g_res(q, z) -> g``          (nq,) [N·m]
    * ``d_res(qd) -> d``            (nq,) [N·m], the friction term (zero without one)
    * ``tau_res(q, qd, qdd, z) -> tau``  (nq,) [N·m]
    """

    H_res: ca.Function
    c_res: ca.Function
    g_res: ca.Function
    d_res: ca.Function
    tau_res: ca.Function
    weights: DeLaNWeights

    @property
    def nq(self) -> int:
        return self.weights.nq

    @property
    def nz(self) -> int:
        return self.weights.nz

    def functions(self) -> tuple[ca.Function, ...]:
        """All five functions (e.g. to add to one ``ca.CodeGenerator``)."""
        return (self.H_res, self.c_res, self.g_res, self.d_res, self.tau_res)

    def parametric(self) -> ParametricResidualCasadi:
        """The same model with its weights as a runtime input (same function-name prefix)."""
        prefix = self.H_res.name()[: -len("H_res")]
        return parametric_residual_casadi(self.weights, prefix).bind(self.weights)


@dataclass(frozen=True, eq=False)
class ParametricResidualCasadi:
    """The residual's functions with the weights as their last input ``theta``:

    * ``H_res(q, z, theta) -> H``, ``c_res(q, qd, z, theta) -> c``,
      ``g_res(q, z, theta) -> g``, ``d_res(qd, theta) -> d``,
      ``tau_res(q, qd, qdd, z, theta) -> tau``

    The functions depend on :attr:`architecture` only (cached per architecture, shared by
    every model of it); :attr:`theta` is the bound model's weights (``None``: unbound).
    """

    H_res: ca.Function
    c_res: ca.Function
    g_res: ca.Function
    d_res: ca.Function
    tau_res: ca.Function
    architecture: DeLaNArchitecture
    theta: np.ndarray | None = None

    @property
    def nq(self) -> int:
        return self.architecture.nq

    @property
    def nz(self) -> int:
        return self.architecture.nz

    @property
    def n_theta(self) -> int:
        return self.architecture.n_theta

    def functions(self) -> tuple[ca.Function, ...]:
        return (self.H_res, self.c_res, self.g_res, self.d_res, self.tau_res)

    def bind(self, weights: DeLaNWeights | np.ndarray) -> ParametricResidualCasadi:
        """The same functions with the weights of another model (no rebuild).

        Raises:
            ConfigError: when the weights are of another architecture or not finite.
        """
        if isinstance(weights, DeLaNWeights):
            if weights.architecture != self.architecture:
                raise ConfigError(
                    f"weights of architecture {weights.architecture.key()} do not fit "
                    f"{self.architecture.key()}"
                )
            theta = weights.flat()
        else:
            theta = DeLaNWeights.from_flat(self.architecture, weights).flat()
        theta.setflags(write=False)
        return dataclasses.replace(self, theta=theta)


@functools.lru_cache(maxsize=8)
def _parametric_functions(arch: DeLaNArchitecture, prefix: str) -> tuple[ca.Function, ...]:
    q, qd, qdd = (ca.SX.sym(n, arch.nq) for n in ("q", "qd", "qdd"))
    z = ca.SX.sym("z", arch.nz)
    theta = ca.SX.sym("theta", arch.n_theta)
    H, c, g = residual_terms_parametric_sx(arch, theta, q, qd, z)
    d = residual_friction_parametric_sx(arch, theta, qd)
    tau = inverse_dynamics_expr(H, c, g, d, qdd)
    return (
        ca.Function(prefix + "H_res", [q, z, theta], [H], ["q", "z", "theta"], ["H"]),
        ca.Function(prefix + "c_res", [q, qd, z, theta], [c], ["q", "qd", "z", "theta"], ["c"]),
        ca.Function(prefix + "g_res", [q, z, theta], [g], ["q", "z", "theta"], ["g"]),
        ca.Function(prefix + "d_res", [qd, theta], [d], ["qd", "theta"], ["d"]),
        ca.Function(
            prefix + "tau_res",
            [q, qd, qdd, z, theta],
            [tau],
            ["q", "qd", "qdd", "z", "theta"],
            ["tau"],
        ),
    )


def parametric_residual_casadi(
    model: DeLaNWeights | DeLaNArchitecture, prefix: str = ""
) -> ParametricResidualCasadi:
    """The residual DeLaN's functions with the weights as a runtime input ``theta``.

    Args:
        model: weights (the result is bound to them), or just an architecture (unbound:
            ``theta`` is None; see :meth:`ParametricResidualCasadi.bind`).
        prefix: prepended to the function names.
    """
    if isinstance(model, DeLaNArchitecture):
        arch, weights = model, None
    else:
        arch, weights = model.architecture, model
    H, c, g, d, tau = _parametric_functions(arch, prefix)
    out = ParametricResidualCasadi(H, c, g, d, tau, arch)
    return out if weights is None else out.bind(weights)


def residual_casadi(w: DeLaNWeights, prefix: str = "") -> ResidualCasadi:
    """The CasADi functions of a residual DeLaN with its weights as constants.

    Args:
        w: the weights.
        prefix: prepended to the function names (``prefix + "tau_res"``), to keep generated
            C symbols of several models apart.
    """
    q, qd, qdd = (ca.SX.sym(n, w.nq) for n in ("q", "qd", "qdd"))
    z = ca.SX.sym("z", w.nz)
    H, c, g = residual_terms_sx(w, q, qd, z)
    d = residual_friction_sx(w, qd)
    tau = inverse_dynamics_expr(H, c, g, d, qdd)
    return ResidualCasadi(
        H_res=ca.Function(prefix + "H_res", [q, z], [H], ["q", "z"], ["H"]),
        c_res=ca.Function(prefix + "c_res", [q, qd, z], [c], ["q", "qd", "z"], ["c"]),
        g_res=ca.Function(prefix + "g_res", [q, z], [g], ["q", "z"], ["g"]),
        d_res=ca.Function(prefix + "d_res", [qd], [d], ["qd"], ["d"]),
        tau_res=ca.Function(
            prefix + "tau_res", [q, qd, qdd, z], [tau], ["q", "qd", "qdd", "z"], ["tau"]
        ),
        weights=w,
    )
