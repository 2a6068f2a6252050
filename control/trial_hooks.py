"""How a trial drives the runtime: settings declared up front and per-period hooks.

A trial never writes the runtime's attributes.  ``Runtime.start_trial(hooks)`` takes ownership
of the currents (owner ``trial``), applies ``hooks.overrides(cfg)`` once, and each period asks
the hooks for the reference or the open-loop torque (time since the trial's first period) and
hands them the frame.  When the trial ends the runtime restores the configured settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np

if TYPE_CHECKING:
    from control.config import Config
    from control.telemetry import TelemetryFrame, TrialStatus

TrialMode = Literal["manual", "attitude", "field_alignment"]


@dataclass(frozen=True, slots=True)
class TrialOverrides:
    """What a trial changes for its duration; None keeps the configured value."""

    mode: TrialMode
    """Controller (= mode) the trial runs."""
    allocation_method: Literal["constrained", "pinv", "clip"] | None = None
    """Allocation method."""
    current_limit_a: float | None = None
    """Per-coil current limit (A); never above the configured one."""
    kp_nm_per_rad: float | None = None
    """Attitude stiffness k_p (N m/rad)."""
    kd_nms_per_rad: float | None = None
    """Attitude damping k_d (N m s/rad)."""
    repetitive_enabled: bool | None = None
    """Repetitive control on top of the attitude controller."""
    repetitive_gain: float | None = None
    """Repetitive learning gain (also the field-alignment learner's, when enabled)."""
    field_t: float | None = None
    """Field-alignment field magnitude (T)."""
    reference_period_s: float | None = None
    """Period of the reference the repetitive learners lock to (s)."""
    integral_enabled: bool | None = None
    """Integral action (False: the paper's P(D) law for the trial; None: the gains in effect)."""


class TrialHooks(Protocol):
    """What ``Runtime.start_trial`` needs from a trial (``control.trials.TrialDriver`` is one)."""

    def overrides(self, cfg: Config) -> TrialOverrides:
        """The trial's settings, asked once when it starts."""
        ...

    def reference_rad(self, elapsed_s: float) -> tuple[float, float] | None:
        """Tip-angle setpoint (α, β) in rad at ``elapsed_s`` since the first period, or None (keep)."""
        ...

    def torque_body_nm(self, elapsed_s: float) -> np.ndarray | None:
        """Open-loop body torque (τx, τy) in N m for the manual controller, or None (operator's)."""
        ...

    def finished(self, elapsed_s: float) -> bool:
        """True once the trial's duration is over (asked before the period runs)."""
        ...

    def record(self, frame: TelemetryFrame) -> None:
        """This period's frame (after it ran)."""
        ...

    def finish(self, overruns: int) -> None:
        """The trial ended normally (metrics are computed here)."""
        ...

    def cancel(self) -> None:
        """The trial was cancelled."""
        ...

    def status(self) -> TrialStatus:
        """Name, progress and state for the frame."""
        ...


class HookDefaults:
    """No-op defaults for the optional hooks (no reference, no torque profile, never finished,
    nothing recorded); a trial class subclasses it and defines what it needs."""

    def reference_rad(self, elapsed_s: float) -> tuple[float, float] | None:
        return None

    def torque_body_nm(self, elapsed_s: float) -> np.ndarray | None:
        return None

    def finished(self, elapsed_s: float) -> bool:
        return False

    def record(self, frame: TelemetryFrame) -> None:
        return None

    def finish(self, overruns: int) -> None:
        return None

    def cancel(self) -> None:
        return None
