"""``/api/tune``: gains designed from an identified plant, and identify & tune on the live loop
(docs/architecture.md §7.3; the jobs and proposals live in ``server/tune_jobs.py``).

- ``POST /api/tune/design``: a proposal for given plant params (``emns sysid``'s), never applied.
- ``POST /api/tune/identify`` (seat token): a multisine identification at the present pose on the
  live loop; ``GET /api/tune/identify/{id}``: its progress, then the fit (BLA, σ_n, σ_nl, K, f0, D,
  T_d with standard errors) and the id of the proposal made from it.
- ``GET /api/tune/proposals/{id}``; ``POST /api/tune/proposals/{id}/apply`` (seat token): the
  operator's confirmation, the only way gains reach the loop; ``POST /api/tune/revert`` (seat
  token); ``GET /api/tune/gains``: the gains in effect and the previous ones.

``acceptable`` is false, with the reasons in ``problems``, when the fit is poor (standard errors,
σ_nl/σ_n) or no gain meets the margin targets at the pose rate; such a proposal is refused (422).
"""

from __future__ import annotations

import asyncio
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException
from pydantic import Field

from control.schema import StrictModel
from server.deps import ApiKey, OperatorClaim, State
from server.tune_jobs import design_proposal

router = APIRouter(prefix="/api/tune", tags=["tune"])


class TuneRequest(StrictModel):
    """An identified plant ``e^{−sT_d} K ω0² / (s² + 2Dω0 s + ω0²)`` with standard errors (``*_se``).

    The ranges bound what a guidewire tip on an eMNS can be (the paper's wires: K ~ 1e4–1e6 rad/(N m),
    f0 ~ 3–15 Hz, D ~ 0.03–0.5), with decades of room on each side; outside them the request is
    refused (422), not designed for.  Delays: the paper identifies T_d = 15–48 ms and fluoroscopy
    adds ~60 ms; up to 0.25 s each is accepted.  The lifted loop carries one state per delay
    sample, and a design's CPU grows with their cube (0.02 s: ~0.3 s of CPU here, 0.42 s: ~7 s),
    so longer ones are refused rather than tying up the server for a plant no wire has."""

    K_rad_per_nm: float = Field(ge=1.0, le=1e10)
    K_rad_per_nm_se: float = Field(ge=0.0)
    f0_hz: float = Field(ge=0.05, le=500.0)
    f0_hz_se: float = Field(ge=0.0)
    damping: float = Field(ge=1e-4, le=20.0)
    damping_se: float = Field(ge=0.0)
    delay_s: float = Field(ge=0.0, le=0.25)
    delay_s_se: float = Field(ge=0.0)
    sigma_ratio_median: float | None = Field(None, ge=0.0)
    pose_latency_s: float = Field(0.0, ge=0.0, le=0.25)
    pose_rate_hz: float | None = Field(None, ge=1.0, le=1000.0)


class TuneProposal(StrictModel):
    """The designed gains (not applied), what they give on the modelled loop, and whether to use them."""

    acceptable: bool
    problems: list[str]
    pose_rate_hz: float
    kp_nm_per_rad: float
    kd_nms_per_rad: float
    estimator_model: str
    loop_gain: float
    gain_margin_db: float | None         # None: the phase never crosses −180° (no gain limit)
    phase_margin_deg: float | None       # None: |L| < 1 at every frequency (no crossover)
    crossover_hz: float | None
    closed_loop_bandwidth_hz: float
    repetitive: dict[str, Any]
    integral: dict[str, Any] | None      # k_i, T_i, time constant (None: off); the margins include it
    overlay: dict[str, Any]


@router.post("/design", response_model=TuneProposal)
async def design(st: State, body: TuneRequest, _: ApiKey) -> TuneProposal:
    """A proposal, never applied.  Like trial submission it needs the API key where one is configured
    (it costs a design's worth of CPU in the server process)."""
    try:
        # a design is seconds of CPU: in a worker thread, so the event loop keeps serving
        prop = await asyncio.to_thread(design_proposal, st.cfg, body.model_dump(), body.pose_latency_s,
                                       body.pose_rate_hz)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise HTTPException(422, f"no design for this plant: {exc}") from None
    return TuneProposal(**prop)


class IdentifyRequest(StrictModel):
    """A multisine identification at the present pose (``control.sysid.multisine.SysidConfig``;
    ``None``: its default).  Duration = realisations × periods × period_s (at most 600 s).
    ``amplitude_nm`` None: the RMS torque that moves the configured plant by ~0.5°."""

    axis: Literal["alpha", "beta"] = "alpha"
    period_s: float = Field(2.0, ge=0.2, le=60.0)
    f_max_hz: float = Field(25.0, gt=0.0, le=49.0)
    realisations: int = Field(4, ge=2, le=20)
    periods: int = Field(4, ge=2, le=20)
    transient_periods: int = Field(1, ge=0, le=10)
    amplitude_nm: float | None = Field(None, gt=0.0, le=1e-5)
    seed: int = Field(0, ge=0)


class GainsState(StrictModel):
    """The gains in effect in the loop (``source``: ``config`` or the proposal applied) and the ones before."""

    in_effect: dict[str, Any]
    previous: dict[str, Any] | None


@router.post("/identify")
async def identify(st: State, body: IdentifyRequest, _: OperatorClaim) -> dict[str, Any]:
    """Start a run (the loop must not be driven by a trial); its id and planned duration."""
    return await st.tune.start(body.model_dump())


@router.get("/identify/{jid}")
async def identify_status(st: State, jid: str) -> dict[str, Any]:
    return st.tune.job(jid)


@router.post("/identify/{jid}/cancel")
async def identify_cancel(st: State, jid: str, _: OperatorClaim) -> dict[str, Any]:
    """Stop a running identification (the loop goes idle); the job (``cancelled``, or how it ended)."""
    return await st.tune.cancel(jid)


@router.get("/proposals/{pid}")
async def proposal(st: State, pid: str) -> dict[str, Any]:
    return st.tune.proposal(pid)


@router.post("/proposals/{pid}/apply", response_model=GainsState)
async def apply(st: State, pid: str, _: OperatorClaim) -> dict[str, Any]:
    """The operator's confirmation: the proposal's gains, in effect from the next period."""
    return _gains(await st.tune.apply(pid))


@router.post("/revert", response_model=GainsState)
async def revert(st: State, _: OperatorClaim) -> dict[str, Any]:
    return _gains(await st.tune.revert())


@router.get("/gains", response_model=GainsState)
async def gains(st: State) -> dict[str, Any]:
    return _gains(await st.call("gains_state"))


def _gains(state: dict[str, Any]) -> dict[str, Any]:
    return {"in_effect": state["in_effect"], "previous": state.get("previous")}
