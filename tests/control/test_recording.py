"""MCAP recorder: round trip, truncation tolerance, a SIGKILLed writer, CSV export."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from control.recording import McapRecorder, export_csv, flatten, read_messages

ROOT = Path(__file__).resolve().parents[2]


def test_round_trip_and_csv(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    with McapRecorder(path) as rec:
        for k in range(50):
            rec.write("/telemetry", {"seq": k, "t": k * 0.01, "tip": {"p": [k, 2.0, 3.0]}, "trial": None},
                      log_time_ns=1_000_000_000 + k)
        rec.write("/events", {"kind": "claim", "message": "operator"})
        rec.write("/telemetry", b'{"seq":50,"t":0.5}')
    msgs = list(read_messages(path))
    tele = [m for c, _, m in msgs if c == "/telemetry"]
    assert [m["seq"] for m in tele] == list(range(51))
    assert tele[3]["tip"]["p"] == [3, 2.0, 3.0]
    out = export_csv(path, tmp_path / "csv")
    assert set(out) == {"/telemetry", "/events"}
    rows = list(csv.DictReader(out["/telemetry"].read_text().splitlines()))
    assert len(rows) == 51 and rows[7]["tip.p.0"] == "7" and rows[7]["seq"] == "7"
    assert rows[50]["tip.p.0"] == ""


def test_rejects_non_finite(tmp_path: Path) -> None:
    with McapRecorder(tmp_path / "r.mcap") as rec, pytest.raises(ValueError):
        rec.write("/events", {"x": float("nan")})


def test_flatten() -> None:
    assert flatten({"a": {"b": [1, {"c": None}]}, "d": 2.5}) == {"a.b.0": 1, "a.b.1.c": "", "d": 2.5}


def test_truncated_file_reads_every_complete_chunk(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    rec = McapRecorder(path, flush_interval_s=0.5)
    for k in range(200):
        rec.write("/telemetry", {"seq": k})
        if k % 20 == 19:
            rec.flush()        # one chunk per 20 messages
    rec.close()
    data = path.read_bytes()
    counts = []
    for cut in range(8, len(data), max(1, len(data) // 97)):
        p = tmp_path / "cut.mcap"
        p.write_bytes(data[:cut])
        seqs = [m["seq"] for _, _, m in read_messages(p)]
        assert seqs == list(range(len(seqs)))      # a prefix, in order, nothing garbled
        assert len(seqs) % 20 == 0                 # whole chunks only
        counts.append(len(seqs))
    assert counts == sorted(counts) and counts[-1] >= 180


WRITER = """
import sys, time
from control.recording import McapRecorder
rec = McapRecorder(sys.argv[1], flush_interval_s=0.5)
k = 0
t0 = time.monotonic()
while True:
    rec.write("/telemetry", {"seq": k, "wall": time.time()})
    k += 1
    if k == 1:
        print("started", flush=True)
    time.sleep(0.01 - (time.monotonic() - t0) % 0.01)
"""


def test_sigkilled_writer_leaves_the_last_second(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=ROOT, stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"started"
    time.sleep(2.3)
    t_kill = time.time()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    msgs = [m for _, _, m in read_messages(path)]
    assert len(msgs) > 100
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))
    assert t_kill - msgs[-1]["wall"] <= 1.0


def test_foxglove_channels_beside_the_json_ones(tmp_path: Path, config) -> None:
    """With a scene, a recording carries foxglove.* schemas (decodable protobuf) at ≤ 20 Hz beside
    every JSON frame; the JSON reader and the CSV export ignore the binary channels."""
    from mcap.reader import make_reader

    from control.foxglove_messages import SceneStatic
    from control.runtime import build_runtime

    rt = build_runtime(config, seed=2, realtime=False, preset="water")
    path = tmp_path / "fg.mcap"
    with McapRecorder(path, foxglove=SceneStatic.from_config(config)) as rec:
        for k in range(50):                      # 0.5 s of periods, 10 ms apart in log time
            f = rt.step()
            rec.write("/telemetry", f if isinstance(f, dict) else json.loads(_encode(f)), log_time_ns=k * 10_000_000)
    rt.close()
    with path.open("rb") as fh:
        msgs = list(make_reader(fh).iter_messages())
    by_topic: dict[str, list] = {}
    for schema, channel, message in msgs:
        by_topic.setdefault(channel.topic, []).append((schema, channel, message))
    assert len(by_topic["/telemetry"]) == 50
    assert 9 <= len(by_topic["/tf"]) <= 11                     # 20 Hz of 100 Hz frames
    schema, channel, message = by_topic["/tf"][0]
    assert schema.name == "foxglove.FrameTransforms" and schema.encoding == "protobuf"
    assert channel.message_encoding == "protobuf"
    assert by_topic["/scene/static"][0][0].name == "foxglove.SceneUpdate"
    assert json.loads(by_topic["/angles"][0][2].data).keys() >= {"alpha_deg", "alpha_ref_deg"}
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    tf = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(message.data)
    assert {t.child_frame_id for t in tf.transforms} >= {"holder", "tip"}
    assert {t for t, _, _ in read_messages(path)} == {"/telemetry", "/angles", "/currents", "/field_torque",
                                                       "/allocation", "/timing"}
    assert "telemetry" in {p.stem for p in export_csv(path, tmp_path / "csv").values()}


def _encode(frame) -> bytes:
    from control.telemetry import encode_frame

    return encode_frame(frame)


def test_telemetry_schema_is_the_frame_definition(tmp_path: Path) -> None:
    """The /telemetry channel publishes the JSON Schema derived from control.telemetry, and
    frames recorded as the loop encodes them read back with the wire keys."""
    import io
    import json

    from mcap.records import Channel, Schema
    from mcap.stream_reader import StreamReader

    from control.telemetry import frame_json_schema

    path = tmp_path / "s.mcap"
    with McapRecorder(path) as rec:
        rec.write("/telemetry", b'{"seq":1,"t":0.01}')
    schemas, topics = {}, {}
    for r in StreamReader(io.BytesIO(path.read_bytes()), skip_magic=False).records:
        if isinstance(r, Schema):
            schemas[r.id] = r
        elif isinstance(r, Channel):
            topics[r.topic] = r.schema_id
    s = schemas[topics["/telemetry"]]
    assert s.encoding == "jsonschema" and s.name == "emns.TelemetryFrame"
    assert json.loads(s.data) == frame_json_schema()
