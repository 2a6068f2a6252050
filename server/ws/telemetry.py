"""``/ws/telemetry``: the newest telemetry frame whenever the client has credit (docs/architecture.md §7.4).

``?credit=k`` sets the initial credit; ``{"type": "credit", "n": k}`` adds k and
``{"type": "ack", "seq": s}`` adds one (both capped at ``server.telemetry_max_credit``).  Nothing
is queued per client (:class:`server.telemetry_hub.TelemetryHub`); bad messages are answered
``{"type": "error", "error": "<words>"}`` and change nothing.
"""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.deps import State
from server.middleware import strict_json_loads
from server.telemetry_hub import ClientState

router = APIRouter()


def _apply_credit_message(c: ClientState, raw: str, max_credit: int) -> None:
    """Add the credit a client message grants (ValueError with the reason for anything else)."""
    msg = strict_json_loads(raw)
    if not isinstance(msg, dict):
        raise ValueError("message must be a JSON object")
    kind = msg.get("type")
    if kind == "credit":
        n = msg.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or not 0 < n <= max_credit:
            raise ValueError(f"credit n must be an integer in 1..{max_credit}")
        c.credit = min(c.credit + n, max_credit)
    elif kind == "ack":
        c.credit = min(c.credit + 1, max_credit)
    else:
        raise ValueError(f"unknown message type {kind!r} (expected 'credit' or 'ack')")
    c.wake.set()


@router.websocket("/ws/telemetry")
async def ws_telemetry(ws: WebSocket, st: State) -> None:
    scfg = st.cfg.server
    await ws.accept()
    try:
        credit = int(ws.query_params.get("credit", scfg.telemetry_initial_credit))
    except ValueError:
        credit = scfg.telemetry_initial_credit
    credit = max(0, min(credit, scfg.telemetry_max_credit))
    c = st.hub.register(credit)
    lock = asyncio.Lock()

    async def send(text: str) -> None:
        async with lock:
            await ws.send_text(text)

    task = asyncio.create_task(st.hub.sender(c, send))
    try:
        while True:
            frame = await ws.receive()
            if frame["type"] == "websocket.disconnect":
                break
            raw = frame.get("text")
            if raw is None:
                await send(json.dumps({"type": "error", "error": "binary messages are not accepted"}))
                continue
            try:
                _apply_credit_message(c, raw, scfg.telemetry_max_credit)
            except ValueError as exc:
                await send(json.dumps({"type": "error", "error": str(exc)}))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        task.cancel()
        st.hub.unregister(c)
