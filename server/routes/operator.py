"""The operator session over REST: ``POST /api/operator/claim`` (one operator at a time; the
API key when one is configured) and ``POST /api/operator/release`` (docs/architecture.md §6)."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, Header, HTTPException

from server.auth import bearer_token
from server.deps import State
from server.models import Ack, ClaimRequest, ClaimResponse

router = APIRouter(prefix="/api/operator", tags=["operator"])

CLAIM_APPLIED_TIMEOUT_S = 3.0


@router.post("/claim", response_model=ClaimResponse)
async def claim(st: State, body: ClaimRequest | None = None,
                x_api_key: Annotated[str | None, Header()] = None) -> ClaimResponse:
    """Take the console; returns once a telemetry frame shows the operator owning the currents."""
    name = body.name if body else "operator"
    c = st.claims.claim(name, x_api_key)
    if st.trials.realtime_id is not None:
        # checked before the loop is told anything: a claim would take the currents from the trial
        st.claims.force_release()
        raise HTTPException(409, f"realtime trial {st.trials.realtime_id} holds the system; cancel it first")
    if st.loop.alive:
        f0 = st.hub.latest_frame()
        seq0 = f0.get("seq", -1) if f0 else -1
        try:
            ack = await st.submit({"type": "claim", "owner": "operator"}, "server")
        except HTTPException:
            st.claims.force_release()
            raise
        if not ack.get("ok"):
            st.claims.force_release()
            raise HTTPException(409, ack.get("error") or "the loop refused the claim")
        # the loop applies the claim at its next period: return once a later frame shows it
        t_end = time.monotonic() + CLAIM_APPLIED_TIMEOUT_S
        while time.monotonic() < t_end:
            f = st.hub.latest_frame()
            if f is not None and f.get("seq", -1) > seq0 + 1 and f.get("owner") == "operator":
                break
            await asyncio.sleep(0.005)
    st.event("claim", f"operator {name!r}")
    return ClaimResponse(token=c.token, name=c.name, claim_timeout_s=st.claims.claim_timeout_s)


@router.post("/release", response_model=Ack)
async def release(st: State, authorization: Annotated[str | None, Header()] = None) -> Ack:
    c = st.claims.release(bearer_token(authorization))
    if st.loop.alive:
        await st.release_operator(f"operator {c.name!r} released")
    return Ack(ok=True)
