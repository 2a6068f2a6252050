"""The harness's operator (``tests.harness.Driver``) against a stand-in /ws/operator whose acks
are slow, as a loaded machine makes them: the deadman heartbeat keeps its cadence.

Why: the live attitude step once failed because the driver waited for each ack before sending
the next command; acks taking 250-660 ms on a loaded 2-core machine let the loop's 250 ms
deadman lapse (docs/architecture.md §5).  The stand-in answers every command, in order, only
``ACK_DELAY_S`` after it arrived; with the old driver the commands arrived every ~0.4 s.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from types import SimpleNamespace

from websockets.sync.server import serve

from tests.harness import Driver

ACK_DELAY_S = 0.4        # each ack this long after its command arrived (> the 250 ms deadman)
RUN_S = 1.5


def _slow_operator(arrivals: list[tuple[float, int]], acked: list[float]):
    """A /ws/operator stand-in: hello, then an ack per command ACK_DELAY_S after it arrived."""

    def handler(ws) -> None:
        ws.send(json.dumps({"type": "hello", "name": "driver-test", "claim_timeout_s": 10.0}))
        due: list[tuple[float, dict]] = []
        lock = threading.Lock()
        done = threading.Event()

        def answer() -> None:
            while not done.is_set() or due:
                with lock:
                    ready = [d for d in due if d[0] <= time.monotonic()]
                    del due[:len(ready)]
                for _, msg in ready:
                    acked.append(time.monotonic())
                    ws.send(json.dumps({"type": "ack", "seq": msg["seq"], "ok": True, "error": None}))
                time.sleep(0.005)

        t = threading.Thread(target=answer, daemon=True)
        t.start()
        try:
            for raw in ws:
                msg = json.loads(raw)
                now = time.monotonic()
                arrivals.append((now, msg["seq"]))
                with lock:
                    due.append((now + ACK_DELAY_S, msg))
        finally:
            done.set()
            t.join(5)

    return handler


def test_driver_heartbeat_keeps_its_cadence_when_acks_are_slow() -> None:
    arrivals: list[tuple[float, int]] = []
    acked: list[float] = []
    with serve(_slow_operator(arrivals, acked), "127.0.0.1", 0) as srv:
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        port = srv.socket.getsockname()[1]
        drv = Driver(SimpleNamespace(ws=f"ws://127.0.0.1:{port}"), "token").start()
        try:
            t_end = time.monotonic() + RUN_S
            while time.monotonic() < t_end:
                time.sleep(0.05)
        finally:
            drv.close()
        srv.shutdown()
    times = [t for t, _ in arrivals]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    seqs = [s for _, s in arrivals]
    print(f"{len(arrivals)} commands in {RUN_S} s with acks {ACK_DELAY_S * 1e3:.0f} ms late; largest gap "
          f"{max(gaps) * 1e3:.0f} ms; {len(drv.acks)} acks, rtt max "
          f"{max(a['_rtt_ms'] for a in drv.acks):.0f} ms")
    assert not drv.errors, drv.errors
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # a driver that waits for each ack sends one command before the first ack and ~RUN_S / ACK_DELAY_S
    # in all; this one keeps sending (40 Hz; counts, not timings, are asserted: a loaded machine
    # may stretch the cadence)
    assert sum(1 for t in times if t < acked[0]) >= 2, "the heartbeat waited for the first ack"
    assert len(arrivals) > 2 * (RUN_S / ACK_DELAY_S + 1), "the heartbeat waited for the acks"
    # stop() waited for every command in flight: each one acked, in order, none left over
    assert [a["seq"] for a in drv.acks] == seqs
    assert all(a["_rtt_ms"] >= ACK_DELAY_S * 1e3 for a in drv.acks)
