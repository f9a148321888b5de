"""A residual DeLaN's weights as plain float64 numpy: what every evaluator outside torch reads.

The torch model (:mod:`cadelac.dynamics`) exports into this form
(:func:`cadelac.dynamics.export.delan_weights`); the CasADi expression
(:mod:`cadelac.delan.expression`) and the C kernel (:mod:`cadelac.codegen.delan_kernel`) read
it, the latter as the flat vector ``theta`` of :meth:`DeLaNWeights.flat`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadelac.delan.architecture import DeLaNArchitecture, MLPArchitecture
from cadelac.delan.layout import tril_layout
from cadelac.errors import ConfigError


@dataclass(frozen=True)
class MLPWeights:
    """Dense layers ``h_{l+1} = σ(W_l h_l + b_l)`` (no σ on the last), as float64 numpy.

    Attributes:
        weights: ``W_l`` of shapes (out_l, in_l); the first takes ``[cos q, sin q, z]``.
        biases: ``b_l`` of shapes (out_l,).
        activation: ``"tanh"`` or ``"softplus"``.
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str

    @property
    def architecture(self) -> MLPArchitecture:
        """Widths read off the weight shapes."""
        widths = (self.weights[0].shape[1], *(W.shape[0] for W in self.weights))
        return MLPArchitecture(tuple(int(v) for v in widths), self.activation)


@dataclass(frozen=True)
class DeLaNWeights:
    """Everything needed to evaluate the residual DeLaN without torch.

    Attributes:
        nq, nz: joints and context size.
        eps: Cholesky diagonal offset [√(kg·m²)], ``L_ii = softplus(·) + eps``.
        potential_scale: gain ``s_V`` on the potential network output [J].
        inertia: MLP giving the nq diagonal entries of L (before softplus + eps), then the
            strictly lower entries (positions: :attr:`tril_rows`, :attr:`tril_cols`).
        potential: MLP giving the scalar v (V~ = s_V v).
        friction_viscous, friction_coulomb: the friction term's ``b`` [N·m·s/rad] and ``f``
            [N·m] (nq,), both non-negative, or both None for a residual without one
            (:mod:`cadelac.delan.friction`).
        friction_velocity: its ``v_s`` [rad/s].
    """

    nq: int
    nz: int
    eps: float
    potential_scale: float
    inertia: MLPWeights
    potential: MLPWeights
    friction_viscous: np.ndarray | None = None
    friction_coulomb: np.ndarray | None = None
    friction_velocity: float = 0.1

    def __post_init__(self) -> None:
        b, f = self.friction_viscous, self.friction_coulomb
        if (b is None) != (f is None):
            raise ConfigError("the friction term needs both its viscous and Coulomb gains")
        for name, v in (("viscous", b), ("Coulomb", f)):
            if v is None:
                continue
            v = np.asarray(v, dtype=float)
            if v.shape != (self.nq,) or not np.isfinite(v).all() or (v < 0.0).any():
                raise ConfigError(
                    f"the {name} friction gains must be {self.nq} finite numbers >= 0, got {v}"
                )

    @property
    def has_friction(self) -> bool:
        return self.friction_viscous is not None

    @property
    def tril_rows(self) -> np.ndarray:
        """Rows in L of the inertia MLP's outputs (nL,)
        (:func:`~cadelac.delan.layout.tril_layout`)."""
        return tril_layout(self.nq)[0]

    @property
    def tril_cols(self) -> np.ndarray:
        """Columns in L of the inertia MLP's outputs (nL,)."""
        return tril_layout(self.nq)[1]

    @property
    def architecture(self) -> DeLaNArchitecture:
        return DeLaNArchitecture(
            self.nq,
            self.nz,
            float(self.eps),
            self.inertia.architecture,
            self.potential.architecture,
            friction="viscous_coulomb" if self.has_friction else "none",
            friction_velocity=float(self.friction_velocity),
        )

    def flat(self) -> np.ndarray:
        """The weights as one float64 vector ``theta`` (layout: :class:`DeLaNArchitecture`)."""
        parts: list[np.ndarray] = []
        for m in (self.inertia, self.potential):
            for W, b in zip(m.weights, m.biases, strict=True):
                parts += [np.asarray(W, dtype=float).ravel(order="F"), np.asarray(b, float)]
        parts.append(np.array([self.potential_scale], dtype=float))
        if self.has_friction:
            parts += [
                np.asarray(self.friction_viscous, float),
                np.asarray(self.friction_coulomb, float),
            ]
        return np.concatenate(parts)

    @classmethod
    def from_flat(cls, arch: DeLaNArchitecture, theta: np.ndarray) -> DeLaNWeights:
        """Inverse of :meth:`flat`.

        Raises:
            ConfigError: when ``theta`` does not have ``arch.n_theta`` finite entries.
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.shape != (arch.n_theta,) or not np.isfinite(theta).all():
            raise ConfigError(f"theta must be {arch.n_theta} finite numbers, got {theta.shape}")
        k = 0

        def mlp(a: MLPArchitecture) -> MLPWeights:
            nonlocal k
            Ws, bs = [], []
            for n_in, n_out in zip(a.widths[:-1], a.widths[1:], strict=True):
                Ws.append(theta[k : k + n_in * n_out].reshape((n_out, n_in), order="F").copy())
                k += n_in * n_out
                bs.append(theta[k : k + n_out].copy())
                k += n_out
            return MLPWeights(tuple(Ws), tuple(bs), a.activation)

        inertia, potential = mlp(arch.inertia), mlp(arch.potential)
        scale, nq = float(theta[k]), arch.nq
        b = theta[k + 1 : k + 1 + nq].copy() if arch.has_friction else None
        f = theta[k + 1 + nq : k + 1 + 2 * nq].copy() if arch.has_friction else None
        return cls(
            nq=nq,
            nz=arch.nz,
            eps=arch.eps,
            potential_scale=scale,
            inertia=inertia,
            potential=potential,
            friction_viscous=b,
            friction_coulomb=f,
            friction_velocity=arch.friction_velocity,
        )
