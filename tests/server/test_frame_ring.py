"""Shared-memory frame ring: torn reads are never returned, the writer never waits, the reader
gets the newest frame, and frames overwritten before a read are reported missing, not stale."""

from __future__ import annotations

import json
import multiprocessing as mp
import time

from server.frame_ring import FrameRing


def _writer(name: str, n: int) -> None:
    ring = FrameRing.attach(name)
    for k in range(n):
        # variable-length frames so a torn read would corrupt the JSON or the payload check
        ring.write(json.dumps({"seq": k, "pad": "x" * (k % 4000), "check": k * 7}).encode())
    ring.close()


def test_concurrent_reader_never_sees_torn_frames() -> None:
    ring = FrameRing.create(n_slots=8, slot_bytes=8192)
    try:
        ctx = mp.get_context("spawn")
        n = 20000
        p = ctx.Process(target=_writer, args=(ring.name, n))
        p.start()
        seen = 0
        last = -1
        t_end = time.monotonic() + 60
        while p.is_alive() and time.monotonic() < t_end:
            for idx, _, data in ring.read_since(last):
                f = json.loads(data)
                assert f["seq"] == idx and f["check"] == idx * 7 and len(f["pad"]) == idx % 4000
                assert idx > last
                last = idx
                seen += 1
        p.join(10)
        assert p.exitcode == 0
        assert ring.count() == n
        idx, _, data = ring.latest()
        assert idx == n - 1 and json.loads(data)["seq"] == n - 1
        assert seen > 0
        # only the last n_slots frames are still readable; older ones are gone (None), never stale
        assert ring.read(n - 8) is not None and ring.read(n - 9) is None
        assert [i for i, _, _ in ring.read_since(-1)] == list(range(n - 7, n))
    finally:
        ring.close()


def test_writer_does_not_block_without_readers_and_oversize_is_flagged() -> None:
    ring = FrameRing.create(n_slots=4, slot_bytes=1024)
    try:
        for k in range(10000):
            ring.write(b'{"seq":%d}' % k)
        assert ring.count() == 10000                 # nobody reads; nothing accumulates, nothing waits
        ring.write(b"{" + b'"x":"' + b"y" * 5000 + b'"}')
        assert "exceeds" in json.loads(ring.latest()[2])["error"]
    finally:
        ring.close()
