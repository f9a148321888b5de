"""The simulated closed loop shared by ``collect`` and ``evaluate``, and the episode records.

* :mod:`~cadelac.closed_loop.loop` — one control period (measure, control, actuate, check),
  zero-order hold or the paper's 1 kHz hardware law;
* :mod:`~cadelac.closed_loop.divergence` — the one divergence check, with each caller's bounds;
* :mod:`~cadelac.closed_loop.records` — the one :class:`~cadelac.io.EpisodeRecord` builder
  from measured samples (also used by ``deploy``'s logs).
"""

from cadelac.closed_loop.divergence import (
    COLLECT_DIVERGENCE,
    EVAL_DIVERGENCE,
    DivergenceCheck,
)
from cadelac.closed_loop.loop import HardwareLaw, Trace, ZeroOrderHold, run_closed_loop
from cadelac.closed_loop.records import measured_record

__all__ = [
    "COLLECT_DIVERGENCE",
    "EVAL_DIVERGENCE",
    "DivergenceCheck",
    "HardwareLaw",
    "Trace",
    "ZeroOrderHold",
    "measured_record",
    "run_closed_loop",
]
