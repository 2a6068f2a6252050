"""The twin's delay budget (docs/architecture.md §3): a preset's total commanded-torque →
measured-angle delay T_d (paper Fig. sysid_beta) split over the chain.

Delay budget (``delay_budget``), for the 100 Hz loop sampling frames on its tick grid:
``T_d = T/2 (command hold) + 2ζ/ωn (amplifier, 9.2 ms) + command transport + camera frame age
− dt/2 (integrator lead)``.  The camera frame age is the largest multiple of the loop period
that fits; the sub-period remainder is the command transport latency (rounded to the substep),
because a frame latency between ticks would only be seen at the next tick.  The camera's
delivery latency is the frame age minus 0.5 ms (so a frame is ready at the tick, not a float
rounding after it).  air: 30 ms age + 4 ms transport; water and vessel: 0 ms + 1 ms.

If the camera latency is configured (``twin.cameras.latency_s``), the frame age follows from it
and only the remainder goes to the command transport, which floors at 0: then ``realised_s``
can exceed T_d, and ``DelayBudget.realised_s`` says by how much.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_FRAME_MARGIN_S = 5e-4


@dataclass(frozen=True)
class DelayBudget:
    """Contributions (s) to the commanded-torque → measured-angle delay at the loop."""

    total_s: float
    hold_s: float
    amplifier_s: float
    command_s: float
    frame_age_s: float
    camera_latency_s: float
    integrator_s: float

    @property
    def realised_s(self) -> float:
        return self.hold_s + self.amplifier_s + self.command_s + self.frame_age_s + self.integrator_s


def delay_budget(
    delay_s: float, loop_period_s: float, amplifier_delay_s: float, substep_s: float,
    camera_latency_s: float | None = None, command_latency_s: float | None = None,
) -> DelayBudget:
    """Split a preset's total delay over the chain (see the module docstring); floors at 0."""
    hold = 0.5 * loop_period_s
    lead = -0.5 * substep_s
    rem = max(delay_s - hold - amplifier_delay_s - lead, 0.0)
    if camera_latency_s is None:
        age = math.floor(rem / loop_period_s + 1e-9) * loop_period_s
        cam = max(age - _FRAME_MARGIN_S, 0.0)
    else:
        cam = camera_latency_s
        age = math.ceil(cam / loop_period_s - 1e-9) * loop_period_s
    cmd = command_latency_s if command_latency_s is not None else max(rem - age, 0.0)
    cmd = round(cmd / substep_s) * substep_s
    return DelayBudget(delay_s, hold, amplifier_delay_s, cmd, age, cam, lead)
