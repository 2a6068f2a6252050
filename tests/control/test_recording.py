"""MCAP recorder: round trip, truncation tolerance, a SIGKILLed writer, CSV export."""

from __future__ import annotations

import csv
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
