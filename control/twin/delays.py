"""The twin's delay budget (docs/architecture.md §3): a preset's total commanded-torque →
measured-angle delay T_d (paper Fig. sysid_beta) split over the chain.

``T_d = T/2 (command hold) + amplifier (1/ωc = 6.5 ms, control.twin.amplifier) + camera latency
+ command transport − dt/2 (integrator lead)``.

The camera latency is the CONFIGURED one (``twin.cameras.latency_s``, else ``cameras.latency_s``:
4 ms, mid-exposure → frame delivered), as a hardware camera has its own.  The cameras are
triggered that much ahead of the loop's tick (``trigger_phase_s``), as a hardware trigger from the
loop would be set up, so at 100 Hz a frame is delivered exactly at a tick and its age there is
the latency itself.  The command transport takes what the identified T_d leaves (rounded to the
substep, floored at 0): water and vessel 5 + 6.5 + 4 − 0.5 = 15 ms and no transport; air
(T_d = 48 ms) 33 ms of transport.  ``DelayBudget.realised_s`` says what the chain adds up to
(above T_d only when the configured parts alone exceed it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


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


def trigger_phase_s(latency_s: float, rate_hz: float) -> float:
    """Capture time of frame 0 (s), in (−1/rate, 0]: frame k is exposed at ``k/rate + phase``
    and delivered ``latency_s`` later, on the grid ``k'/rate`` (the loop's ticks at 100 Hz), so
    frame 0 is ready at t = 0.  An exposure before t = 0 sees the twin's initial state."""
    period = 1.0 / rate_hz
    r = latency_s % period
    if math.isclose(r, period, abs_tol=1e-12) or math.isclose(r, 0.0, abs_tol=1e-12):
        return 0.0
    return -r


def delay_budget(
    delay_s: float, loop_period_s: float, amplifier_delay_s: float, substep_s: float,
    camera_latency_s: float, command_latency_s: float | None = None,
) -> DelayBudget:
    """Split a preset's total delay over the chain (see the module docstring); floors at 0."""
    if camera_latency_s < 0:
        raise ValueError(f"camera latency must be >= 0, got {camera_latency_s}")
    hold = 0.5 * loop_period_s
    lead = -0.5 * substep_s
    cam = float(camera_latency_s)
    rem = delay_s - hold - amplifier_delay_s - lead - cam
    cmd = command_latency_s if command_latency_s is not None else max(rem, 0.0)
    cmd = round(cmd / substep_s) * substep_s
    return DelayBudget(delay_s, hold, amplifier_delay_s, cmd, cam, cam, lead)
