"""Online context inference: the live history of ``[q, qd, tau_res]``, the LSTM, the low-pass."""

from cadelac.online.context import ContextEstimator, LowPass, ResidualHistory

__all__ = ["ContextEstimator", "LowPass", "ResidualHistory"]
