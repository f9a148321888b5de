"""The residual Deep Lagrangian Network without torch: what it is and how it is evaluated.

``tau~ = H~(q, z) qdd + c~(q, qd, z) + g~(q, z) + d~(qd)`` with ``H~ = L Lᵀ`` (softplus + eps
on L's diagonal), ``c~`` from the Lagrangian and ``g~ = ∇_q V~``, two MLPs on
``[cos q, sin q, z]``, and an optional per-joint friction term ``d~`` (not in the paper).

* :mod:`~cadelac.delan.layout` — where the inertia MLP's outputs go in L (one definition).
* :mod:`~cadelac.delan.architecture` — :class:`DeLaNArchitecture`: sizes, activations, eps.
* :mod:`~cadelac.delan.weights` — :class:`DeLaNWeights`: the weights as numpy, flat ``theta``.
* :mod:`~cadelac.delan.friction` — the friction term ``d~ = b ⊙ qd + f ⊙ tanh(qd / v_s)``.
* :mod:`~cadelac.delan.expression` — the one CasADi SX expression of ``(H~, c~, g~, d~)``.
* :mod:`~cadelac.delan.functions` — named CasADi Functions, constant or parametric form.

The torch model (:mod:`cadelac.dynamics`) exports into these types; the MPC
(:mod:`cadelac.control`) and the C kernel (:mod:`cadelac.codegen.delan_kernel`) read them.
This package never imports torch (a test keeps it so).
"""

from cadelac.delan.architecture import (
    ACTIVATIONS,
    FRICTION_MODELS,
    DeLaNArchitecture,
    MLPArchitecture,
)
from cadelac.delan.expression import (
    cholesky_factor_sx,
    mlp_sx,
    residual_friction_parametric_sx,
    residual_friction_sx,
    residual_terms_parametric_sx,
    residual_terms_sx,
)
from cadelac.delan.functions import (
    ParametricResidualCasadi,
    ResidualCasadi,
    parametric_residual_casadi,
    residual_casadi,
)
from cadelac.delan.layout import n_tril, tril_layout
from cadelac.delan.weights import DeLaNWeights, MLPWeights

__all__ = [
    "ACTIVATIONS",
    "FRICTION_MODELS",
    "DeLaNArchitecture",
    "DeLaNWeights",
    "MLPArchitecture",
    "MLPWeights",
    "ParametricResidualCasadi",
    "ResidualCasadi",
    "cholesky_factor_sx",
    "mlp_sx",
    "n_tril",
    "parametric_residual_casadi",
    "residual_casadi",
    "residual_friction_parametric_sx",
    "residual_friction_sx",
    "residual_terms_parametric_sx",
    "residual_terms_sx",
    "tril_layout",
]
