"""Online use of a trained model: loading it, and the context encoder the controller calls.

Per control step k the controller holds the last n_h samples ``[q, qd, tau_res]`` (before k)
and needs ``z_k`` for the MPC's residual model; :class:`ContextEncoderRuntime` does that from
numpy in a fraction of a millisecond (no autograd, weights frozen, one thread).
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cadelac.dynamics.model import ContextualDeLaN
from cadelac.errors import ConfigError, RunDirError

MODEL_KEY = "model"
"""Key of the model payload inside a training checkpoint."""


def load_model(
    path: str | os.PathLike[str], which: str = "best", dtype: torch.dtype = torch.float32
) -> ContextualDeLaN:
    """Load a trained model from a run directory or a checkpoint file (``weights_only=True``).

    Args:
        path: a run directory made by ``cadelac train`` or a ``.pt`` checkpoint.
        which: for a run directory, ``"best"`` (lowest validation loss) or ``"last"``.
        dtype: parameter dtype of the returned model.

    Raises:
        RunDirError: no such run directory / checkpoint, or an unreadable one.
        ConfigError: the file is not a CaDeLaN checkpoint.
    """
    p = Path(path)
    if p.is_dir():
        from cadelac.io.rundir import RunDir

        state = RunDir.open(p).load_checkpoint(which)
    elif p.is_file():
        try:
            state = torch.load(p, map_location="cpu", weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as e:
            raise RunDirError(f"checkpoint {p} is unreadable or not weights-only: {e}") from e
    else:
        raise RunDirError(f"no run directory or checkpoint at {p}")
    return _model_from_state(state, dtype)


def load_model_bytes(
    data: bytes, source: str = "checkpoint", dtype: torch.dtype = torch.float32
) -> ContextualDeLaN:
    """:func:`load_model` from a checkpoint file's bytes, read elsewhere (``weights_only=True``).

    The same weights as loading the file: an executor reads the checkpoint once and shares
    its bytes with every worker. ``source`` names the file in error messages.

    Raises:
        RunDirError: bytes that are no weights-only checkpoint holding a dict.
        ConfigError: the checkpoint is not a CaDeLaN checkpoint.
    """
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as e:
        raise RunDirError(f"checkpoint of {source} is unreadable or not weights-only: {e}") from e
    if not isinstance(state, dict):
        raise RunDirError(f"checkpoint of {source} holds a {type(state).__name__}, expected a dict")
    return _model_from_state(state, dtype)


def _model_from_state(state: Any, dtype: torch.dtype) -> ContextualDeLaN:
    payload: Any = state.get(MODEL_KEY, state) if isinstance(state, dict) else state
    model = ContextualDeLaN.from_payload(payload).to(dtype)
    model.eval()
    model.requires_grad_(False)
    return model


class ContextEncoderRuntime:
    """``z = E(history)`` for one history window, numpy in and out.

    Args:
        model: a trained model (its encoder is copied; the DeLaN part is not needed here).
        dtype: evaluation dtype (float32 is faster than float64 and ample for z).
    """

    def __init__(self, model: ContextualDeLaN, dtype: torch.dtype = torch.float32) -> None:
        self.n_history = model.config.n_history
        self.n_features = model.config.n_features
        self.nz = model.config.nz
        self._dtype = dtype
        encoder = type(model.encoder)(
            self.n_features, model.config.lstm_hidden, model.config.lstm_layers, self.nz
        )
        encoder.load_state_dict(model.encoder.state_dict())
        self._encoder = encoder.to(dtype).eval().requires_grad_(False)
        self._lstm, self._head = self._encoder.lstm, self._encoder.head
        self._mean = self._encoder.input_mean.numpy().astype(np.float64)
        self._std = self._encoder.input_std.numpy().astype(np.float64)

    def encode(self, history: np.ndarray) -> np.ndarray:
        """Context z (nz,) from ``history`` (n_h, 3 nq) = rows ``[q, qd, tau_res]``, oldest
        first, the n_h samples before the current step ([rad], [rad/s], [N·m]).

        Raises:
            ConfigError: wrong shape or non-finite values.
        """
        h = np.asarray(history, dtype=np.float64)
        if h.shape != (self.n_history, self.n_features):
            raise ConfigError(
                f"history must have shape ({self.n_history}, {self.n_features}) = n_h rows of "
                f"[q, qd, tau_res], got {h.shape}"
            )
        if not np.all(np.isfinite(h)):
            raise ConfigError("history holds NaN or inf")
        x = torch.from_numpy((h - self._mean) / self._std).to(self._dtype).unsqueeze(0)
        with torch.inference_mode():
            # nn.LSTM's fused C++ loop beats the training kernel for a batch of one.
            out, _ = self._lstm(x)
            z = self._head(out[:, -1])
        return z[0].double().numpy()

    def encode_batch(self, histories: np.ndarray) -> np.ndarray:
        """Contexts (B, nz) for histories (B, n_h, 3 nq)."""
        h = np.asarray(histories, dtype=np.float64)
        if h.ndim != 3 or h.shape[1:] != (self.n_history, self.n_features):
            raise ConfigError(
                f"histories must have shape (B, {self.n_history}, {self.n_features}), got {h.shape}"
            )
        x = torch.from_numpy((h - self._mean) / self._std).to(self._dtype)
        with torch.inference_mode():
            out, _ = self._lstm(x)
            return self._head(out[:, -1]).double().numpy()
