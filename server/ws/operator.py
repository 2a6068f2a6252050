"""``/ws/operator``: the operator's commands over a WebSocket (docs/architecture.md §7.3, §6).

The token comes as an ``Authorization: Bearer <token>`` header (what non-browser clients send),
as ``?token=`` (browsers cannot set WebSocket headers) or as a first ``{"type": "auth", "token"}``
message (4401 missing, 4403 wrong); then every message is a loop command (``control.messages``) or a ping, each answered
once and in order: ``{type: "ack", seq, ok, error}``.  Newest command wins: a ``command`` message
still queued behind a newer one is acked as superseded and never reaches the loop.  A disconnect
releases the deadman (an explicit zero command); the claim itself stays until its timeout.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque

from fastapi import APIRouter, HTTPException, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from control.messages import parse_command
from control.schema import format_validation_error
from server.auth import Claim, ClaimError, bearer_token
from server.deps import State
from server.middleware import strict_json_loads
from server.state import ServerState

router = APIRouter()

WS_AUTH_TIMEOUT_S = 5.0
OPERATOR_MAX_PENDING = 256         # messages queued behind a slow loop; beyond, the oldest go unanswered


async def _authenticate(st: ServerState, ws: WebSocket) -> tuple[str, Claim] | None:
    """The token (Bearer header, ``?token=`` or a first auth message) and its claim; None after
    closing the socket with 4401 (no token) or 4403 (wrong token)."""
    token = bearer_token(ws.headers.get("authorization")) or ws.query_params.get("token")
    try:
        if token is None:
            frame = await asyncio.wait_for(ws.receive(), WS_AUTH_TIMEOUT_S)
            if frame["type"] == "websocket.disconnect":
                return None
            try:
                first = strict_json_loads(frame["text"]) if frame.get("text") is not None else None
            except ValueError:
                first = None
            if not isinstance(first, dict) or first.get("type") != "auth" or not isinstance(first.get("token"), str):
                await ws.send_text(json.dumps({"type": "error", "error": "first message must be "
                                                                         '{"type": "auth", "token": "<token>"}'}))
                await ws.close(code=4401)
                return None
            token = first["token"]
        try:
            return token, st.claims.verify(token)
        except ClaimError as exc:
            await ws.send_text(json.dumps({"type": "error", "error": exc.message}))
            await ws.close(code=4401 if exc.status == 401 else 4403)
            return None
    except (TimeoutError, WebSocketDisconnect):
        with contextlib.suppress(Exception):
            await ws.close(code=4401)
        return None


@router.websocket("/ws/operator")
async def ws_operator(ws: WebSocket, st: State) -> None:
    await ws.accept()
    auth = await _authenticate(st, ws)
    if auth is None:
        return
    token, c = auth
    st.n_operator_ws += 1
    await ws.send_text(json.dumps({"type": "hello", "name": c.name, "claim_timeout_s": st.claims.claim_timeout_s}))
    # A reader task queues what arrives; this task answers in order.  Newest command wins: a
    # "command" message still queued behind a newer one is acked as superseded and never reaches
    # the loop, so a server that falls behind never applies stale teleoperation commands late
    # (to the loop a late command would look fresh to the deadman).
    pending: deque[str | None] = deque()
    wake = asyncio.Event()
    gone = asyncio.Event()

    async def reader() -> None:
        try:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                if len(pending) >= OPERATOR_MAX_PENDING:
                    pending.popleft()          # overloaded: the oldest goes unanswered
                pending.append(msg.get("text"))
                wake.set()
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            gone.set()
            wake.set()

    rx = asyncio.create_task(reader())
    try:
        while not (gone.is_set() and not pending):
            await wake.wait()
            wake.clear()
            while pending:
                raw = pending.popleft()
                if raw is None:
                    await ws.send_text(json.dumps({"type": "error", "error": "binary messages are not accepted"}))
                    continue
                try:
                    st.claims.verify(token)
                except ClaimError as exc:
                    await ws.send_text(json.dumps({"type": "error", "error": exc.message}))
                    await ws.close(code=4403)
                    return
                seq = _command_seq(raw)
                if seq is not False and any(_command_seq(r) is not False for r in pending if r is not None):
                    reply = {"type": "ack", "seq": seq, "ok": True, "error": None, "superseded": True,
                             "server_t": time.time()}
                else:
                    reply = await _operator_message(st, raw)
                await ws.send_text(json.dumps(reply))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        rx.cancel()
        st.n_operator_ws -= 1
        # Disconnect = release of the deadman: an explicit zero (the claim itself stays until timeout).
        if st.loop.alive and st.claims.current is not None:
            with contextlib.suppress(HTTPException):
                await st.submit({"type": "command", "enable": False}, "operator")


def _command_seq(raw: str) -> int | bool | None:
    """The ``seq`` of a valid ``command`` message (None without one), False for anything else."""
    if '"command"' not in raw:
        return False
    try:
        msg = strict_json_loads(raw)
        if not isinstance(msg, dict) or msg.get("type") != "command":
            return False
        parse_command(msg)
    except (ValueError, ValidationError):
        return False
    seq = msg.get("seq")
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


async def _operator_message(st: ServerState, raw: str) -> dict:
    """The reply to one operator message: pong, or the loop's ack of the command it carries."""
    seq = None
    try:
        msg = strict_json_loads(raw)
        if not isinstance(msg, dict):
            raise ValueError("message must be a JSON object")
        kind = msg.get("type")
        if kind == "ping":
            return {"type": "pong", "seq": msg.get("seq"), "server_t": time.time()}
        if kind in ("claim", "auth"):
            raise ValueError(f"message type {kind!r} is not accepted here (claim over REST)")
        if kind != "command" and "seq" in msg:
            seq = msg.pop("seq")
            if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
                raise ValueError("seq must be a non-negative integer")
        else:
            seq = msg.get("seq") if isinstance(msg.get("seq"), int) else None
        parse_command(msg)
    except ValidationError as exc:
        return {"type": "ack", "seq": seq, "ok": False, "error": f"invalid message: {format_validation_error(exc)}"}
    except ValueError as exc:
        return {"type": "ack", "seq": seq, "ok": False, "error": f"invalid message: {exc}"}
    source = "server" if msg.get("type") == "estop" else "operator"
    try:
        ack = await st.submit(msg, source)
    except HTTPException as exc:
        return {"type": "ack", "seq": seq, "ok": False, "error": exc.detail}
    if msg.get("type") == "estop":
        st.event("estop", str(msg.get("reason", "operator e-stop")))
    return {"type": "ack", "seq": seq if seq is not None else ack.get("seq"), "ok": bool(ack.get("ok")),
            "error": ack.get("error"), "server_t": time.time()}
