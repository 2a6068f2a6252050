"""The telemetry frame: one per control period, defined once here (docs/architecture.md §7.4).

The runtime builds a :class:`TelemetryFrame` at the end of every period; trials read its typed
fields; the loop process encodes it (:func:`encode_frame`) into the shared-memory ring; the
telemetry hub prefixes the :class:`TelemetryEnvelope` fields and forwards the bytes; the MCAP
recorder publishes :func:`frame_json_schema` as the ``/telemetry`` schema.

Field names carry their units (``t_s``, ``p_w_m``, ``cmd_a``); the wire keys are the short
aliases of the first wire format (``t``, ``p``, ``cmd``), declared next to each field with
:func:`wire`, so recordings, the web console and clients keep reading the same JSON.  Frames
W (world) and M (MPEM model) as in docs/architecture.md §2.  Non-finite floats go out as
``null``.  The classes are frozen, slotted dataclasses (cheap to build every period); the
pydantic adapter that serialises them and derives the JSON Schema is built once, at import.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, TypeAdapter, with_config

SystemState = Literal["idle", "running", "hold", "fault", "estop"]
Vec3 = tuple[float, float, float]

_DOCS = ConfigDict(use_attribute_docstrings=True)


def wire(key: str) -> Any:
    """A field whose wire (JSON) key differs from its Python name."""
    return Field(serialization_alias=key)


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class FaultTelemetry:
    """A latched fault or the e-stop (docs/architecture.md §6)."""

    code: str
    """Fault code: ``estop``, ``pose_loss``, ``amplifier``, ``thermal``, ``overruns``, ``loop_stall``, …"""
    message: str
    """Human-readable cause."""
    t_s: Annotated[float, wire("t")]
    """Backend-clock time the fault latched (s)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class EventTelemetry:
    """A runtime event (mode change, claim, reset, e-stop, pose re-acquired)."""

    t_s: Annotated[float, wire("t")]
    """Backend-clock time of the event (s)."""
    code: str
    """Event kind: ``mode``, ``claim``, ``reset``, ``estop``, ``repetitive``, ``pose_reacquired``."""
    message: str
    """Details."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class TipTelemetry:
    """The tip pose the controller uses (estimated), and the newest measurement."""

    p_w_m: Annotated[Vec3, wire("p")]
    """Tip position in W (m): the newest valid measurement (zeros before the first)."""
    n_w: Annotated[Vec3, wire("n")]
    """Tip direction in W (unit vector), from the estimated angles (e_z before the first pose)."""
    alpha_deg: float | None
    """Estimated tip angle α about the holder's y axis (deg); null before the first pose."""
    beta_deg: float | None
    """Estimated tip angle β about the holder's x axis (deg); null before the first pose."""
    valid: bool
    """The pose in use is a valid measurement no older than the pose-loss limit."""
    age_ms: float | None
    """Age of the newest valid capture (ms); null before the first."""
    reason: str
    """Why this period's measurement was rejected (empty when valid or absent)."""
    reprojection_px: float | None
    """Stereo reprojection error of this period's measurement (px); null if none arrived."""
    meas_alpha_deg: float
    """Newest measured (not estimated) α (deg)."""
    meas_beta_deg: float
    """Newest measured (not estimated) β (deg)."""
    meas_t_s: Annotated[float | None, wire("meas_t")]
    """Capture time of the newest valid measurement (s, backend clock); null before the first."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class ReferenceTelemetry:
    """The tip-angle setpoint."""

    alpha_deg: float
    """α setpoint (deg)."""
    beta_deg: float
    """β setpoint (deg)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class CurrentsTelemetry:
    """Coil currents, one entry per coil."""

    cmd_a: Annotated[tuple[float, ...], wire("cmd")]
    """Currents written to the amplifiers this period, after the supervisor (A)."""
    meas_a: Annotated[tuple[float, ...], wire("meas")]
    """Currents the amplifiers report (A)."""
    pinv_a: Annotated[tuple[float, ...], wire("pinv")]
    """The unconstrained pseudo-inverse allocation, before any limit (A)."""
    limit_a: Annotated[float, wire("limit")]
    """Present per-coil limit ī, thermally derated (A; the smallest over the coils)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class FieldTelemetry:
    """The field the written currents make at the tip, by the controller's model."""

    b_w_t: Annotated[Vec3, wire("b")]
    """Field at the tip in W (T)."""
    g_m_t_per_m: Annotated[tuple[float, float, float, float, float], wire("g")]
    """Gradient 5-vector (∂x bx, ∂x by, ∂x bz, ∂y by, ∂y bz) in M (T/m)."""
    field_dipole_deg: float
    """Angle between the field and the tip direction (deg)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class TorqueTelemetry:
    """The torque command and how well the allocation realises it."""

    cmd_body_nm: tuple[float, float]
    """Commanded body torque (τx, τy) in B (N m)."""
    residual_rel: float
    """‖Λ i − τ‖ / ‖τ‖ of the allocated currents (dimensionless)."""
    clip_residual_rel: float
    """The same for the pseudo-inverse clipped to ±ī (what a naive clamp would leave)."""
    force_moment_ratio: float
    """‖l n × f‖ / ‖τ‖: moment of the gradient force about the pivot per torque (dimensionless)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class AllocationTelemetry:
    """The current allocation of this period."""

    method: str
    """``constrained``, ``pinv``, ``clip``, ``field`` or ``none`` (no pose yet)."""
    active_constraint: bool
    """A current limit is active (the nullspace redistribution changed the pinv solution)."""
    pinv_violation: bool
    """The pseudo-inverse solution exceeds ±ī."""
    solve_us: float
    """Solver time (µs)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class HeadroomTelemetry:
    """The torque realisable within the current limit at the pose (``control/headroom.py``),
    recomputed at 20 Hz; every frame carries the newest (torques to 6 significant digits)."""

    t_s: Annotated[float, wire("t")]
    """Backend-clock time of the period it was computed in (s)."""
    directions_w: tuple[Vec3, ...]
    """Unit directions ⟂ n in W at the body frame's polar angles 0°, 10°, … (0: e_Bx, 9: e_By)."""
    torque_max_nm: tuple[float, ...]
    """Largest torque along each direction with constrained (nullspace) allocation (N m)."""
    torque_max_pinv_nm: tuple[float, ...]
    """Largest torque along each direction with pseudo-inverse allocation (N m)."""
    coil_margin_a: tuple[float, ...]
    """Each coil's margin to the limit, ī − |i_cmd| (A)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class AdvancerTelemetry:
    """The guidewire advancer."""

    speed_mm_s: float
    """Measured insertion speed (mm/s)."""
    insertion_mm: float
    """Measured insertion (mm)."""
    cmd_mm_s: float
    """Speed commanded this period (mm/s)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class ThermalTelemetry:
    """The supervisor's I²t coil model."""

    i2t_frac: tuple[float, ...]
    """Thermal state θ per coil (dimensionless; derating starts at ``derate_start``, fault at 1)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class TimingTelemetry:
    """Timing of this period."""

    period_ms: float
    """Control period T (ms)."""
    compute_ms: float
    """Time spent in ``step()`` (ms)."""
    overruns: int
    """Periods that ended after the next deadline, since the loop started."""
    sections_us: dict[str, float]
    """Time per section of ``step()`` (µs): read, track, estimate, control, allocate, safety, write, telemetry."""
    period_error_ms: float | None = None
    """Start of this period relative to its deadline (ms; real-time runner only, else null)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class OperatorTelemetry:
    """The newest operator command."""

    seq: int
    """Its sequence number."""
    enable: bool
    """Deadman enable held."""
    cmd_age_ms: float | None
    """Age of the newest operator command (ms); null before the first."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class ControllerTelemetry:
    """The active controller's settings and its own diagnostics."""

    repetitive_enabled: bool
    """Repetitive control on top of the attitude controller."""
    field_mt: float
    """Field-alignment field magnitude (mT)."""
    kp_nm_per_rad: float
    """Attitude stiffness k_p (N m/rad)."""
    info: dict[str, float | list[float]] = field(default_factory=dict)
    """Controller-specific values (e.g. ``tau_fb_nm``, ``tau_rc_nm``; units in the names)."""
    disturbance_period_s: float | None = None
    """Estimated period of the physiological disturbance (s) while the estimator is locked
    (repetitive control on an estimated period), else null."""
    compensation_engaged: bool = False
    """Disturbance compensation is applied (estimator locked, attitude mode, repetitive on)."""
    respiratory_period_s: float | None = None
    """Estimated period of the respiratory disturbance (s) while its estimator is locked (the
    second learner of repetitive control on estimated periods), else null."""
    respiratory_engaged: bool = False
    """Respiratory compensation is applied (its estimator locked, attitude mode, repetitive on)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class TrialStatus:
    """The trial running in the loop."""

    name: str
    """Trial name."""
    progress: float
    """Fraction of its duration done (0–1)."""
    status: str
    """``queued``, ``running``, ``done``, ``cancelled`` or ``failed``."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class TruthTelemetry:
    """The digital twin's true tip pose (absent on hardware)."""

    p_w_m: Annotated[Vec3, wire("p")]
    """True tip position in W (m)."""
    n_w: Annotated[Vec3, wire("n")]
    """True tip direction in W (unit vector)."""
    alpha_deg: float
    """True α (deg)."""
    beta_deg: float
    """True β (deg)."""
    cardiac_phase: float | None = None
    """The twin's true cardiac phase (cycles since start, cumulative), null without physiological motion."""
    heart_period_s: float | None = None
    """The twin's true instantaneous heart period 60 / HR (s), null without physiological motion."""
    respiratory_phase: float | None = None
    """The twin's true respiratory phase (cycles since start, cumulative), null without physiological motion."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class TelemetryFrame:
    """One control period of the loop (docs/architecture.md §7.4)."""

    seq: int
    """Period counter since the loop started."""
    t_s: Annotated[float, wire("t")]
    """Backend-clock time at the start of the period (s)."""
    state: SystemState
    """System state: idle, running, hold (deadman), fault or estop (latched)."""
    mode: str
    """Control mode: idle, manual, attitude, field_alignment."""
    owner: str | None
    """Who owns the currents: operator, trial, or null."""
    faults: tuple[FaultTelemetry, ...]
    """Latched faults, the e-stop first."""
    hold_reason: str
    """Why the state is hold (empty otherwise)."""
    tip: TipTelemetry
    """The tip pose."""
    ref: ReferenceTelemetry
    """The setpoint."""
    currents: CurrentsTelemetry
    """Coil currents."""
    field: FieldTelemetry
    """Field and gradient at the tip."""
    torque: TorqueTelemetry
    """Torque command and allocation residuals."""
    allocation: AllocationTelemetry
    """The allocation of this period."""
    advancer: AdvancerTelemetry
    """The advancer."""
    thermal: ThermalTelemetry
    """Coil thermal model."""
    timing: TimingTelemetry
    """Compute time per section and loop timing of this period."""
    operator: OperatorTelemetry
    """The operator's newest command and its age."""
    controller: ControllerTelemetry
    """The controller."""
    trial: TrialStatus | None
    """The trial running in the loop, if any."""
    truth: TruthTelemetry | None
    """The twin's truth (digital twin only)."""
    events: tuple[EventTelemetry, ...]
    """The five newest events."""
    headroom: HeadroomTelemetry | None = None
    """Torque headroom at the pose, recomputed at 20 Hz (null without a pose)."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class TelemetryEnvelope:
    """The fields the server's telemetry hub puts in front of each frame on ``/ws/telemetry``
    (the frame's bytes are forwarded as the loop encoded them, not re-encoded)."""

    type: Literal["telemetry"]
    """Message type."""
    loop_wall_t_s: Annotated[float, wire("loop_wall_t")]
    """Unix time the loop published the frame (s)."""
    server_t_s: Annotated[float, wire("server_t")]
    """Unix time the server sent it (s)."""


_FRAME = TypeAdapter(TelemetryFrame)


def encode_frame(frame: TelemetryFrame) -> bytes:
    """The frame as compact JSON with the wire keys (non-finite floats as null)."""
    return _FRAME.dump_json(frame, by_alias=True)


def frame_to_wire(frame: TelemetryFrame) -> dict[str, Any]:
    """The frame as the JSON-able dict a client decodes (wire keys)."""
    return json.loads(encode_frame(frame))


def envelope_prefix(loop_wall_t_s: float, server_t_s: float) -> bytes:
    """The opening of a ``/ws/telemetry`` message, up to (not including) the frame's first key."""
    return b'{"type":"telemetry","loop_wall_t":%.6f,"server_t":%.6f' % (loop_wall_t_s, server_t_s)


def frame_json_schema() -> dict[str, Any]:
    """JSON Schema of an encoded frame (wire keys, a description with units per field)."""
    schema = _FRAME.json_schema(by_alias=True, mode="serialization")
    schema["title"] = "emns.TelemetryFrame"
    return schema


def envelope_json_schema() -> dict[str, Any]:
    """JSON Schema of the envelope fields of a ``/ws/telemetry`` message."""
    return TypeAdapter(TelemetryEnvelope).json_schema(by_alias=True, mode="serialization")


__all__ = [
    "AdvancerTelemetry",
    "AllocationTelemetry",
    "ControllerTelemetry",
    "CurrentsTelemetry",
    "EventTelemetry",
    "FaultTelemetry",
    "FieldTelemetry",
    "OperatorTelemetry",
    "ReferenceTelemetry",
    "SystemState",
    "TelemetryEnvelope",
    "TelemetryFrame",
    "ThermalTelemetry",
    "TimingTelemetry",
    "TipTelemetry",
    "TorqueTelemetry",
    "TrialStatus",
    "TruthTelemetry",
    "encode_frame",
    "envelope_json_schema",
    "envelope_prefix",
    "frame_json_schema",
    "frame_to_wire",
]
