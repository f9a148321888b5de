"""Wall-clock pacing of in-process backends: sleep, then spin the last fraction of a cycle."""

from __future__ import annotations

import time

_SPIN = 3e-4  # [s] spin instead of sleeping this close to the deadline (sleep overshoots)


class Pacer:
    """Releases one tick every ``period`` seconds of wall time (no catch-up bursts)."""

    def __init__(self, period: float) -> None:
        self.period = float(period)
        self._next = 0.0

    def reset(self) -> None:
        self._next = time.perf_counter() + self.period

    def wait(self) -> int:
        """Block until the next tick; returns how many ticks were missed (0 when on time)."""
        now = time.perf_counter()
        missed = 0
        if now > self._next + self.period:
            missed = int((now - self._next) / self.period)
            self._next += missed * self.period
        remaining = self._next - now
        if remaining > _SPIN:
            time.sleep(remaining - _SPIN)
        while time.perf_counter() < self._next:
            pass
        self._next += self.period
        return missed
