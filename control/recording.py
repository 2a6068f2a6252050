"""MCAP recordings of live sessions and trials (JSON channels with JSON schemas, Foxglove-readable).

Channels: ``/telemetry`` (one telemetry frame per control period, docs/architecture.md §7.4; its
JSON Schema is derived from ``control.telemetry.TelemetryFrame``), ``/commands``
(every command offered to the loop and its ack), ``/events`` (claims, faults, loop restarts,
trial state changes), ``/camera`` (optional, downsampled).  With ``foxglove=`` the recorder also
writes Foxglove's well-known channels (``/tf``, ``/scene``, plots, ``/log``; see
:mod:`control.foxglove_messages`) from the telemetry frames, so Foxglove's 3D and plot panels show
a recording as they show the live server: built here from ``/telemetry`` (batch trials), or, with
``foxglove_shared``, taken already built from ``write_foxglove_frame`` (the live server builds each
frame's messages once for its Foxglove server and its recordings, ``server/foxglove_bridge.py``).
Chunks are finished and the file flushed at least every ``flush_interval_s`` (≤ 1 s), so a killed
process leaves a file readable up to its last flush; :func:`read_messages` reads such a truncated
file (no footer/summary) to its last complete chunk.  No web imports here: the batch trial runner records too.
"""

from __future__ import annotations

import csv
import io
import json
import math
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from control.foxglove_messages import (
    EncodedFrame,
    FrameDiff,
    SceneStatic,
    encode_frame_messages,
    encoded,
    log_line,
    static_scene,
)
from control.telemetry import frame_json_schema

_OBJECT = {"type": "object"}
SCHEMAS: dict[str, dict[str, Any]] = {
    "/telemetry": frame_json_schema(),
    "/commands": {
        "title": "emns.Command",
        "description": "A command offered to the loop (control.messages) with its source and ack.",
        "type": "object",
        "properties": {"source": {"type": "string"}, "command": _OBJECT, "ack": _OBJECT},
    },
    "/events": {
        "title": "emns.Event",
        "description": "Claims, faults, loop starts/deaths, trial state changes.",
        "type": "object",
        "properties": {"kind": {"type": "string"}, "message": {"type": "string"}, "data": _OBJECT},
    },
    "/camera": {
        "title": "emns.CameraFrame",
        "description": "Downsampled camera images (base64 PNG) or detections.",
        "type": "object",
    },
}


def _json_bytes(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class McapRecorder:
    """Thread-safe MCAP writer with periodic flushing (a finished chunk at least every
    ``flush_interval_s``).  ``write(channel, obj_or_json_bytes, log_time_ns)``; ``schemas`` replaces
    or adds channel schemas (the server's typed ``/events``)."""

    def __init__(self, path: Path | str, flush_interval_s: float = 0.5, channels: tuple[str, ...] | None = None,
                 metadata: dict[str, str] | None = None, foxglove: SceneStatic | None = None,
                 foxglove_hz: float = 20.0, schemas: dict[str, dict[str, Any]] | None = None,
                 foxglove_shared: bool = False) -> None:
        if not 0.0 < flush_interval_s <= 1.0:
            raise ValueError(f"flush_interval_s must be in (0, 1] s, got {flush_interval_s}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._file, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="emns-console")
        if metadata:
            self._writer.add_metadata("emns", {str(k): str(v) for k, v in metadata.items()})
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._schemas = {**SCHEMAS, **(schemas or {})}
        for name in channels or tuple(self._schemas):
            self._register(name)
        self._flush_interval_s = flush_interval_s
        self._dirty = False
        self._last_flush = time.monotonic()
        self._closed = False
        self.messages_written = 0
        # Foxglove well-known channels beside the JSON ones (control.foxglove_messages), from the
        # /telemetry frames at ≤ foxglove_hz (the JSON channel keeps every period), or as built by
        # the caller (foxglove_shared: write_foxglove_frame, at the caller's rate).
        self._scene = foxglove
        self._fg_shared = foxglove_shared
        self._fg_period_ns = int(1e9 / foxglove_hz)
        self._fg_next_ns = 0
        self._fg_diff = FrameDiff()
        self._fg_schemas: dict[str, int] = {}
        if foxglove is not None:
            self._write_encoded("/scene/static", encoded("/scene/static", static_scene(foxglove, time.time())),
                                time.time_ns())
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._flusher.start()

    def _register(self, name: str) -> int:
        schema = self._schemas.get(name, {"type": "object"})
        sid = self._writer.register_schema(name=schema.get("title", name), encoding="jsonschema",
                                           data=_json_bytes(schema))
        cid = self._writer.register_channel(topic=name, message_encoding="json", schema_id=sid)
        self._channels[name] = cid
        self._seq[name] = 0
        return cid

    def write(self, channel: str, obj: Any, log_time_ns: int | None = None) -> None:
        """Record one message (a JSON-able object, or already-encoded JSON bytes)."""
        data = obj if isinstance(obj, bytes | bytearray) else _json_bytes(obj)
        t_ns = time.time_ns() if log_time_ns is None else int(log_time_ns)
        with self._lock:
            if self._closed:
                return
            cid = self._channels.get(channel)
            if cid is None:
                cid = self._register(channel)
            self._seq[channel] += 1
            self._writer.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=bytes(data),
                                     sequence=self._seq[channel] & 0xFFFFFFFF)
            self._dirty = True
            self.messages_written += 1
            if time.monotonic() - self._last_flush >= self._flush_interval_s:
                self._flush_locked()
        if self._scene is not None and not self._fg_shared and channel == "/telemetry" and t_ns >= self._fg_next_ns:
            self._fg_next_ns = t_ns + self._fg_period_ns
            frame = obj if isinstance(obj, dict) else json.loads(data)
            self.write_foxglove_frame(encode_frame_messages(frame, self._scene, t_ns, self._fg_diff))

    def write_foxglove_frame(self, enc: EncodedFrame) -> None:
        """One frame's Foxglove messages, already built and serialised (recorders with ``foxglove=``)."""
        if self._scene is not None:
            for topic, items in enc.topics.items():
                self._write_encoded(topic, items, enc.t_ns)

    def write_log(self, t_unix_s: float, message: str, name: str, error: bool = False) -> None:
        """One line on the Foxglove ``/log`` channel (recorders with ``foxglove=`` only)."""
        if self._scene is not None:
            line = log_line(t_unix_s, message, name, error)
            self._write_encoded("/log", encoded("/log", [line]), int(t_unix_s * 1e9))

    def _write_encoded(self, topic: str, items: list[tuple[Any, str, bytes]], t_ns: int) -> None:
        """One topic's serialised Foxglove message(s) (``encoded``), with its schema (protobuf or
        JSON Schema) registered once."""
        for schema, encoding, data in items:
            with self._lock:
                if self._closed:
                    return
                cid = self._channels.get(topic)
                if cid is None:
                    sid = self._fg_schemas.get(schema.name)
                    if sid is None:
                        sid = self._fg_schemas[schema.name] = self._writer.register_schema(
                            name=schema.name, encoding=schema.encoding, data=schema.data)
                    cid = self._channels[topic] = self._writer.register_channel(
                        topic=topic, message_encoding=encoding, schema_id=sid)
                    self._seq[topic] = 0
                self._seq[topic] += 1
                self._writer.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data,
                                         sequence=self._seq[topic] & 0xFFFFFFFF)
                self._dirty = True

    def _flush_locked(self) -> None:
        if self._dirty:
            self._writer.flush()
            self._dirty = False
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self._flush_interval_s / 2):
            with self._lock:
                if self._closed:
                    return
                if time.monotonic() - self._last_flush >= self._flush_interval_s / 2:
                    self._flush_locked()

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_messages(path: Path | str, channels: set[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """(channel, log_time_ns, decoded JSON) of every JSON message in file order (the protobuf
    Foxglove channels are skipped: read them with an MCAP reader and their schemas).

    Tolerates a truncated file (killed writer): reading stops silently at the first incomplete
    record, so everything up to the last complete chunk is returned.
    """
    data = Path(path).read_bytes()
    reader = StreamReader(io.BytesIO(data), skip_magic=False)
    topics: dict[int, str] = {}
    try:
        for rec in reader.records:
            if isinstance(rec, Channel):
                if rec.message_encoding == "json":
                    topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                if rec.channel_id not in topics:
                    continue
                topic = topics[rec.channel_id]
                if channels is None or topic in channels:
                    yield topic, rec.log_time, json.loads(rec.data)
            elif isinstance(rec, Schema):
                continue
    except json.JSONDecodeError:
        raise
    except (McapError, EOFError, ValueError, struct.error):  # truncated tail: stop at the last whole record
        return


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Nested mappings/lists → flat ``{"a.b.0": value}`` columns (None/NaN kept as empty)."""
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(obj, list | tuple):
        if not obj:
            out[prefix] = ""
        for i, v in enumerate(obj):
            out.update(flatten(v, f"{prefix}.{i}" if prefix else str(i)))
    else:
        if isinstance(obj, float) and not math.isfinite(obj):
            obj = ""
        out[prefix or "value"] = "" if obj is None else obj
    return out


def export_csv(path: Path | str, out_dir: Path | str) -> dict[str, Path]:
    """One CSV per channel (``telemetry.csv``, ``commands.csv``, …) with flattened columns and a
    leading ``log_time_s`` column.  Returns channel → CSV path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[dict[str, Any]]] = {}
    for topic, t_ns, msg in read_messages(path):
        row = {"log_time_s": t_ns * 1e-9}
        row.update(flatten(msg))
        rows.setdefault(topic, []).append(row)
    written: dict[str, Path] = {}
    for topic, rs in rows.items():
        columns: dict[str, None] = {}
        for r in rs:
            for k in r:
                columns.setdefault(k, None)
        target = out_dir / f"{topic.strip('/').replace('/', '_') or 'root'}.csv"
        with open(target, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(columns), restval="")
            w.writeheader()
            w.writerows(rs)
        written[topic] = target
    return written
