"""The Foxglove WebSocket server of ``emns serve`` (``--foxglove-port``, view only).

It runs in the server process, never in the loop process: a thread reads the newest telemetry
frame (the same ``latest()`` the viser view uses) at most ``max_hz`` times a second and publishes
it on the topics of :mod:`control.foxglove_messages` with Foxglove's well-known schemas, so
Foxglove's 3D, plot and log panels show the live console.  The static scene (cover, coils,
vessel) is re-sent once a second for clients that subscribe late.  No client-publish capability
is offered: nothing on this port commands anything (the operator's channel is ``/ws/operator``).

foxglove-sdk negotiates the subprotocol ``foxglove.sdk.v1`` (the Foxglove WebSocket protocol;
Foxglove's npm client ``@foxglove/ws-protocol`` ≥ 0.8 speaks it when it offers that name).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel

from control.config import Config
from control.foxglove_messages import JSON_TOPICS, FrameDiff, SceneStatic, frame_messages, json_schema, static_scene
from server.frame_follower import FrameFollower


class FoxgloveBridge:
    """A view-only Foxglove server fed by ``latest()`` (the newest wire telemetry frame or None)."""

    def __init__(self, cfg: Config, latest: Callable[[], dict[str, Any] | None], host: str = "127.0.0.1",
                 port: int = 8765, max_hz: float = 30.0) -> None:
        self.static = SceneStatic.from_config(cfg)
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(name="emns-console", host=host, port=port, context=self.ctx)
        self.port = self.server.port
        self.url = f"ws://{host}:{self.port}"
        self._channels: dict[str, Any] = {
            "/tf": FrameTransformsChannel("/tf", context=self.ctx),
            "/scene": SceneUpdateChannel("/scene", context=self.ctx),
            "/scene/static": SceneUpdateChannel("/scene/static", context=self.ctx),
            "/log": LogChannel("/log", context=self.ctx),
        }
        for topic in JSON_TOPICS:
            self._channels[topic] = foxglove.Channel(topic, schema=json_schema(topic), message_encoding="json",
                                                     context=self.ctx)
        self._diff = FrameDiff()
        self._next_static = 0.0
        self._follower = FrameFollower("foxglove-bridge", latest, self.publish, max_hz, on_idle=self._static)
        self.published = 0

    def publish(self, frame: dict[str, Any]) -> None:
        """Publish one frame on every topic (called from the bridge thread)."""
        now = time.time()
        for topic, msg in frame_messages(frame, self.static, now, self._diff).items():
            ch = self._channels[topic]
            if isinstance(msg, list):
                for m in msg:
                    ch.log(m)
            else:
                ch.log(msg)
        self.published += 1

    def _static(self) -> None:
        now = time.monotonic()
        if now >= self._next_static:
            self._next_static = now + 1.0
            self._channels["/scene/static"].log(static_scene(self.static, time.time()))

    def start(self) -> None:
        self._follower.start()

    def stop(self) -> None:
        self._follower.stop()
        self.server.stop()


__all__ = ["FoxgloveBridge"]
