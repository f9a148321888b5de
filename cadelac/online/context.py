"""Online context ``z_k`` for the CaDeLaC MPC (paper Algorithm 2 and Sec. IV-B).

At control step ``k`` the controller has measured ``(q_k, qd_k)``. The residual of the
previous sample is now known, ``tau_res_{k-1} = tau_{k-1} - RNEA(q_{k-1}, qd_{k-1},
(qd_k - qd_{k-1}) / dt)`` with ``tau_{k-1}`` the torque actually applied over the last period,
so the history ``[q, qd, tau_res]_{k-n_h .. k-1}`` — the n_h samples *before* step k, exactly
as in training — is complete. ``z_k = LSTM(history)``, smoothed by a first-order low-pass
(2 Hz cutoff by default) against the noise of finite-difference accelerations, and held over
the horizon. Before n_h samples exist the history is padded with the oldest sample.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel
from cadelac.robot.residual import residual_sample


class LowPass:
    """First-order low-pass ``y += a (x - y)``, ``a = dt / (dt + 1 / (2π f_c))``."""

    def __init__(self, cutoff_hz: float, dt: float) -> None:
        if not cutoff_hz > 0 or not dt > 0:
            raise ConfigError(f"low-pass cutoff ({cutoff_hz} Hz) and dt ({dt} s) must be > 0")
        self.alpha = dt / (dt + 1.0 / (2.0 * np.pi * cutoff_hz))
        self.y: np.ndarray | None = None

    def reset(self) -> None:
        self.y = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        # The first value initialises the state: no ramp from zero.
        self.y = np.array(x, dtype=float) if self.y is None else self.y + self.alpha * (x - self.y)
        return self.y.copy()


class ResidualHistory:
    """The last ``n_h`` samples ``[q, qd, tau_res]`` (oldest first), built from live data."""

    def __init__(self, nominal: NominalModel, n_history: int, dt: float) -> None:
        self.nominal, self.n, self.dt = nominal, n_history, dt
        self.rows: deque[np.ndarray] = deque(maxlen=n_history)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self.rows.clear()
        self._prev = None

    def push(self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None) -> None:
        """Record the new measurement; completes the previous sample's residual."""
        if self._prev is not None and tau_prev is not None:
            q0, qd0 = self._prev
            res = residual_sample(self.nominal, q0, qd0, qd, tau_prev, self.dt)
            self.rows.append(np.concatenate([q0, qd0, res]))
        self._prev = (np.array(q, dtype=float), np.array(qd, dtype=float))

    @property
    def full(self) -> bool:
        """Whether the window holds n_h measured samples (no padding)."""
        return len(self.rows) == self.n

    def window(self) -> np.ndarray | None:
        """(n_h, 3 nq), padded with the oldest row; None before the first residual."""
        if not self.rows:
            return None
        rows = list(self.rows)
        return np.stack([rows[0]] * (self.n - len(rows)) + rows)


class ContextEstimator:
    """``z_k`` from the live history through ``encode`` and the low-pass filter."""

    def __init__(
        self,
        nominal: NominalModel,
        encode: Callable[[np.ndarray], np.ndarray],
        n_history: int,
        nz: int,
        dt: float,
        cutoff_hz: float = 2.0,
    ) -> None:
        self.history = ResidualHistory(nominal, n_history, dt)
        self.encode = encode
        self.nz = nz
        self.filter = LowPass(cutoff_hz, dt)
        self.z = np.zeros(nz)

    def reset(self) -> None:
        self.history.reset()
        self.filter.reset()
        self.z = np.zeros(self.nz)

    def update(self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None) -> np.ndarray:
        """Push the measurement at step k and return the filtered ``z_k`` (nz,)."""
        self.history.push(q, qd, tau_prev)
        window = self.history.window()
        if window is not None:
            self.z = self.filter(self.encode(window))
        return self.z.copy()
