"""History encoder: the last n_h samples of ``[q, qd, tau_res]`` → context z (Sec. III-C).

    x_i = ([q_i, qd_i, tau_res_i] - mean) / std          i = k - n_h, ..., k - 1
    z_k = W_z LSTM(x_{k-n_h}, ..., x_{k-1})_{last} + b_z

The window holds the samples *before* the current step k, exactly what the controller has
when it plans step k. The normalisation statistics are buffers: they are fitted on the
training data once, saved with the weights and applied identically online.

The LSTM is ``nn.LSTM`` (oneDNN on CPU, cuDNN on CUDA). An earlier hand-written BPTT (and a
layer-wavefront variant of it) were measured against it side by side on the paper's sizes
(batch 1024, 15 steps, 5 × 10 units, forward + backward, 2 threads): 33 ms each against
29 ms for ``nn.LSTM`` (37–39 ms against 37 ms with 1 thread), so the stock one stays.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from cadelac.errors import ConfigError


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
        x = (history - self.input_mean) / self.input_std
        out, _ = self.lstm(x)
        return self.head(out[:, -1])
