"""Test doubles of the :class:`~cadelac.policies.Policy` interface for deploy tests.

Build them by factory string (``PolicySpec(factory="fakes:fake")``: this directory is on
``sys.path`` under pytest, and a spawned process inherits it) so that a spawned
feed-forward process can construct them too. Every fake's feed-forward is the
nominal inverse dynamics at the measured state, ``tau = RNEA(q, qd, qdd_ref_0)`` (evaluated
at the reference instead, gravity's negative stiffness on the shoulder would beat the law's
small Kp between the 50 Hz updates), so with the law's PD gains the arm tracks; the
``options`` of the context select the misbehaviour:

* ``delay`` [s]: sleep that long in every ``act`` (a slow solver that releases the GIL);
* ``busy`` [s]: spin that long in Python (a slow solver that holds the GIL);
* ``hang_after``: answer that many calls, then block forever (a dead solver);
* ``scale``: multiply the torque (``> 1`` drives it over the limits);
* ``nan_after``: return NaN torques after that many calls.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from cadelac.policies import Policy, PolicyContext, PolicyStep


class FakePolicy(Policy):
    """Inverse-dynamics feed-forward with scripted misbehaviour (see the module docstring)."""

    name = "fake"
    OPTIONS = ("delay", "busy", "hang_after", "scale", "nan_after")

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        opts: dict[str, Any] = dict(context.options or {})
        self.delay = float(opts.get("delay", 0.0))
        self.busy = float(opts.get("busy", 0.0))
        self.hang_after = opts.get("hang_after")
        self.nan_after = opts.get("nan_after")
        self.scale = float(opts.get("scale", 1.0))
        self.calls = 0
        self._never = threading.Event()

    def act(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
        tau_prev: np.ndarray | None,
    ) -> PolicyStep:
        t0 = time.perf_counter()
        self.calls += 1
        if self.hang_after is not None and self.calls > int(self.hang_after) + 1:
            self._never.wait()  # +1: the warm-up call
        if self.delay:
            time.sleep(self.delay)
        if self.busy:
            end = time.perf_counter() + self.busy
            while time.perf_counter() < end:
                pass
        tau = self.scale * self.nominal.rnea(q, qd, qdd_ref[0])
        if self.nan_after is not None and self.calls > int(self.nan_after) + 1:
            tau = np.full_like(tau, np.nan)
        ms = (time.perf_counter() - t0) * 1e3
        return PolicyStep(tau, ms, ms)


def fake(context: PolicyContext) -> FakePolicy:
    """Factory for ``PolicySpec(factory="fakes:fake", options={...})``."""
    return FakePolicy(context)


fake.OPTIONS = FakePolicy.OPTIONS  # type: ignore[attr-defined]  # checked by deploy
