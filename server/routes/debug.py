"""Test-only endpoints, 404 unless ``server.allow_fault_injection``: the twin's fault knobs and
killing the loop process (the reliability suite injects faults through these)."""

from __future__ import annotations

import json

from fastapi import APIRouter, HTTPException

from server.deps import State
from server.models import Ack, FaultKnobsRequest

router = APIRouter(prefix="/api/debug", tags=["debug"])


def _require_fault_injection(st: State) -> None:
    if not st.cfg.server.allow_fault_injection:
        raise HTTPException(404, "fault injection is disabled (server.allow_fault_injection: false)")


@router.post("/fault_knobs", response_model=Ack)
async def fault_knobs(st: State, body: FaultKnobsRequest) -> Ack:
    _require_fault_injection(st)
    res = await st.call("fault_knobs", body.model_dump())
    if not res.get("ok"):
        raise HTTPException(409, res.get("error"))
    st.event("fault_knobs", json.dumps(body.model_dump()))
    return Ack(ok=True)


@router.post("/kill_loop", response_model=Ack)
async def kill_loop(st: State) -> Ack:
    _require_fault_injection(st)
    st.loop.kill_for_test()
    return Ack(ok=True)
