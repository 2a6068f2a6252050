"""The values ``Runtime.step`` keeps between periods and the small frozen results its sections
hand on (read → track → estimate → control → allocate → safety → write → telemetry)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control.allocation import AllocationResult
from control.controllers.base import ControlOutput
from control.devices import AdvancerReadout, CoilReadout
from control.pose_source import PoseMeasurement
from control.telemetry import HeadroomTelemetry
from control.trial_hooks import TrialHooks, TrialOverrides


@dataclass(slots=True)
class OperatorState:
    """The newest operator command (torque limited to the manual controller's bound)."""

    seq: int = 0
    enable: bool = False
    tau_body_nm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    advancer_mm_s: float = 0.0
    field_t: float | None = None
    t_received_s: float = -math.inf


@dataclass(slots=True)
class LoopState:
    """Counters and values carried from one period to the next."""

    n_coils: int
    seq: int = 0
    t_prev_s: float | None = None
    t_first_s: float | None = None
    overruns: int = 0
    driving_since_s: float | None = None
    tau_body_prev_nm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    meas_angles_rad: tuple[float, float] = (0.0, 0.0)
    alpha_ref_rad: float = 0.0
    beta_ref_rad: float = 0.0
    currents_cmd_a: np.ndarray = field(init=False)
    advancer_cmd_mm_s: float = 0.0
    headroom: HeadroomTelemetry | None = None
    """The newest torque headroom (``HeadroomTelemetry``), recomputed at 20 Hz."""
    events_key: tuple[int, int] = (0, 0)
    """(count, identity of the newest) of the events ``events_frame`` was built from."""
    events_frame: tuple = ()
    """The frame's last five events (``control.runtime_frame._events``)."""
    headroom_due: tuple | None = None
    """A headroom to compute after the period (``control.runtime_frame.headroom_due``)."""

    def __post_init__(self) -> None:
        self.currents_cmd_a = np.zeros(self.n_coils)


@dataclass(slots=True)
class ActiveTrial:
    """A trial in the loop: its hooks, its declared settings and its first period's time."""

    hooks: TrialHooks
    overrides: TrialOverrides
    t0_s: float | None = None


@dataclass(frozen=True, slots=True)
class Reading:
    coil: CoilReadout
    advancer: AdvancerReadout
    gap_s: float
    """Time since the previous period started (s)."""


@dataclass(frozen=True, slots=True)
class Track:
    meas: PoseMeasurement | None
    """This period's measurement (after the jump gate), or None if none arrived."""


@dataclass(frozen=True, slots=True)
class Estimate:
    alpha_rad: float
    beta_rad: float
    alpha_rate_rad_s: float
    beta_rate_rad_s: float
    n_w: np.ndarray
    p_w_m: np.ndarray
    pose_age_s: float
    have_pose: bool
    pose_fresh: bool
    """A valid pose no older than the pose-loss limit."""


@dataclass(frozen=True, slots=True)
class Control:
    state: str
    """The state decided for this period (before the safety section's checks)."""
    driving: bool
    out: ControlOutput | None
    tau_body_nm: np.ndarray


@dataclass(frozen=True, slots=True)
class Allocation:
    a_mat: np.ndarray | None
    """Actuation matrix A(p) (8, C) in M at the tip; None without a pose."""
    lam: np.ndarray | None
    """Λ(n, p) (3, C) N m/A in M."""
    n_m: np.ndarray
    """Tip direction in M."""
    result: AllocationResult | None
    tau_m_nm: np.ndarray
    """Commanded torque in M (N m)."""
    wanted_a: np.ndarray


@dataclass(frozen=True, slots=True)
class Safety:
    state: str
    """Final state of the period (a latch raised by this period's checks wins)."""
    currents_a: np.ndarray
    advancer_mm_s: float


@dataclass(frozen=True, slots=True)
class Written:
    currents_a: np.ndarray
    advancer_mm_s: float
