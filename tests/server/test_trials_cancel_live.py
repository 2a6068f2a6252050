"""Cancel of a realtime trial just after the loop has finished it, against a real server: 409
naming how it ended, and the record ends ``done`` (cancel while it runs: test_trials_live).

Oracle: the loop's own telemetry (the ``trial`` field and the owner) and the registry record.
"""

from __future__ import annotations

import time

from tests.server.conftest import ServerProc


def wait_terminal(server: ServerProc, tid: str, timeout_s: float = 60.0) -> dict:
    t_end = time.monotonic() + timeout_s
    rec = server.http.get(f"/api/trials/{tid}").json()
    while rec["status"] in ("queued", "running") and time.monotonic() < t_end:
        time.sleep(0.05)
        rec = server.http.get(f"/api/trials/{tid}").json()
    return rec


def spec(name: str, duration_s: float) -> dict:
    return {"name": name, "duration_s": duration_s, "realtime": True, "controller": "attitude"}


def test_cancel_just_after_the_loop_finished_the_trial(server: ServerProc) -> None:
    r = server.http.post("/api/trials", json=spec("ends_first", 1.0))
    assert r.status_code == 200, r.text
    tid = r.json()["id"]
    server.wait_state(lambda f: f["trial"] is not None)
    server.wait_state(lambda f: f["trial"] is None and f["owner"] is None, timeout_s=20.0)
    r = server.http.post(f"/api/trials/{tid}/cancel")        # the loop is done with it; the record may lag
    assert r.status_code == 409 and "already ended" in r.json()["detail"], r.text
    rec = wait_terminal(server, tid)
    assert rec["status"] == "done", (rec.get("error"), rec)
    r = server.http.post(f"/api/trials/{tid}/cancel")
    assert r.status_code == 409 and r.json()["detail"].endswith("already ended (done)"), r.text

