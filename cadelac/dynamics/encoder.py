"""History encoder: the last n_h samples of ``[q, qd, tau_res]`` → context z (Sec. III-C).

    x_i = ([q_i, qd_i, tau_res_i] - mean) / std          i = k - n_h, ..., k - 1
    z_k = W_z LSTM(x_{k-n_h}, ..., x_{k-1})_{last} + b_z

The window holds the samples *before* the current step k, exactly what the controller has
when it plans step k. The normalisation statistics are buffers: they are fitted on the
training data once, saved with the weights and applied identically online.

The LSTM's parameters are an ``nn.LSTM`` (what checkpoints hold and what the online
runtime and the CasADi export read). On the CPU, batches of at least ``FUSED_MIN_BATCH``
run through the fused kernel of :mod:`cadelac.dynamics.lstm_kernel` instead, which computes
the same top-layer output and the same gradients with the sequences in SIMD lanes rather
than per-step 10-unit matrix products, which roughly halves a training step of the paper's
model on the CPU (``bench/bench_train.py`` times it). Elsewhere
(CUDA, small batches, a missing compiler) ``nn.LSTM`` runs.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from cadelac.dynamics.lstm_kernel import lstm_last_output
from cadelac.errors import ConfigError

#: Smallest batch for the fused CPU kernel: below it, per-call overhead and tile padding
#: (16 sequences per tile) make ``nn.LSTM`` as fast, and online inference (batch 1) stays on it.
FUSED_MIN_BATCH = 64


class HistoryEncoder(nn.Module):
    """LSTM (``layers`` × ``hidden`` units) + a dense layer on its last output.

    Args:
        n_features: features per history sample (3 nq: q, qd, tau_res).
        hidden: LSTM units per layer (paper: 10).
        layers: stacked LSTM layers (paper: 5).
        nz: size of the context z (paper: 10).
    """

    input_mean: Tensor
    input_std: Tensor

    def __init__(self, n_features: int, hidden: int = 10, layers: int = 5, nz: int = 10) -> None:
        super().__init__()
        if min(n_features, hidden, layers, nz) < 1:
            raise ConfigError(
                f"invalid encoder sizes features={n_features}, hidden={hidden}, "
                f"layers={layers}, nz={nz}"
            )
        self.n_features, self.nz = n_features, nz
        self.lstm = nn.LSTM(n_features, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Linear(hidden, nz)
        self.register_buffer("input_mean", torch.zeros(n_features))
        self.register_buffer("input_std", torch.ones(n_features))

    def set_normalization(self, mean: Tensor, std: Tensor, min_std: float = 1e-6) -> None:
        """Store the per-feature statistics of the training histories (floors tiny stds)."""
        self.input_mean.copy_(mean)
        self.input_std.copy_(torch.clamp(std, min=min_std))

    def forward(self, history: Tensor) -> Tensor:
        """Context z (B, nz) from raw, unnormalised histories (B, n_h, n_features)."""
        last = None
        if history.shape[0] >= FUSED_MIN_BATCH:
            # The kernel normalises as it loads the sequences into its SIMD lanes.
            last = lstm_last_output(self.lstm, history, self.input_mean, self.input_std)
        if last is None:
            last = self.lstm((history - self.input_mean) / self.input_std)[0][:, -1]
        return self.head(last)
