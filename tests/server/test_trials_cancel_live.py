"""Cancel of a realtime trial just after the loop has finished it, against a real server: 409
naming how it ended, and the record ends ``done`` (cancel while it runs: test_trials_live).

Oracle: the loop's own telemetry (the ``trial`` field and the owner) and the registry record.
"""

from __future__ import annotations

from tests.harness import Server, wait_for


def ended(server: Server, tid: str) -> dict | None:
    rec = server.http.get(f"/api/trials/{tid}").json()
    return None if rec["status"] in ("queued", "running") else rec


def spec(name: str, duration_s: float) -> dict:
    return {"name": name, "duration_s": duration_s, "realtime": True, "controller": "attitude"}


def test_cancel_just_after_the_loop_finished_the_trial(server: Server) -> None:
    r = server.http.post("/api/trials", json=spec("ends_first", 1.0))
    assert r.status_code == 200, r.text
    tid = r.json()["id"]
    server.wait_state(lambda f: f["trial"] is not None)
    server.wait_state(lambda f: f["trial"] is None and f["owner"] is None, timeout_s=20.0)
    r = server.http.post(f"/api/trials/{tid}/cancel")        # the loop is done with it; the record may lag
    assert r.status_code == 409 and "already ended" in r.json()["detail"], r.text
    rec = wait_for(lambda: ended(server, tid), 60.0, what="the trial's record to end")
    assert rec["status"] == "done", (rec.get("error"), rec)
    r = server.http.post(f"/api/trials/{tid}/cancel")
    assert r.status_code == 409 and r.json()["detail"].endswith("already ended (done)"), r.text

