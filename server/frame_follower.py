"""A thread that follows the newest telemetry frame at a capped rate (viser view, Foxglove bridge).

It only reads ``latest()`` (the hub's newest frame, or None) and calls ``on_frame(frame)`` when
the frame's ``seq`` changed, at most ``max_hz`` times a second, in its own daemon thread of the
server process: it never blocks the loop or the server, and a slow consumer sees fewer, fresh
frames (newest wins, docs/architecture.md §5).  ``on_idle()`` runs on every tick, also without
a new frame (e.g. to re-send a static scene).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

log = logging.getLogger("emns.follower")


class FrameFollower:
    """Calls ``on_frame`` with each new newest frame, at most ``max_hz`` per second."""

    def __init__(self, name: str, latest: Callable[[], dict[str, Any] | None],
                 on_frame: Callable[[dict[str, Any]], None], max_hz: float,
                 on_idle: Callable[[], None] | None = None) -> None:
        if not 0.0 < max_hz <= 1000.0:
            raise ValueError("max_hz must be in (0, 1000]")
        self.name = name
        self.latest = latest
        self.on_frame = on_frame
        self.on_idle = on_idle
        self.max_hz = max_hz
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        dt = 1.0 / self.max_hz
        last_seq = None
        while not self._stop.wait(dt):
            try:
                if self.on_idle is not None:
                    self.on_idle()
                f = self.latest()
                if f is None or f.get("seq") == last_seq:
                    continue
                last_seq = f.get("seq")
                self.on_frame(f)
            except Exception:
                log.exception("%s: update failed", self.name)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)


__all__ = ["FrameFollower"]
