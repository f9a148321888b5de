"""The context-aware residual DeLaN: history encoder + residual DeLaN, and its config.

    z = E(history)                     history: (B, n_h, 3 nq) of [q, qd, tau_res] before step k
    tau_res = f~^-1(q, qd, qdd; z)     (B, nq) [N·m]

The model is self-describing: :meth:`ContextualDeLaN.to_payload` gives plain dicts and
tensors (loadable with ``torch.load(..., weights_only=True)``) holding the config, the
weights and the fitted normalisation (encoder input statistics, the per-joint residual-torque
scale of the loss, the potential gain).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from cadelac.config import bounded, check_fields, from_mapping
from cadelac.delan.architecture import ACTIVATIONS, FRICTION_MODELS
from cadelac.dynamics.delan import ResidualDeLaN
from cadelac.dynamics.encoder import HistoryEncoder
from cadelac.errors import ConfigError

PAYLOAD_FORMAT = "cadelac.contextual_delan/1"


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the model (defaults: the paper's Sec. IV-A and Table III).

    Attributes:
        nq: joints.
        nz: context size.
        n_history: history length n_h [samples], the samples before the current step.
        hidden: hidden widths of both DeLaN MLPs.
        activation: MLP activation.
        eps: Cholesky diagonal offset (diag L >= eps, so H~ is positive definite); the
            paper's 0.1. Its floor ``H~_ii >= eps²`` = 0.01 kg·m² is small beside the
            realistic arm's joint inertia (rotor inertia alone: 0.074 kg·m² on joints 5-7).
            In the ideal world (no rotor inertia) it is 1.7x the Panda's joint-7 inertia, and
            the project used 0.01 there (``--config deviations``).
        lstm_hidden: units per LSTM layer.
        lstm_layers: stacked LSTM layers.
        friction: ``"none"`` (the paper's residual) or ``"viscous_coulomb"``: a learned
            per-joint term ``b ⊙ qd + f ⊙ tanh(qd / v_s)`` added to the residual
            (:mod:`cadelac.delan.friction`; why: the Euler-Lagrange terms cannot dissipate,
            so without it the context follows the joints' friction).
        friction_velocity: its ``v_s`` [rad/s].
    """

    nq: int = bounded(7, ge=1, le=64)
    nz: int = bounded(10, ge=1, le=1024)
    n_history: int = bounded(15, ge=1, le=1000)
    hidden: tuple[int, ...] = bounded((30, 20), ge=1, le=8192)
    activation: str = "tanh"
    eps: float = bounded(0.1, gt=0.0, le=100.0)
    lstm_hidden: int = bounded(10, ge=1, le=4096)
    lstm_layers: int = bounded(5, ge=1, le=64)
    friction: str = "none"
    friction_velocity: float = bounded(0.1, gt=0.0, le=100.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.friction not in FRICTION_MODELS:
            raise ConfigError(
                f"model.friction must be one of {FRICTION_MODELS}, got {self.friction!r}"
            )
        if not self.hidden:
            raise ConfigError("model.hidden must list at least one layer width")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(
                f"model.activation must be one of {ACTIVATIONS}, got {self.activation!r}"
            )

    @property
    def n_features(self) -> int:
        """Features per history sample: [q, qd, tau_res]."""
        return 3 * self.nq

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Build and validate from plain data; unknown keys are refused."""
        return from_mapping(cls, d, "model")


class ContextualDeLaN(nn.Module):
    """History encoder + residual DeLaN, trained jointly on the residual torque."""

    tau_res_scale: Tensor

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = HistoryEncoder(
            config.n_features, config.lstm_hidden, config.lstm_layers, config.nz
        )
        self.delan = ResidualDeLaN(
            config.nq,
            config.nz,
            config.hidden,
            config.activation,
            config.eps,
            friction=config.friction,
            friction_velocity=config.friction_velocity,
        )
        # Per-joint scale of tau_res [N·m]: the loss is normalised by it (joints weigh alike).
        self.register_buffer("tau_res_scale", torch.ones(config.nq))

    def encode(self, history: Tensor) -> Tensor:
        """Context z (B, nz) from histories (B, n_h, 3 nq) of raw [q, qd, tau_res]."""
        return self.encoder(history)

    def forward(self, history: Tensor, q: Tensor, qd: Tensor, qdd: Tensor) -> Tensor:
        """Residual torque (B, nq) [N·m] at (q, qd, qdd) given the preceding history."""
        return self.delan(q, qd, qdd, self.encode(history))

    def fit_normalization(
        self, history_mean: Tensor, history_std: Tensor, tau_res_std: Tensor, floor: float = 1e-3
    ) -> None:
        """Set the data-dependent buffers from training statistics.

        Args:
            history_mean, history_std: per-feature statistics of [q, qd, tau_res], (3 nq,).
            tau_res_std: per-joint std of the target residual torque (nq,) [N·m]; floored at
                ``floor`` so a joint without residual does not blow up the normalised loss.
            floor: minimal per-joint scale [N·m].
        """
        self.encoder.set_normalization(history_mean, history_std)
        scale = torch.clamp(tau_res_std, min=floor)
        self.tau_res_scale.copy_(scale)
        # A unit-sized tanh potential has gradients O(1) [1/rad]: scale it to the torques.
        self.delan.potential_scale.fill_(float(scale.max()))

    # --- persistence ------------------------------------------------------------------------
    def to_payload(self) -> dict[str, Any]:
        """Plain dict (``weights_only``-safe): format tag, config and state dict."""
        return {
            "format": PAYLOAD_FORMAT,
            "config": self.config.to_dict(),
            "state_dict": {k: v.detach().cpu().clone() for k, v in self.state_dict().items()},
        }

    @classmethod
    def from_payload(cls, payload: dict[str, Any]) -> ContextualDeLaN:
        if not isinstance(payload, dict) or payload.get("format") != PAYLOAD_FORMAT:
            found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
            raise ConfigError(
                f"not a CaDeLaN model payload (format {found!r}, want {PAYLOAD_FORMAT!r})"
            )
        model = cls(ModelConfig.from_dict(dict(payload["config"])))
        model.load_state_dict(payload["state_dict"])
        return model
