"""The shared-memory ring the loop process publishes its telemetry frames into (docs/architecture.md §5).

One writer (the loop), any number of readers (the server's telemetry hub): fixed-size slots,
each guarded by a seqlock; the writer never waits and overwrites the oldest slot.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import time
from multiprocessing import shared_memory

_MAGIC = 0x454D4E53  # "EMNS"
_HDR = struct.Struct("<IIIIQdd")         # magic, n_slots, slot_bytes, pid, write_count, hb_wall, hb_mono
_SLOT = struct.Struct("<QIId")           # version, length, reserved, wall time of the write


class FrameRing:
    """Shared-memory ring of the newest telemetry frames (one writer, any number of readers).

    Each slot: ``version u64 | length u32 | reserved u32 | wall_t f64 | JSON bytes``; the
    writer makes ``version`` odd, writes, then even; a reader copies and accepts the copy only
    if ``version`` was even and unchanged.  ``write_count`` in the header counts frames
    written; frame ``k`` lives in slot ``k % n_slots`` until overwritten ``n_slots`` frames later.
    """

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self._shm = shm
        self._owner = owner
        self.buf = shm.buf
        magic, self.n_slots, self.slot_bytes, _, _, _, _ = _HDR.unpack_from(self.buf, 0)
        if magic != _MAGIC:
            raise ValueError("shared memory segment is not an emns frame ring")
        self._count = _HDR.unpack_from(self.buf, 0)[4]

    @property
    def name(self) -> str:
        return self._shm.name

    @classmethod
    def create(cls, n_slots: int = 32, slot_bytes: int = 65536) -> FrameRing:
        if n_slots < 2 or slot_bytes <= _SLOT.size:
            raise ValueError("a frame ring needs ≥ 2 slots larger than the slot header")
        shm = shared_memory.SharedMemory(create=True, size=_HDR.size + n_slots * slot_bytes)
        _HDR.pack_into(shm.buf, 0, _MAGIC, n_slots, slot_bytes, 0, 0, 0.0, 0.0)
        for k in range(n_slots):
            _SLOT.pack_into(shm.buf, _HDR.size + k * slot_bytes, 0, 0, 0, 0.0)
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> FrameRing:
        # track=False: the server owns (and unlinks) the segment, not the loop process.
        try:
            shm = shared_memory.SharedMemory(name=name, track=False)
        except TypeError:  # Python < 3.13
            shm = shared_memory.SharedMemory(name=name)
        return cls(shm, owner=False)

    def _off(self, k: int) -> int:
        return _HDR.size + (k % self.n_slots) * self.slot_bytes

    def write(self, data: bytes, wall_t: float | None = None) -> int:
        """Publish one frame (never blocks); returns its index.  Oversized frames are replaced
        by a small JSON error frame rather than truncated."""
        if len(data) > self.slot_bytes - _SLOT.size:
            data = json.dumps({"error": f"telemetry frame of {len(data)} B exceeds the ring slot"}).encode()
        k = self._count
        off = self._off(k)
        ver = _SLOT.unpack_from(self.buf, off)[0]
        wall = time.time() if wall_t is None else wall_t
        _SLOT.pack_into(self.buf, off, ver + 1, 0, 0, wall)           # odd: being written
        self.buf[off + _SLOT.size: off + _SLOT.size + len(data)] = data
        _SLOT.pack_into(self.buf, off, ver + 2, len(data), 0, wall)   # even: consistent
        self._count = k + 1
        struct.pack_into("<Qdd", self.buf, 16, self._count, wall, time.monotonic())
        return k

    def heartbeat(self) -> None:
        struct.pack_into("<dd", self.buf, 24, time.time(), time.monotonic())

    def set_pid(self, pid: int) -> None:
        struct.pack_into("<I", self.buf, 12, pid)

    def count(self) -> int:
        return struct.unpack_from("<Q", self.buf, 16)[0]

    def heartbeat_age_s(self) -> float:
        """Seconds since the writer last published (monotonic clocks are shared on one host)."""
        hb = struct.unpack_from("<d", self.buf, 32)[0]
        return math.inf if hb == 0.0 else time.monotonic() - hb

    def read(self, k: int) -> tuple[float, bytes] | None:
        """Frame ``k`` (wall time, bytes) if it is still in the ring and consistent, else None."""
        off = self._off(k)
        for _ in range(4):
            v1, n, _, wall = _SLOT.unpack_from(self.buf, off)
            if v1 & 1:
                time.sleep(0)
                continue
            data = bytes(self.buf[off + _SLOT.size: off + _SLOT.size + n])
            v2 = _SLOT.unpack_from(self.buf, off)[0]
            if v1 == v2:
                # version 2(j+1) means the slot holds its j-th frame: frame index j·n_slots + slot.
                if v1 // 2 - 1 != k // self.n_slots:
                    return None
                return wall, data
        return None

    def latest(self) -> tuple[int, float, bytes] | None:
        c = self.count()
        for k in range(c - 1, max(c - 3, -1), -1):
            got = self.read(k)
            if got is not None:
                return k, got[0], got[1]
        return None

    def read_since(self, last: int) -> list[tuple[int, float, bytes]]:
        """Every frame with index > ``last`` still in the ring, oldest first."""
        c = self.count()
        out = []
        for k in range(max(last + 1, c - self.n_slots + 1), c):
            got = self.read(k)
            if got is not None:
                out.append((k, got[0], got[1]))
        return out

    def close(self) -> None:
        self.buf = None  # type: ignore[assignment]
        self._shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()
