"""Wire models of the REST API (docs/architecture.md §7.3): every request body and response.

Bodies are strict (unknown fields and non-finite numbers are errors).  The control bodies are
the loop's own command models (``control.messages``), so a REST call and a ``/ws/operator``
message are validated by the same model; the ``type`` field they carry is optional here (the
route names it).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, StrictBool

from control.messages import ModeCommand, OperatorCommand, SetpointCommand
from control.schema import StrictModel, StrictResponse
from control.trials import TrialSpec


class ErrorBody(StrictModel):
    """Every error response: what was wrong, in words."""

    detail: str


class ValidationErrorBody(StrictModel):
    """422: the request does not match its model; ``errors`` lists each offending field."""

    detail: str
    errors: list[dict[str, Any]] = Field(default_factory=list)


# Documented on every operation (OpenAPI), so that clients and the schema fuzzer know them.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorBody, "description": "Malformed body: invalid JSON or a NaN/Infinity literal"},
    401: {"model": ErrorBody, "description": "Missing operator token or API key"},
    403: {"model": ErrorBody, "description": "Wrong or expired operator token, or wrong API key"},
    404: {"model": ErrorBody, "description": "No such trial or output, or a disabled test-only endpoint"},
    409: {"model": ErrorBody, "description": "Refused in the present state (claimed, latched, loop not running)"},
    413: {"model": ErrorBody, "description": "Request body larger than server.max_body_bytes"},
    415: {"model": ErrorBody, "description": "Request body is not application/json"},
    422: {"model": ValidationErrorBody, "description": "Request does not match its model (names the fields)"},
    504: {"model": ErrorBody, "description": "The control loop did not answer in time"},
}


class Ack(StrictModel):
    """A control call's answer: accepted (``ok``), or why not; ``seq`` echoes the command's."""

    ok: bool
    error: str | None = None
    seq: int | None = None


# --- operator session -----------------------------------------------------------------------------


class ClaimRequest(StrictModel):
    name: str = Field("operator", min_length=1, max_length=60)


class ClaimResponse(StrictModel):
    """The operator token (``Authorization: Bearer``) and the silence after which the claim lapses."""

    token: str
    name: str
    claim_timeout_s: float


# --- control (the loop's command models) ------------------------------------------------------------


class ModeRequest(ModeCommand):
    """``PUT /api/mode``: the loop's ``mode`` command."""


class SetpointRequest(SetpointCommand):
    """``PUT /api/setpoint``: the loop's ``setpoint`` command (tip angles in H, degrees)."""


class CommandRequest(OperatorCommand):
    """``PUT /api/command``: one teleoperation command, honoured for the deadman time (250 ms)
    only, like one ``/ws/operator`` command message; ``enable`` defaults to true here."""

    enable: StrictBool = True


class EstopRequest(StrictModel):
    reason: str = Field("REST e-stop", max_length=200)


class FaultKnobsRequest(StrictModel):
    """Test-only fault knobs (``server.allow_fault_injection``): names of
    ``control.twin.faults.FaultKnobs`` and ``reply_delay_ms`` (every reply of the loop process held
    back that long, 0–5000 ms, the loop itself unslowed); ``clear`` resets all knobs first."""

    clear: bool = False
    set: dict[str, bool | int | float | None] = Field(default_factory=dict)


# --- trials -----------------------------------------------------------------------------------------


class TrialRequest(TrialSpec):
    """A trial spec (docs/architecture.md §7.2) plus ``realtime``: true drives the live system (refused
    while an operator holds it), false runs a separate batch twin as fast as possible."""


class TrialCreated(StrictModel):
    id: str


class TrialRecord(StrictResponse):
    """One registry row (times are Unix seconds); metrics may hold non-finite figures."""

    id: str
    name: str
    spec: dict[str, Any]
    realtime: bool
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    metrics: dict[str, Any] | None = None
    out_dir: str | None = None
    paths: dict[str, str] | None = None
    error: str | None = None


class TrialPreset(StrictModel):
    """One spec file of ``config/trials/``: its ``name``, the file name, the leading comment as
    one line (what it reproduces) and the spec exactly as written in the file."""

    name: str
    file: str
    description: str
    spec: dict[str, Any]


# --- health -----------------------------------------------------------------------------------------


class LoopHealth(StrictResponse):
    """The loop process: alive, its pid, how often it was started, and its timing statistics
    (the newest the loop pushed, ``stats_age_s`` old; None before the first)."""

    alive: bool
    pid: int | None
    starts: int
    heartbeat_age_s: float | None
    stats: dict[str, Any] | None = None
    stats_age_s: float | None = None


class Health(StrictResponse):
    """``GET /api/health``: state, loop, operator, clients, frames, viser and recording."""

    status: Literal["ok", "fault"]
    state: str
    reason: str | None
    uptime_s: float
    loop: LoopHealth
    operator: dict[str, Any]
    clients: dict[str, int]
    frames: dict[str, int]
    viser_url: str | None
    recording: str | None
