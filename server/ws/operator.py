"""``/ws/operator``: the operator's commands over a WebSocket (docs/architecture.md §7.4, §6).

The token comes as an ``Authorization: Bearer <token>`` header (what non-browser clients send),
as ``?token=`` (browsers cannot set WebSocket headers) or as a first ``{"type": "auth", "token"}``
message (4401 missing, 4403 wrong); then every message is a loop command (``control.messages``) or
a ping.  Every loop command is answered once, in arrival order: ``{type: "ack", seq, ok, error}``
(``superseded: true`` for one never forwarded); a ping is answered at once, ahead of acks still
owed.  A disconnect releases the deadman (an explicit zero command); the claim itself stays until
its timeout.

The socket is read without ever waiting on the loop (:class:`OperatorSession`): each message is
forwarded as it is read (pipelined, up to ``OPERATOR_MAX_IN_FLIGHT`` loop calls in flight), and
of the ``command`` messages read together (a backlog after a stall, or while the window is full)
only the newest is forwarded -- the others are acked as superseded.  One pipe and one reader thread
in the loop keep the forwarding order, so the loop never applies an older command after a newer
one; the acks are sent in the same order by a second task.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque
from collections.abc import Coroutine
from typing import Any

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
OPERATOR_MAX_IN_FLIGHT = 64    # loop calls awaiting their ack: 1.6 s of round trip at 40 Hz (the loop's queue: 256)
OPERATOR_MAX_PENDING = 256     # replies owed; beyond, the socket is not read until the client takes them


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
    try:
        await ws.send_text(json.dumps({"type": "hello", "name": c.name, "claim_timeout_s": st.claims.claim_timeout_s}))
        await OperatorSession(st, ws, token).run()
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        st.n_operator_ws -= 1
        # Disconnect = release of the deadman: an explicit zero, behind everything this socket
        # forwarded (the same pipe); the claim itself stays until its timeout.
        if st.loop.alive and st.claims.current is not None:
            with contextlib.suppress(HTTPException):
                await st.submit({"type": "command", "enable": False}, "operator")


class OperatorSession:
    """One authenticated operator socket: a reader that never waits on the loop, a forwarding
    window with newest-command-wins, and an acker that sends one reply per message in order.

    - ``outbox``: one future per message owed a reply, in arrival order; the acker sends each
      when it and all before it are done.
    - ``pending``: loop messages read but not yet forwarded (the reader schedules :meth:`pump`
      after it has taken what the socket holds, so a backlog read in one go is coalesced).
    - An ``estop`` is forwarded at once, window or not, with everything read before it.
    """

    def __init__(self, st: ServerState, ws: WebSocket, token: str) -> None:
        self.st, self.ws, self.token = st, ws, token
        self.outbox: deque[asyncio.Future[dict]] = deque()
        self.pending: deque[tuple[asyncio.Future[dict], dict, int | None]] = deque()
        self.n_commands_pending = 0
        self.n_estops_pending = 0
        self.in_flight = 0
        self.closed = False
        self._owed = asyncio.Event()        # the outbox got an entry
        self._room = asyncio.Event()        # the outbox lost one (or the acker ended)
        self._send_lock = asyncio.Lock()
        self._pump_scheduled = False
        self._tasks: set[asyncio.Task[dict]] = set()     # the forwarded messages' acks being awaited
        self._aloop = asyncio.get_running_loop()

    async def send(self, reply: dict) -> None:
        async with self._send_lock:
            await self.ws.send_text(json.dumps(reply))

    async def run(self) -> None:
        acker = asyncio.create_task(self._acker())
        try:
            await self._read()
        finally:
            self.closed = True
            self.pump(flush=True)           # what was read before the close still reaches the loop, in order
            acker.cancel()
            await asyncio.wait([acker])          # it ends with the socket: its error, if any, is that
            if not acker.cancelled():
                acker.exception()

    async def _read(self) -> None:
        while True:
            while len(self.outbox) >= OPERATOR_MAX_PENDING:     # flow control: the client is not reading
                if self.closed:
                    return
                self._room.clear()
                await self._room.wait()
            if self.closed:
                return
            msg = await self.ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            try:
                self.st.claims.verify(self.token)       # every message refreshes the claim, as it is read
            except ClaimError as exc:
                await self.send({"type": "error", "error": exc.message})
                await self.ws.close(code=4403)
                return
            raw = msg.get("text")
            if raw is None:
                self._owe().set_result({"type": "error", "error": "binary messages are not accepted"})
                continue
            kind, parsed, seq = _parse_message(raw)
            if kind == "ping":
                await self.send({"type": "pong", "seq": seq, "server_t": time.time()})
            elif kind == "invalid":
                self._owe().set_result(parsed)
            else:
                self.pending.append((self._owe(), parsed, seq))
                self.n_commands_pending += parsed["type"] == "command"
                self.n_estops_pending += parsed["type"] == "estop"
                if not self._pump_scheduled:
                    self._pump_scheduled = True
                    self._aloop.call_soon(self.pump)

    def _owe(self) -> asyncio.Future[dict]:
        fut: asyncio.Future[dict] = self._aloop.create_future()
        self.outbox.append(fut)
        self._owed.set()
        return fut

    def pump(self, flush: bool = False) -> None:
        """Forward what the window allows, oldest first; a ``command`` with a newer one behind it
        is acked as superseded instead.  ``flush`` (the socket closed): forward every message
        but the commands (the release's zero supersedes them)."""
        self._pump_scheduled = False
        while self.pending and (flush or self.n_estops_pending or self.in_flight < OPERATOR_MAX_IN_FLIGHT):
            fut, msg, seq = self.pending.popleft()
            kind = msg["type"]
            if kind == "command":
                self.n_commands_pending -= 1
                if flush or self.n_commands_pending > 0:
                    fut.set_result({"type": "ack", "seq": seq, "ok": True, "error": None, "superseded": True,
                                    "server_t": time.time()})
                    continue
            self.n_estops_pending -= kind == "estop"
            self.in_flight += 1
            # sent here, synchronously, so the pipe's order is the order of the pump (and a later
            # caller's command, e.g. the release's zero, comes behind it)
            ack = self.st.submit_nowait(msg, "server" if kind == "estop" else "operator")
            task = asyncio.create_task(self._forwarded(ack, msg, seq))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
            task.add_done_callback(lambda t, fut=fut, seq=seq: _settle(fut, t, seq))

    async def _forwarded(self, ack_of: Coroutine[Any, Any, dict], msg: dict, seq: int | None) -> dict:
        """The reply to a message already sent to the loop, from its ack."""
        try:
            ack = await ack_of
        except HTTPException as exc:
            return {"type": "ack", "seq": seq, "ok": False, "error": exc.detail}
        finally:
            self.in_flight -= 1
            if self.pending and not self.closed:
                self.pump()
        if msg["type"] == "estop":
            self.st.event("estop", str(msg.get("reason", "operator e-stop")))
        return {"type": "ack", "seq": seq if seq is not None else ack.get("seq"), "ok": bool(ack.get("ok")),
                "error": ack.get("error"), "server_t": time.time()}

    async def _acker(self) -> None:
        try:
            while True:
                while not self.outbox:
                    self._owed.clear()
                    await self._owed.wait()
                reply = await self.outbox[0]
                self.outbox.popleft()
                self._room.set()
                await self.send(reply)
        finally:
            self.closed = True
            self._room.set()


def _settle(fut: asyncio.Future[dict], task: asyncio.Task[dict], seq: int | None) -> None:
    """Resolve an outbox entry with its forwarding task's ack."""
    if fut.done():
        return
    if task.cancelled():
        fut.set_result({"type": "ack", "seq": seq, "ok": False, "error": "server shutting down"})
    elif task.exception() is not None:
        fut.set_result({"type": "ack", "seq": seq, "ok": False, "error": f"server error: {task.exception()}"})
    else:
        fut.set_result(task.result())


def _parse_message(raw: str) -> tuple[str, dict, int | None]:
    """``(kind, message, seq)`` of one operator message: ``ping``, ``invalid`` (the message is
    then its error ack) or ``loop`` (a validated loop command; a non-``command`` message's
    ``seq`` is taken off it, the loop does not know it)."""
    seq = None
    try:
        msg = strict_json_loads(raw)
        if not isinstance(msg, dict):
            raise ValueError("message must be a JSON object")
        kind = msg.get("type")
        if kind == "ping":
            return "ping", msg, msg.get("seq")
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
        return "invalid", {"type": "ack", "seq": seq, "ok": False,
                           "error": f"invalid message: {format_validation_error(exc)}"}, seq
    except ValueError as exc:
        return "invalid", {"type": "ack", "seq": seq, "ok": False, "error": f"invalid message: {exc}"}, seq
    return "loop", msg, seq
