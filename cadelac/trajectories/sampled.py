"""References given as samples: cubic-spline interpolation with analytic derivatives."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline


class SplineReference:
    """``q_ref(t)`` through samples ``(t_i, q_i)``; ``qd_ref``, ``qdd_ref`` from the spline.

    Outside ``[t_0, t_end]`` the reference holds the end points at rest.
    """

    def __init__(self, t: np.ndarray, q: np.ndarray) -> None:
        self.t0, self.t1 = float(t[0]), float(t[-1])
        # not-a-knot: no artificial end conditions (a clamped end adds a spurious jerk there).
        self._spline = CubicSpline(t, q, axis=0, bc_type="not-a-knot")
        self._q0, self._q1 = q[0].copy(), q[-1].copy()

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.clip(t, self.t0, self.t1)
        q = self._spline(tc)
        qd = self._spline(tc, 1)
        qdd = self._spline(tc, 2)
        outside = (t < self.t0) | (t > self.t1)
        qd[outside] = 0.0
        qdd[outside] = 0.0
        return q, qd, qdd


class MinJerkSegments:
    """Piecewise minimum-jerk motion through joint waypoints with holds.

    ``segments`` is a list of ``(t_start, t_end, q_from, q_to)``; between segments the
    reference rests at the last waypoint. Each segment follows
    ``q = q_a + (q_b - q_a)(10 s³ - 15 s⁴ + 6 s⁵)``, ``s = (t - t_a)/(t_b - t_a)``, with zero
    velocity and acceleration at both ends.
    """

    def __init__(self, segments: list[tuple[float, float, np.ndarray, np.ndarray]]) -> None:
        if not segments:
            raise ValueError("at least one segment is needed")
        self.segments = sorted(segments, key=lambda s: s[0])

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        nq = self.segments[0][2].shape[0]
        q = np.tile(self.segments[0][2], (t.size, 1))
        qd = np.zeros((t.size, nq))
        qdd = np.zeros((t.size, nq))
        for ta, tb, qa, qb in self.segments:
            T = tb - ta
            after = t >= tb
            q[after] = qb
            inside = (t >= ta) & (t < tb)
            s = (t[inside] - ta) / T
            d = qb - qa
            q[inside] = qa + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, d)
            qd[inside] = np.outer((30 * s**2 - 60 * s**3 + 30 * s**4) / T, d)
            qdd[inside] = np.outer((60 * s - 180 * s**2 + 120 * s**3) / T**2, d)
        return q, qd, qdd
