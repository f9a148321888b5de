"""What a residual DeLaN is, independent of its weights: sizes, activations and eps.

Generated code whose weights are an input (the parametric CasADi functions, the C kernel)
depends on this and nothing else, so one compiled library serves every trained model of an
architecture; :meth:`DeLaNArchitecture.key` names it in cache keys and C symbols.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cadelac.delan.layout import n_tril
from cadelac.errors import ConfigError

#: Hidden-layer activations of the DeLaN's MLPs (their last layer is linear).
ACTIVATIONS = ("tanh", "softplus")
#: Joint-friction terms the residual can add to its Euler-Lagrange torque: ``"none"`` (the
#: paper's model) or ``"viscous_coulomb"`` (:mod:`cadelac.delan.friction`).
FRICTION_MODELS = ("none", "viscous_coulomb")


def check_friction(friction: str, friction_velocity: float) -> None:
    """Refuse an unknown friction model, or a ``v_s`` that is not finite and > 0 where the
    term is on.

    Raises:
        ConfigError: naming the bad setting.
    """
    if friction not in FRICTION_MODELS:
        raise ConfigError(f"friction must be one of {FRICTION_MODELS}, got {friction!r}")
    if friction != "none" and not (math.isfinite(friction_velocity) and friction_velocity > 0.0):
        raise ConfigError(
            f"friction_velocity must be a finite number > 0 [rad/s], got {friction_velocity}"
        )


@dataclass(frozen=True)
class MLPArchitecture:
    """Layer widths ``(n_in, hidden..., n_out)`` and the hidden activation of one MLP."""

    widths: tuple[int, ...]
    activation: str

    @property
    def n_params(self) -> int:
        """Weights and biases of all layers."""
        w = self.widths
        return sum(w[i + 1] * (w[i] + 1) for i in range(len(w) - 1))


@dataclass(frozen=True)
class DeLaNArchitecture:
    """The residual DeLaN's structure: two MLPs on ``x = [cos q, sin q, z]`` (width
    ``2 nq + nz``), the inertia one with ``nL = nq (nq + 1) / 2`` outputs (the entries of L,
    :mod:`cadelac.delan.layout`), the potential one with a single output, and the offset
    ``eps`` of L's diagonal ``softplus(·) + eps``.

    With ``friction="viscous_coulomb"`` the residual adds the per-joint dissipative torque
    ``d~ = b ⊙ qd + f ⊙ tanh(qd / v_s)`` (:mod:`cadelac.delan.friction`), ``v_s`` =
    ``friction_velocity`` [rad/s].

    ``theta`` (size :attr:`n_theta`) is laid out as: the inertia MLP's layers, each ``W_l``
    column-major (CasADi's ``reshape`` order) followed by ``b_l``, then the potential MLP's
    layers the same way, then ``potential_scale``, then (with friction) ``b`` (nq,) and
    ``f`` (nq,) (see :meth:`cadelac.delan.weights.DeLaNWeights.flat`).
    """

    nq: int
    nz: int
    eps: float
    inertia: MLPArchitecture
    potential: MLPArchitecture
    friction: str = "none"
    friction_velocity: float = 0.1

    def __post_init__(self) -> None:
        check_friction(self.friction, self.friction_velocity)
        if self.friction == "none":
            # v_s means nothing without the term: one canonical value, so that two equal
            # networks compare (and cache) equal whatever v_s their configs carried.
            object.__setattr__(self, "friction_velocity", 0.1)

    @property
    def has_friction(self) -> bool:
        """Whether the residual carries the dissipative term ``d~``."""
        return self.friction != "none"

    @property
    def n_friction(self) -> int:
        """Entries of ``theta`` after ``potential_scale``: ``b`` and ``f`` (or none)."""
        return 2 * self.nq if self.has_friction else 0

    @property
    def n_in(self) -> int:
        """Width of the networks' input ``[cos q, sin q, z]``."""
        return 2 * self.nq + self.nz

    @property
    def n_tril(self) -> int:
        """Outputs of the inertia MLP (entries of L)."""
        return n_tril(self.nq)

    @property
    def n_theta(self) -> int:
        return self.inertia.n_params + self.potential.n_params + 1 + self.n_friction

    def key(self) -> str:
        """A stable text identifying the architecture (part of the MPC's cache key)."""
        key = (
            f"delan/1 nq={self.nq} nz={self.nz} eps={self.eps!r} "
            f"inertia={list(self.inertia.widths)}:{self.inertia.activation} "
            f"potential={list(self.potential.widths)}:{self.potential.activation}"
        )
        # Only with friction, so that the paper's architecture keeps its key.
        if self.has_friction:
            key += f" friction={self.friction}:{self.friction_velocity!r}"
        return key
