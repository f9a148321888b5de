"""When a simulated episode counts as diverged: its state has left anything physical.

After every control period the world's state is checked; an episode has diverged when

* a position or velocity of the world (the arm, and a pendulum's hinges) is not finite, or
* ``max_i |qd_i| > max_speed`` [rad/s] over the checked joints (the arm's ``nq`` joints, or
  every degree of freedom of the world with ``all_dofs=True``), or
* with ``limit_excess`` set, a joint stands more than ``limit_excess`` [rad] beyond its
  range: ``q_i < q_lower_i - limit_excess`` or ``q_i > q_upper_i + limit_excess``.

The two simulated closed loops use one check with different settings, kept as they were
when the loops were merged so that datasets and evaluation results stay bit-identical:

* :data:`COLLECT_DIVERGENCE` (``cadelac collect``): speed over every DOF, no joint-limit test.
  A collected episode that diverges is dropped from the dataset, so the test only has to
  catch a blown-up simulation.
* :data:`EVAL_DIVERGENCE` (``cadelac eval``): speed over the arm's joints only (a pendulum's
  hinges may swing fast without the arm being lost) and 0.5 rad beyond the joint limits. A
  diverged evaluation episode stays in every average, so an arm folded through its limits
  must count as diverged too.

The 1 kHz deploy loop does not use this check: its safety layer
(:mod:`cadelac.deploy.safety`) stops a real robot on its own, stricter limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadelac.errors import ConfigError
from cadelac.sim.world import ArmSim


@dataclass(frozen=True)
class DivergenceCheck:
    """The bounds of :mod:`cadelac.closed_loop.divergence` (see there).

    Attributes:
        max_speed: largest joint speed of a physical episode [rad/s].
        limit_excess: how far a joint may stand beyond its range [rad]; None: no test.
        all_dofs: test the speed of every DOF of the world, not only the arm's ``nq``.
    """

    max_speed: float = 20.0
    limit_excess: float | None = 0.5
    all_dofs: bool = False

    def __post_init__(self) -> None:
        if not self.max_speed > 0.0:
            raise ConfigError(f"max_speed must be > 0 rad/s, got {self.max_speed}")
        if self.limit_excess is not None and not self.limit_excess >= 0.0:
            raise ConfigError(f"limit_excess must be >= 0 rad or None, got {self.limit_excess}")

    def diverged(self, sim: ArmSim) -> bool:
        """Whether the state of ``sim`` has left the bounds (checked after a step)."""
        if not sim.is_finite():
            return True
        nq = sim.nq
        qvel = sim.data.qvel if self.all_dofs else sim.data.qvel[:nq]
        if np.abs(qvel).max() > self.max_speed:
            return True
        if self.limit_excess is None:
            return False
        q = sim.data.qpos[:nq]
        return bool(
            np.any(q < sim.spec.q_lower - self.limit_excess)
            or np.any(q > sim.spec.q_upper + self.limit_excess)
        )


COLLECT_DIVERGENCE = DivergenceCheck(max_speed=20.0, limit_excess=None, all_dofs=True)
"""Divergence of a data-collection episode (see the module docstring)."""

EVAL_DIVERGENCE = DivergenceCheck(max_speed=20.0, limit_excess=0.5, all_dofs=False)
"""Divergence of an evaluation rollout (see the module docstring)."""
