"""``POST /api/tune/design``: gains proposed for an identified plant (``emns sysid``'s params),
with their predicted margins and closed-loop bandwidth (``control/controllers/design.py``).

Nothing is applied: the answer is a proposal.  ``acceptable`` is false, with the reasons in
``problems``, when the fit is poor (standard errors, σ_nl/σ_n) or no gain meets the margin
targets at the requested pose rate; the proposal's overlay then must not be used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, HTTPException
from pydantic import Field

from control.controllers.design import Plant, design_controller
from control.controllers.resolve import loop_of
from control.schema import StrictModel
from control.sysid.results import fit_problems
from server.deps import ApiKey, State

router = APIRouter(prefix="/api/tune", tags=["tune"])


class TuneRequest(StrictModel):
    """An identified plant ``e^{−sT_d} K ω0² / (s² + 2Dω0 s + ω0²)`` with standard errors (``*_se``).

    The ranges bound what a guidewire tip on an eMNS can be (the paper's wires: K ~ 1e4–1e6 rad/(N m),
    f0 ~ 3–15 Hz, D ~ 0.03–0.5), with decades of room on each side; outside them the request is
    refused (422), not designed for."""

    K_rad_per_nm: float = Field(ge=1.0, le=1e10)
    K_rad_per_nm_se: float = Field(ge=0.0)
    f0_hz: float = Field(ge=0.05, le=500.0)
    f0_hz_se: float = Field(ge=0.0)
    damping: float = Field(ge=1e-4, le=20.0)
    damping_se: float = Field(ge=0.0)
    delay_s: float = Field(ge=0.0, le=1.0)
    delay_s_se: float = Field(ge=0.0)
    sigma_ratio_median: float | None = Field(None, ge=0.0)
    pose_latency_s: float = Field(0.0, ge=0.0, le=1.0)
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
    overlay: dict[str, Any]


@router.post("/design", response_model=TuneProposal)
async def design(st: State, body: TuneRequest, _: ApiKey) -> TuneProposal:
    """A proposal, never applied.  Like trial submission it needs the API key where one is configured
    (it costs a design's worth of CPU in the server process)."""
    plant = Plant(body.K_rad_per_nm, body.f0_hz, body.damping, body.delay_s, body.pose_latency_s)
    loop = loop_of(st.cfg, body.pose_rate_hz)
    dc = st.cfg.controllers.design
    try:
        d = design_controller(plant, loop, dc.phase_margin_deg, dc.gain_margin_db)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise HTTPException(422, f"no design for this plant: {exc}") from None
    a, r = d.attitude, d.repetitive
    problems = fit_problems(body.model_dump())
    if not a.targets_met:
        problems.append(f"margins below target: no gain gives PM >= {a.pm_target_deg:g} deg and GM >= "
                        f"{a.gm_target_db:g} dB at {loop.pose_rate_hz:g} Hz pose (best: GM {a.gain_margin_db:.1f} dB, "
                        f"PM {a.phase_margin_deg:.0f} deg)")
    pm = None if a.phase_margin_deg == float("inf") else a.phase_margin_deg
    gm = None if a.gain_margin_db == float("inf") else a.gain_margin_db
    return TuneProposal(
        acceptable=not problems, problems=problems, pose_rate_hz=loop.pose_rate_hz,
        kp_nm_per_rad=a.kp_nm_per_rad, kd_nms_per_rad=a.kd_nms_per_rad, estimator_model=a.estimator_model,
        loop_gain=a.loop_gain, gain_margin_db=gm, phase_margin_deg=pm, crossover_hz=a.crossover_hz,
        closed_loop_bandwidth_hz=a.closed_loop_bandwidth_hz,
        repetitive={"gain": r.gain, "lead_ms": r.lead_ms, "window": r.window, "rho_max": r.rho_max},
        overlay=d.config_overlay(),
    )
