"""The context-aware residual DeLaN in torch: model, exact derivatives, export, online runtime.

Public API:

* :class:`ModelConfig`, :class:`ContextualDeLaN` — encoder + residual DeLaN (torch).
* :class:`ResidualDeLaN`, :class:`DeLaNTerms` — ``tau_res = H~ qdd + c~ + g~``.
* :class:`HistoryEncoder` — LSTM over the n_h samples before the current step.
* :func:`delan_weights`, :func:`export_residual`, :func:`export_parametric_residual` — the
  torch model into the torch-free types of :mod:`cadelac.delan` (weights, CasADi functions).
* :func:`load_model`, :class:`ContextEncoderRuntime` — for controllers.
"""

from cadelac.dynamics.delan import DeLaNTerms, ResidualDeLaN
from cadelac.dynamics.encoder import HistoryEncoder
from cadelac.dynamics.export import delan_weights, export_parametric_residual, export_residual
from cadelac.dynamics.model import ContextualDeLaN, ModelConfig
from cadelac.dynamics.runtime import ContextEncoderRuntime, load_model

__all__ = [
    "ContextEncoderRuntime",
    "ContextualDeLaN",
    "DeLaNTerms",
    "HistoryEncoder",
    "ModelConfig",
    "ResidualDeLaN",
    "delan_weights",
    "export_parametric_residual",
    "export_residual",
    "load_model",
]
