"""Control calls (operator token required, except the e-stop): ``PUT /api/mode``,
``/api/setpoint``, ``/api/command``; ``POST /api/estop`` (open to anyone: stopping is always
allowed) and ``POST /api/reset`` (restarts a dead loop).  The bodies are the loop's command
models (``control.messages``)."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import OperatorClaim, State
from server.models import Ack, CommandRequest, EstopRequest, ModeRequest, SetpointRequest

router = APIRouter(prefix="/api", tags=["control"])


@router.put("/mode", response_model=Ack)
async def mode(st: State, body: ModeRequest, _: OperatorClaim) -> Ack:
    return await st.submit_or_409(body.model_dump(), "operator")


@router.put("/setpoint", response_model=Ack)
async def setpoint(st: State, body: SetpointRequest, _: OperatorClaim) -> Ack:
    return await st.submit_or_409(body.model_dump(), "operator")


@router.put("/command", response_model=Ack)
async def command(st: State, body: CommandRequest, _: OperatorClaim) -> Ack:
    return await st.submit_or_409(body.model_dump(exclude_none=True), "operator")


@router.post("/estop", response_model=Ack)
async def estop(st: State, body: EstopRequest | None = None) -> Ack:
    reason = body.reason if body else "REST e-stop"
    st.event("estop", reason)
    return await st.submit_or_409({"type": "estop", "reason": reason}, "server")


@router.post("/reset", response_model=Ack)
async def reset(st: State, _: OperatorClaim) -> Ack:
    if not st.loop.alive:
        await st.restart_loop("reset after loop death")
        return Ack(ok=True)
    return await st.submit_or_409({"type": "reset"}, "operator")
