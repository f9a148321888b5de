"""Payload rigidly attached at the end-effector: a point mass at an offset."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadelac.errors import ConfigError


@dataclass(frozen=True)
class Payload:
    """A point mass ``mass`` [kg] at ``com`` [m], expressed in the end-effector frame."""

    mass: float = 0.0
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not np.isfinite(self.mass) or self.mass < 0.0:
            raise ConfigError(f"payload mass must be finite and >= 0 kg, got {self.mass}")
        if len(self.com) != 3 or not np.all(np.isfinite(self.com)):
            raise ConfigError(
                f"payload centre of mass must be 3 finite numbers [m], got {self.com}"
            )
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "com", tuple(float(c) for c in self.com))

    @property
    def com_array(self) -> np.ndarray:
        return np.asarray(self.com, dtype=float)

    @property
    def is_empty(self) -> bool:
        return self.mass == 0.0


NO_PAYLOAD = Payload()
