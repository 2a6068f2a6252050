"""The Foxglove WebSocket server of ``emns serve`` (``--foxglove-port``, view only), and the feed
that builds each telemetry frame's Foxglove messages once for it and for the recordings.

Both run in the server process, never in the loop process.  :class:`FoxgloveFeed` is offered
every frame the hub reads (``ServerState.on_frame_bytes``, hub thread); at most ``max_hz`` times
a second, and only while someone consumes them, it builds and serialises the frame's messages on
the topics of :mod:`control.foxglove_messages` (Foxglove's well-known schemas) once and hands the
same bytes to every consumer: the Foxglove server (:class:`FoxgloveBridge`) and the live-session
and realtime-trial recordings (``McapRecorder.write_foxglove_frame``).  Before, the server and
each recorder decoded the frame and built the same messages again.

:class:`FoxgloveBridge` publishes those bytes so Foxglove's 3D, plot and log panels show the live
console; the static scene (cover, coils, vessel) is re-sent once a second by its own thread for
clients that subscribe late.  No client-publish capability is offered: nothing on this port
commands anything (the operator's channel is ``/ws/operator``).

foxglove-sdk negotiates the subprotocol ``foxglove.sdk.v1`` (the Foxglove WebSocket protocol;
Foxglove's npm client ``@foxglove/ws-protocol`` ≥ 0.8 speaks it when it offers that name).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import foxglove
from foxglove.messages import FrameTransforms, Log, SceneUpdate

from control.foxglove_messages import (
    JSON_TOPICS,
    EncodedFrame,
    FrameDiff,
    SceneStatic,
    encode_frame_messages,
    json_schema,
    static_scene,
)

log = logging.getLogger("emns.foxglove")

PROTOBUF_TOPICS = {"/tf": FrameTransforms, "/scene": SceneUpdate, "/scene/static": SceneUpdate, "/log": Log}
"""The protobuf topics and their Foxglove message types (the others are ``JSON_TOPICS``)."""
EARLY_NS = 1_000_000
"""A frame up to 1 ms before its turn takes it (the loop's publish times jitter): at 20 Hz of a
100 Hz loop, every fifth frame."""


class FoxgloveFeed:
    """Builds the Foxglove messages of at most ``max_hz`` frames a second, once each, for the
    consumers ``sinks()`` names now (nothing is built when it names none)."""

    def __init__(self, static: SceneStatic, max_hz: float,
                 sinks: Callable[[], list[Callable[[EncodedFrame], None]]]) -> None:
        if not 0.0 < max_hz <= 1000.0:
            raise ValueError("max_hz must be in (0, 1000]")
        self.static = static
        self.max_hz = max_hz
        self._period_ns = int(1e9 / max_hz)
        self._next_ns = 0
        self._sinks = sinks
        self._diff = FrameDiff()
        self.built = 0

    def offer(self, wall_t: float, data: bytes) -> None:
        """A frame the loop published at Unix time ``wall_t`` (its wire JSON): built and handed to
        every consumer when one is due (hub thread)."""
        t_ns = int(wall_t * 1e9)
        if t_ns < self._next_ns:
            return
        sinks = self._sinks()
        if not sinks:
            return
        self._next_ns = t_ns + self._period_ns - EARLY_NS
        try:
            enc = encode_frame_messages(json.loads(data), self.static, t_ns, self._diff)
        except ValueError:
            log.exception("undecodable telemetry frame")
            return
        self.built += 1
        for sink in sinks:
            try:
                sink(enc)
            except Exception:
                log.exception("Foxglove consumer failed")


class FoxgloveBridge:
    """A view-only Foxglove server publishing the frames a :class:`FoxgloveFeed` built."""

    def __init__(self, static: SceneStatic, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.static = static
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(name="emns-console", host=host, port=port, context=self.ctx)
        self.port = self.server.port
        self.url = f"ws://{host}:{self.port}"
        self._channels: dict[str, Any] = {
            topic: foxglove.Channel(topic, schema=msg_type.get_schema(), message_encoding="protobuf", context=self.ctx)
            for topic, msg_type in PROTOBUF_TOPICS.items()}
        for topic in JSON_TOPICS:
            self._channels[topic] = foxglove.Channel(topic, schema=json_schema(topic), message_encoding="json",
                                                     context=self.ctx)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = 0

    def publish(self, enc: EncodedFrame) -> None:
        """Publish one built frame on every topic (the feed's thread)."""
        for topic, items in enc.topics.items():
            ch = self._channels[topic]
            for _schema, _encoding, data in items:
                ch.log(data, log_time=enc.t_ns)
        self.published += 1

    def _static_loop(self) -> None:
        while True:
            try:
                self._channels["/scene/static"].log(static_scene(self.static, time.time()).encode())
            except Exception:
                log.exception("Foxglove static scene")
            if self._stop.wait(1.0):
                return

    def start(self) -> None:
        self._thread = threading.Thread(target=self._static_loop, name="foxglove-static", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.server.stop()


__all__ = ["PROTOBUF_TOPICS", "FoxgloveBridge", "FoxgloveFeed"]
