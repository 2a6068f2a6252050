"""The session timeline over REST and WebSocket (``server/events.py``), open to anyone who can read:

- ``GET /api/events?since=<id>&limit=<n>``: the events with ``id > since`` (default 0: from the
  oldest kept), oldest first, at most ``limit`` (1–1000, default 200) per page; the reply's
  ``next_since`` is the ``since`` of the next page, ``truncated`` says events after ``since`` were
  already dropped from the bounded log.
- ``/ws/events?since=<id>``: the same events pushed as they happen, one message each
  (``{"type": "event", ...event}``), starting with those after ``since``.  The client sends
  nothing; any message it sends is answered ``{"type": "error", ...}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from typing import Annotated, Any

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect

from server.deps import State
from server.events import SessionEvent, event_to_wire, page_to_wire

router = APIRouter(tags=["events"])

PAGE_MAX = 1000


@router.get("/api/events", response_model=dict[str, Any])
async def events(st: State, since: Annotated[int, Query(ge=0)] = 0,
                 limit: Annotated[int, Query(ge=1, le=PAGE_MAX)] = 200) -> dict[str, Any]:
    """A page of the timeline (``server.events.EventPage``)."""
    return page_to_wire(st.timeline.page(since, limit))


@router.websocket("/ws/events")
async def ws_events(ws: WebSocket, st: State) -> None:
    await ws.accept()
    try:
        since = max(0, int(ws.query_params.get("since", "0")))
    except ValueError:
        await ws.close(code=1008, reason="since must be an integer id")
        return
    aloop = asyncio.get_running_loop()
    wake = asyncio.Event()

    def on_event(_: SessionEvent) -> None:       # any thread
        with contextlib.suppress(RuntimeError):  # the event loop has closed
            aloop.call_soon_threadsafe(wake.set)

    st.timeline.add_listener(on_event)
    lock = asyncio.Lock()

    async def send(obj: dict[str, Any]) -> None:
        async with lock:
            await ws.send_text(json.dumps(obj))

    async def push() -> None:
        nonlocal since
        while True:
            page = st.timeline.page(since, PAGE_MAX)
            for ev in page.events:
                await send({"type": "event", **event_to_wire(ev)})
            since = page.next_since
            if len(page.events) < PAGE_MAX:
                await wake.wait()
                wake.clear()

    task = asyncio.create_task(push())
    try:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                break
            await send({"type": "error", "error": "/ws/events takes no messages"})
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        task.cancel()
        st.timeline.remove_listener(on_event)
