"""The context-aware residual DeLaN: model, exact derivatives, CasADi export, online runtime.

Public API:

* :class:`ModelConfig`, :class:`ContextualDeLaN` — encoder + residual DeLaN (torch).
* :class:`ResidualDeLaN`, :class:`DeLaNTerms` — ``tau_res = H~ qdd + c~ + g~``.
* :class:`HistoryEncoder` — LSTM over the n_h samples before the current step.
* :func:`export_residual` → :class:`ResidualCasadi` (``H_res, c_res, g_res, tau_res``),
  :class:`DeLaNWeights` (raw numpy weights), :func:`residual_terms_sx`.
* :func:`load_model`, :class:`ContextEncoderRuntime` — for controllers.
"""

from cadelac.dynamics.casadi_export import (
    DeLaNWeights,
    MLPWeights,
    ResidualCasadi,
    export_residual,
    residual_terms_sx,
)
from cadelac.dynamics.delan import DeLaNTerms, ResidualDeLaN
from cadelac.dynamics.encoder import HistoryEncoder
from cadelac.dynamics.model import ContextualDeLaN, ModelConfig
from cadelac.dynamics.runtime import ContextEncoderRuntime, load_model

__all__ = [
    "ContextEncoderRuntime",
    "ContextualDeLaN",
    "DeLaNTerms",
    "DeLaNWeights",
    "HistoryEncoder",
    "MLPWeights",
    "ModelConfig",
    "ResidualCasadi",
    "ResidualDeLaN",
    "export_residual",
    "load_model",
    "residual_terms_sx",
]
