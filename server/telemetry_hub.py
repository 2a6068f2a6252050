"""Telemetry fan-out in the server process: newest frame wins, credit-based flow control.

One reader thread polls the loop's :class:`~server.frame_ring.FrameRing` every ~2 ms, hands
every new frame to the recorder (``/telemetry``) and to listeners, keeps the newest frame, and
wakes the WebSocket senders (one ``asyncio.Event`` per client, set through
``call_soon_threadsafe``).  Each ``/ws/telemetry`` client has a credit counter: a send costs one
credit, ``{"type": "credit", "n": k}`` adds k and ``{"type": "ack", "seq": s}`` adds one (capped).
A client without credit gets nothing until it acks, and then only the newest frame — nothing
is ever queued per client, so a slow client sees fewer, fresh frames and can neither slow the
loop nor the other clients.  Sends are additionally rate-limited to ``telemetry_max_hz``.

Wire format of a telemetry message: the loop's encoded frame (``control.telemetry.TelemetryFrame``,
docs/architecture.md §7.4) with the fields of ``control.telemetry.TelemetryEnvelope`` spliced in
front: ``"type": "telemetry"``, ``"loop_wall_t"`` (Unix time the loop published it) and
``"server_t"`` (Unix time of this send).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from control.telemetry import envelope_prefix

log = logging.getLogger("emns.hub")


@dataclass
class Latest:
    index: int
    wall_t: float
    data: bytes
    frame: dict
    ring: Any = None
    """The ring this frame was read from: a frame of a loop that has been replaced is never served."""


@dataclass(eq=False)
class ClientState:
    credit: int
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    sent: int = 0
    last_index: int = -1
    last_send_mono: float = 0.0


def splice(data: bytes, wall_t: float, server_t: float) -> bytes:
    """Prefix the envelope fields (``control.telemetry.TelemetryEnvelope``) onto an encoded
    frame without re-encoding it."""
    if not data.startswith(b"{"):
        raise ValueError("telemetry frame is not a JSON object")
    return envelope_prefix(wall_t, server_t) + (b"," + data[1:] if data != b"{}" else b"}")


class TelemetryHub:
    """Reads frames from the current ring (``ring_getter()`` may change on loop restart)."""

    def __init__(self, ring_getter: Callable[[], Any], max_hz: float = 60.0,
                 poll_s: float = 0.002) -> None:
        self._ring_getter = ring_getter
        self.max_hz = max_hz
        self.poll_s = poll_s
        self._latest: Latest | None = None
        self._listeners: list[Callable[[int, float, bytes], None]] = []
        self._frame_listeners: list[Callable[[dict], None]] = []
        self._clients: set[ClientState] = set()
        self._clients_lock = threading.Lock()
        self._aloop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_seen = 0
        self.frames_missed = 0

    # -- wiring --
    def add_listener(self, fn: Callable[[int, float, bytes], None]) -> None:
        """``fn(index, wall_t, json_bytes)`` for every frame (reader thread; keep it short)."""
        self._listeners.append(fn)

    def add_frame_listener(self, fn: Callable[[dict], None]) -> None:
        """``fn(frame_dict)`` for the newest frame of each poll (reader thread)."""
        self._frame_listeners.append(fn)

    def start(self, aloop: asyncio.AbstractEventLoop) -> None:
        self._aloop = aloop
        self._thread = threading.Thread(target=self._run, name="telemetry-hub", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    @property
    def latest(self) -> Latest | None:
        """The newest frame of the current loop's ring (None until that loop has published one: after
        a restart the dead loop's last frame is not the state of the system any more)."""
        lt = self._latest
        return lt if lt is not None and lt.ring is self._ring_getter() else None

    def latest_frame(self) -> dict | None:
        lt = self.latest
        return None if lt is None else lt.frame

    def reset_ring(self) -> None:
        """Forget the position in the ring (after a loop restart: a new ring starts at 0)."""
        self._ring_reset = True

    # -- reader thread --
    def _run(self) -> None:
        ring = None
        last = -1
        self._ring_reset = False
        while not self._stop.is_set():
            cur = self._ring_getter()
            if cur is not ring or self._ring_reset:
                ring, last, self._ring_reset = cur, -1, False
            if ring is None:
                time.sleep(0.05)
                continue
            try:
                got = ring.read_since(last)
            except (TypeError, ValueError, AttributeError):  # ring closed under us (restart)
                ring = None
                continue
            if got:
                if last >= 0 and got[0][0] > last + 1:
                    self.frames_missed += got[0][0] - last - 1
                for idx, wall, data in got:
                    self.frames_seen += 1
                    for fn in self._listeners:
                        try:
                            fn(idx, wall, data)
                        except Exception:
                            log.exception("telemetry listener failed")
                idx, wall, data = got[-1]
                last = idx
                try:
                    frame = json.loads(data)
                except ValueError:
                    frame = {"error": "undecodable telemetry frame"}
                self._latest = Latest(idx, wall, data, frame, ring)
                for fn in self._frame_listeners:
                    try:
                        fn(frame)
                    except Exception:
                        log.exception("frame listener failed")
                if self._aloop is not None:
                    with contextlib.suppress(RuntimeError):
                        self._aloop.call_soon_threadsafe(self._wake_all)
            time.sleep(self.poll_s)

    def _wake_all(self) -> None:
        with self._clients_lock:
            clients = list(self._clients)
        for c in clients:
            c.wake.set()

    # -- per-client fan-out (asyncio) --
    def register(self, credit: int) -> ClientState:
        c = ClientState(credit=credit)
        with self._clients_lock:
            self._clients.add(c)
        c.wake.set()
        return c

    def unregister(self, c: ClientState) -> None:
        with self._clients_lock:
            self._clients.discard(c)

    @property
    def n_clients(self) -> int:
        return len(self._clients)

    async def sender(self, c: ClientState, send: Callable[[str], Any]) -> None:
        """Send the newest frame whenever there is credit, a frame newer than the last one
        sent, and the rate limit allows; never queues anything."""
        min_dt = 1.0 / self.max_hz
        while True:
            await c.wake.wait()
            c.wake.clear()
            lt = self.latest
            if c.credit <= 0 or lt is None or lt.index == c.last_index:
                continue
            wait = c.last_send_mono + min_dt - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
                lt = self.latest or lt
                if c.credit <= 0:
                    continue
            c.credit -= 1
            c.last_index = lt.index
            c.last_send_mono = time.monotonic()
            c.sent += 1
            await send(splice(lt.data, lt.wall_t, time.time()).decode())
