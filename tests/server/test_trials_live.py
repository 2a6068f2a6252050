"""Realtime trials over REST against a real server (uvicorn subprocess, loop process, twin), and the
trial presets endpoint.

Oracles: the loop's own telemetry (owner, mode, trial field, reference), the closed-form
reference of the spec, the RMSE recomputed from the trial's own ``timeseries.csv``, and the YAML
files in ``config/trials/`` parsed independently.
"""

from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from control.trials import LIVE_FIXED_FIELDS
from tests.harness import ROOT, Server, Telemetry

SPEC_FILE = ROOT / "config" / "trials" / "repetitive_convergence.yaml"


def rt_spec(duration_s: float = 3.0) -> dict:
    spec = yaml.safe_load(SPEC_FILE.read_text())
    for k in LIVE_FIXED_FIELDS:                         # the live system keeps its own twin and placement
        spec.pop(k, None)
    spec.update(duration_s=duration_s, realtime=True)
    return spec


def wait_terminal(server: Server, tid: str, timeout_s: float = 60.0) -> tuple[dict, list[float]]:
    """Poll GET /api/trials/{id} until the trial ends; returns the record and the progress seen."""
    seen = []
    t_end = time.monotonic() + timeout_s
    rec = server.http.get(f"/api/trials/{tid}").json()
    while rec["status"] in ("queued", "running") and time.monotonic() < t_end:
        seen.append(rec["progress"])
        time.sleep(0.2)
        rec = server.http.get(f"/api/trials/{tid}").json()
    return rec, seen


def frame_after_trial(frames: list[dict]) -> bool:
    """True once a frame without the trial field follows the last frame that carried it."""
    with_trial = [i for i, f in enumerate(frames) if f.get("trial")]
    return bool(with_trial) and any(f.get("trial") is None for f in frames[with_trial[-1] + 1:])


def test_realtime_trial_over_rest_to_metrics(server: Server) -> None:
    spec = rt_spec(3.0)
    tele = Telemetry(server)
    try:
        assert server.http.get("/api/health").json()["operator"]["claimed"] is False
        r = server.http.post("/api/trials", json=spec)
        assert r.status_code == 200, r.text
        tid = r.json()["id"]
        rec, progress = wait_terminal(server, tid)
        tele.wait(frame_after_trial, what="a frame after the trial")
    finally:
        tele.close()
    assert rec["status"] == "done", (rec.get("error"), rec)
    assert rec["realtime"] is True and rec["progress"] == 1.0
    assert any(0.0 < p < 1.0 for p in progress), progress           # progress over REST while running

    # telemetry: the trial field, ownership and the live reference while it ran
    during = [f for f in tele.frames if f.get("trial")]
    assert during, "no telemetry frame carried the trial field"
    assert all(f["trial"]["name"] == spec["name"] and f["owner"] == "trial" for f in during)
    running = [f for f in during if f["trial"]["status"] == "running"]
    prog = [f["trial"]["progress"] for f in running]
    assert prog == sorted(prog) and prog[-1] > 0.5
    assert all(f["mode"] == "attitude" for f in running[1:])
    assert any(f["state"] == "running" and max(abs(i) for i in f["currents"]["cmd"]) > 0.05 for f in running)
    amp, fr = spec["reference"]["amplitude_deg"], spec["reference"]["frequency_hz"]
    assert max(abs(f["ref"]["alpha_deg"]) for f in running) == pytest.approx(amp, abs=0.2)
    after = server.wait_state(lambda f: f["trial"] is None and f["owner"] is None, what="trial handed back")
    assert after["trial"] is None and after["owner"] is None and after["mode"] == "idle"

    # metrics against the trial's own timeseries (recomputed) and the closed-form reference
    m = rec["metrics"]
    ts = server.http.get(f"/api/trials/{tid}/timeseries")
    assert ts.status_code == 200
    rows = list(csv.DictReader(io.StringIO(ts.text)))
    assert len(rows) == m["samples"] >= 50
    t = np.array([float(x["t_s"]) for x in rows])
    a = np.array([float(x["alpha_deg"]) for x in rows])
    a_ref = np.array([float(x["alpha_ref_deg"]) for x in rows])
    assert t[-1] == pytest.approx(spec["duration_s"], abs=0.1)
    np.testing.assert_allclose(a_ref, amp * np.sin(2 * math.pi * fr * t), atol=2e-3)
    win = t >= t[-1] - 5 / fr
    assert m["rmse_deg"]["alpha"] == pytest.approx(float(np.sqrt(np.mean((a - a_ref)[win] ** 2))), rel=1e-6)
    assert m["max_abs_current_a"] > 0.05 and m["running_fraction"] > 0.5
    assert server.http.get(f"/api/trials/{tid}/figure").content[:8] == b"\x89PNG\r\n\x1a\n"
    mc = server.http.get(f"/api/trials/{tid}/recording")
    assert mc.status_code == 200 and mc.content[:8] == b"\x89MCAP0\r\n"


def test_realtime_trial_refused_while_operator_holds_and_claim_refused_during_trial(server: Server) -> None:
    n0 = len(server.http.get("/api/trials").json())
    token = server.claim()
    try:
        r = server.http.post("/api/trials", json=rt_spec(1.0))
        assert r.status_code == 409 and "operator" in r.json()["detail"]
        assert len(server.http.get("/api/trials").json()) == n0           # nothing was created
        assert server.state()["owner"] == "operator"
    finally:
        server.release(token)
    server.wait_state(lambda f: f["owner"] is None)
    r = server.http.post("/api/trials", json=rt_spec(4.0))   # long enough to outlast the claim below
    assert r.status_code == 200, r.text
    tid = r.json()["id"]
    server.wait_state(lambda f: f["owner"] == "trial", what="trial owns the loop")
    c = server.http.post("/api/operator/claim", json={"name": "late"})
    assert c.status_code == 409 and "trial" in c.json()["detail"]
    assert server.http.get("/api/health").json()["operator"]["claimed"] is False
    f = server.state()
    assert f["owner"] == "trial" and f["trial"]["status"] == "running"   # the refused claim took nothing
    rec, _ = wait_terminal(server, tid)
    assert rec["status"] == "done", (rec.get("error"), rec)
    assert rec["metrics"]["running_fraction"] > 0.5


def test_estop_during_realtime_trial_fails_it(server: Server) -> None:
    r = server.http.post("/api/trials", json=rt_spec(5.0))
    assert r.status_code == 200, r.text
    tid = r.json()["id"]
    server.wait_state(lambda f: f["owner"] == "trial" and f["state"] == "running")
    assert server.http.post("/api/estop", json={"reason": "trial test"}).status_code == 200
    rec, _ = wait_terminal(server, tid, timeout_s=10.0)
    assert rec["status"] == "failed" and "estop" in rec["error"], rec
    f = server.wait_state(lambda f: f["trial"] is None)
    assert f["state"] == "estop" and f["owner"] is None and all(x == 0 for x in f["currents"]["cmd"])
    token = server.claim()                                 # claim() resets the latched e-stop
    server.release(token)
    server.wait_state(lambda f: f["state"] == "idle" and f["owner"] is None)


def test_cancel_realtime_trial(server: Server) -> None:
    r = server.http.post("/api/trials", json=rt_spec(60.0))  # still running whenever the cancel arrives
    assert r.status_code == 200, r.text
    tid = r.json()["id"]
    server.wait_trial(tid, lambda rec: rec["status"] == "running", timeout_s=20.0, what="trial running")
    server.wait_state(lambda f: f["owner"] == "trial" and f["trial"] is not None, what="trial owns the loop")
    c = server.http.post(f"/api/trials/{tid}/cancel")
    assert c.status_code == 200, (c.text, server.http.get(f"/api/trials/{tid}").json())
    rec, _ = wait_terminal(server, tid, timeout_s=10.0)
    assert rec["status"] == "cancelled", rec
    f = server.wait_state(lambda f: f["trial"] is None)
    assert f["owner"] is None and f["mode"] == "idle"


def test_trial_presets_match_config_files(server: Server) -> None:
    r = server.http.get("/api/trials/presets")
    assert r.status_code == 200, r.text
    presets = r.json()
    files = sorted((ROOT / "config" / "trials").glob("*.yaml"))
    assert [p["file"] for p in presets] == [f.name for f in files]
    for p, f in zip(presets, files, strict=True):
        text = f.read_text()
        assert p["spec"] == yaml.safe_load(text)
        assert p["name"] == p["spec"]["name"]
        first_comment = next(ln for ln in text.splitlines() if ln.startswith("#"))[1:].strip()
        assert p["description"].startswith(first_comment)
        assert "\n" not in p["description"]
    assert "/api/trials/presets" in server.http.get("/openapi.json").json()["paths"]
    # a preset's spec is accepted as it is (batch here, so the live loop is not touched)
    spec = {**presets[0]["spec"], "duration_s": 0.5, "pose_source": "twin_pose", "realtime": False}
    r = server.http.post("/api/trials", json=spec)
    assert r.status_code == 200, r.text
    rec, _ = wait_terminal(server, r.json()["id"], timeout_s=90.0)
    assert rec["status"] == "done", (rec.get("error"), rec)


def test_presets_loader_rejects_bad_files(tmp_path: Path) -> None:
    from server.routes.trials import load_presets

    (tmp_path / "a.yaml").write_text("# A: first line\n# continued\nname: a\nduration_s: 2\n")
    (tmp_path / "b.yaml").write_text("name: b\n")
    got = load_presets(tmp_path)
    assert [p["name"] for p in got] == ["a", "b"]
    assert got[0]["description"] == "A: first line continued" and got[1]["description"] == ""
    (tmp_path / "c.yaml").write_text("name: c\nwarp: 9\n")
    with pytest.raises(ValueError, match=r"c\.yaml"):
        load_presets(tmp_path)
