"""``swing``: the lemniscate with a weight swinging below the EE (beyond the paper)."""

from __future__ import annotations

from cadelac.robot.payload import NO_PAYLOAD
from cadelac.robot.spec import RobotSpec
from cadelac.scenarios.episode import EpisodeSpec, ScenarioConfig
from cadelac.scenarios.registry import _make_episodes, register_scenario
from cadelac.sim.pendulum import PendulumPayload

SWING_MASS = 2.0  # [kg]


@register_scenario("swing", mode="robot")
def swing(spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    """The lemniscate (paper eq. 9) with a 2 kg weight swinging below the EE (beyond the paper).

    The weight hangs on a 0.15 m passive, damped pendulum (:mod:`cadelac.sim.pendulum`), as
    the strap let it in the paper's pick-and-place: its centre of mass moves relative to the
    EE, so even a model that knows the mass sees a time-varying residual. The figure eight's
    y component (1.4 Hz, up to 1.6 g) drives the pendulum near its 1.29 Hz natural frequency;
    with the damping ratio 0.3 the strap stays below horizontal (about 1.3 rad at most under
    the LQR; with 0.1 the weight swung over the top, which a strap cannot do).
    """
    base = _make_episodes("lemniscate", spec, config)[0]
    pendulum = PendulumPayload(SWING_MASS)
    info = {"mass": SWING_MASS, "pendulum_length": pendulum.length}
    return [
        EpisodeSpec(
            1, 0, config.seed, base.reference, base.duration, NO_PAYLOAD, (), info, pendulum
        )
    ]
