"""A SIGKILLed server: its live recording reads up to its last second, and the restarted server's
registry keeps finished trials and marks the interrupted one failed."""

from __future__ import annotations

import time
from pathlib import Path

from control.recording import read_messages
from tests.harness import Server

SPEC = {"name": "crash_probe", "tip_distance_m": 0.437, "pose_source": "twin_pose",
        "reference": {"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 0.75}, "realtime": False}


def test_sigkill_recording_and_registry_restart(tmp_path: Path) -> None:
    a = Server(tmp_path)
    done_id = a.http.post("/api/trials", json={**SPEC, "duration_s": 1.0}).json()["id"]
    t_end = time.monotonic() + 90
    while a.http.get(f"/api/trials/{done_id}").json()["status"] != "done" and time.monotonic() < t_end:
        time.sleep(0.3)
    long_id = a.http.post("/api/trials", json={**SPEC, "duration_s": 600.0}).json()["id"]
    while a.http.get(f"/api/trials/{long_id}").json()["status"] != "running" and time.monotonic() < t_end:
        time.sleep(0.2)
    rec_path = Path(a.http.get("/api/health").json()["recording"])
    time.sleep(1.5)
    t_kill = time.time()
    a.kill()
    msgs = list(read_messages(rec_path))
    tele = [(t, m) for c, t, m in msgs if c == "/telemetry"]
    assert len(tele) > 50
    assert t_kill - tele[-1][0] * 1e-9 <= 1.0                     # flushed at least once a second
    seqs = [m["seq"] for _, m in tele]
    assert seqs == sorted(seqs)
    assert any(c == "/events" for c, _, _ in msgs)

    b = Server(tmp_path / "b", record_dir=tmp_path / "rec")
    try:
        assert b.http.get(f"/api/trials/{done_id}").json()["status"] == "done"
        rec = b.http.get(f"/api/trials/{long_id}").json()
        assert rec["status"] == "failed" and "interrupted" in rec["error"]
        assert b.http.get(f"/api/trials/{done_id}/timeseries").status_code == 200
    finally:
        b.stop()
