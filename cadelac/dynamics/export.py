"""From the torch model to the torch-free DeLaN (:mod:`cadelac.delan`), for the MPC.

:func:`delan_weights` copies a trained residual DeLaN's weights into float64 numpy
(:class:`~cadelac.delan.weights.DeLaNWeights`); :func:`export_residual` and
:func:`export_parametric_residual` build its CasADi functions from them
(:mod:`cadelac.delan.functions`; no libtorch at control time). The history encoder is *not*
exported: the MPC receives z as a parameter, computed once per iteration by
:class:`cadelac.dynamics.runtime.ContextEncoderRuntime`. The export is tested against the
torch model (values and Jacobians).
"""

from __future__ import annotations

import torch

from cadelac.delan.architecture import DeLaNArchitecture
from cadelac.delan.functions import (
    ParametricResidualCasadi,
    ResidualCasadi,
    parametric_residual_casadi,
    residual_casadi,
)
from cadelac.delan.weights import DeLaNWeights, MLPWeights
from cadelac.dynamics.delan import ResidualDeLaN
from cadelac.dynamics.mlp import JacobianMLP
from cadelac.dynamics.model import ContextualDeLaN

Model = ContextualDeLaN | ResidualDeLaN


def delan_weights(model: Model | DeLaNWeights) -> DeLaNWeights:
    """The residual DeLaN's weights as float64 numpy (a copy; float32 models are widened
    exactly). Weights are returned as they are."""
    if isinstance(model, DeLaNWeights):
        return model
    delan = model.delan if isinstance(model, ContextualDeLaN) else model

    def mlp(net: JacobianMLP) -> MLPWeights:
        layers = net.linears
        return MLPWeights(
            tuple(layer.weight.detach().cpu().double().numpy().copy() for layer in layers),
            tuple(layer.bias.detach().cpu().double().numpy().copy() for layer in layers),
            net.activation,
        )

    # The gains from the raw parameters widened to float64 (softplus in float64, not in the
    # model's dtype), so that a float32 checkpoint exports what its parameters say exactly.
    b = f = None
    beta, phi = delan.friction_viscous_raw, delan.friction_coulomb_raw
    if beta is not None and phi is not None:
        b, f = (
            torch.nn.functional.softplus(r.detach().cpu().double()).numpy() for r in (beta, phi)
        )
    return DeLaNWeights(
        nq=delan.nq,
        nz=delan.nz,
        eps=delan.eps,
        potential_scale=float(delan.potential_scale),
        inertia=mlp(delan.inertia_net),
        potential=mlp(delan.potential_net),
        friction_viscous=b,
        friction_coulomb=f,
        friction_velocity=delan.friction_velocity,
    )


def export_residual(model: Model | DeLaNWeights, prefix: str = "") -> ResidualCasadi:
    """The CasADi functions of a (trained) residual DeLaN, weights as constants.

    Args:
        model: the torch model (context-aware or bare DeLaN) or its extracted weights.
        prefix: prepended to the function names (``prefix + "tau_res"``), to keep generated
            C symbols of several models apart.
    """
    return residual_casadi(delan_weights(model), prefix)


def export_parametric_residual(
    model: Model | DeLaNWeights | DeLaNArchitecture, prefix: str = ""
) -> ParametricResidualCasadi:
    """The residual DeLaN's functions with the weights as a runtime input ``theta``.

    Args:
        model: a (trained) model or its weights (the result is bound to them), or just an
            architecture (unbound: ``theta`` is None; see
            :meth:`~cadelac.delan.functions.ParametricResidualCasadi.bind`).
        prefix: prepended to the function names.
    """
    if isinstance(model, DeLaNArchitecture):
        return parametric_residual_casadi(model, prefix)
    return parametric_residual_casadi(delan_weights(model), prefix)
