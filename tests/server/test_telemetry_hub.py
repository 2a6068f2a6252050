"""TelemetryHub across a loop restart: the dead loop's last frame is never served as the state."""
from __future__ import annotations

import asyncio
import json
import time

from server.frame_ring import FrameRing
from server.telemetry_hub import TelemetryHub


def _wait(pred, timeout_s: float = 10.0) -> None:
    t_end = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < t_end, "condition not met"
        time.sleep(0.005)


def test_latest_frame_is_of_the_current_ring_only() -> None:
    """The reader has the old loop's frame (mode manual); the loop is replaced by a new ring that has
    not published yet: ``latest_frame`` is None (the old hub kept serving the dead loop's frame, which a
    client waiting for the new loop's state then took for it); the new loop's first frame is served."""
    old, new = FrameRing.create(n_slots=4, slot_bytes=1024), FrameRing.create(n_slots=4, slot_bytes=1024)
    current = [old]
    hub = TelemetryHub(lambda: current[0], poll_s=0.001)
    aloop = asyncio.new_event_loop()
    try:
        hub.start(aloop)
        old.write(json.dumps({"mode": "manual", "owner": "operator"}).encode())
        _wait(lambda: hub.latest_frame() is not None)
        assert hub.latest_frame() == {"mode": "manual", "owner": "operator"}
        current[0] = new                          # the restart swaps the ring: nothing published yet
        assert hub.latest_frame() is None and hub.latest is None
        hub.reset_ring()
        new.write(json.dumps({"mode": "idle", "owner": None}).encode())
        _wait(lambda: hub.latest_frame() is not None)
        assert hub.latest_frame() == {"mode": "idle", "owner": None}
    finally:
        hub.stop()
        aloop.close()
        old.close()
        new.close()
