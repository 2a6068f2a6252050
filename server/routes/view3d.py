"""Pairing a 3D viewer with the operator's seat for click-to-steer (docs/architecture.md §7.8):
``GET /api/view3d/steer`` (the viewers waiting for a pairing, and the paired one),
``POST /api/view3d/steer/pair`` (allow the viewer that shows this code) and
``POST /api/view3d/steer/unpair``.  All need the operator token; the pairing holds that token
and ends when it no longer verifies (``server/view3d/steer.py``)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from pydantic import Field

from control.schema import StrictModel
from server.deps import OperatorClaim, State
from server.models import Ack
from server.state import ServerState

router = APIRouter(prefix="/api/view3d/steer", tags=["view3d"])


class PairRequest(StrictModel):
    """The 4-digit code the 3D viewer shows after "Steer from this view"."""

    code: str = Field(pattern=r"^[0-9]{4}$")


class PairingInfo(StrictModel):
    code: str
    age_s: float | None = None
    operator: str | None = None


class SteerState(StrictModel):
    """Viewers waiting to be allowed (``pending``) and the one that steers (``paired``, or null)."""

    pending: list[PairingInfo]
    paired: PairingInfo | None


def _steering(st: ServerState):
    s = getattr(st.viser, "steering", None) if st.viser is not None else None
    if s is None:
        raise HTTPException(409, "no 3D view with steering is running (server.viser_enabled)")
    return s


@router.get("", response_model=SteerState)
async def steer_state(st: State, _: OperatorClaim) -> SteerState:
    s = _steering(st)
    paired = s.pairing.paired()
    return SteerState(pending=[PairingInfo(**p) for p in s.pairing.pending()],
                      paired=PairingInfo(**paired) if paired else None)


@router.post("/pair", response_model=Ack)
async def pair(st: State, body: PairRequest, claim: OperatorClaim) -> Ack:
    s = _steering(st)
    try:
        s.pairing.pair(body.code, claim.token, claim.name)
    except KeyError:
        raise HTTPException(404, f"no 3D viewer waits with code {body.code} (press 'Steer from this view' "
                                 "in the 3D view; a request lapses after 2 min)") from None
    st.event("view3d_paired", f"3D viewer {body.code} steers for operator {claim.name!r}")
    return Ack(ok=True)


@router.post("/unpair", response_model=Ack)
async def unpair(st: State, _: OperatorClaim) -> Ack:
    _steering(st).pairing.unpair()
    return Ack(ok=True)
