"""Identify & tune on a real ``emns serve`` (docs/architecture.md §7.3): a short identification at
the present pose recovers the twin preset's plant, its proposal changes nothing until the operator
confirms it with the seat token, the gains then appear in the loop's state and telemetry, revert
puts the earlier ones back; stale, unknown, unconfirmed and poor proposals never reach the loop."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from control.config import load_config
from tests.control.sysid.test_live import IDEAL, assert_recovers, chain_oracle
from tests.harness import Presence, Server, auth, wait_for

SHORT = {"axis": "alpha", "period_s": 1.0, "realisations": 3, "periods": 3, "transient_periods": 1, "seed": 1}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The module's ``emns serve`` on the ideal twin (no friction, no wall, the controller's own field
    model): what is left between the preset and a second-order fit is the amplifier and the delays."""
    s = Server(tmp_path_factory.mktemp("tune"), config_files=[IDEAL])
    try:
        yield s
    finally:
        s.stop()


def _wait_job(server: Server, jid: str, timeout_s: float = 180.0) -> dict:
    job: dict = {}

    def done() -> bool:
        nonlocal job
        job = server.get(f"/api/tune/identify/{jid}")
        return job["state"] in ("done", "failed", "cancelled")

    wait_for(done, timeout_s, 0.2, f"identification {jid}")
    return job


def test_identify_propose_confirm_apply_revert(server: Server) -> None:
    token = server.claim("tuner")
    with Presence(server, token):
        assert server.http.post("/api/tune/identify", json=SHORT).status_code == 401
        before = server.get("/api/tune/gains")["in_effect"]
        assert before["source"] == "config"
        r = server.http.post("/api/tune/identify", json=SHORT, headers=auth(token))
        assert r.status_code == 200, r.text
        job = r.json()
        assert job["state"] == "running" and job["duration_s"] == pytest.approx(9.0)
        again = server.http.post("/api/tune/identify", json=SHORT, headers=auth(token))
        assert again.status_code == 409 and "still running" in again.json()["detail"]
        job = _wait_job(server, job["id"])
        assert job["state"] == "done", job
        p = job["fit"]["params"]
        # the live loop's delay adds what the batch twin's budget does not have: the pose's age at the
        # tick beyond the cameras' configured latency, and the periods' lateness
        cfg = load_config([IDEAL])
        extra_s = 1e-3 * (job["pose_age_ms"]["mean"] + job["period_error_ms"]["mean"]) - cfg.cameras.latency_s
        assert_recovers(p, chain_oracle(cfg, np.array(job["fit"]["frf"]["freq_hz"])), extra_s)
        frf = job["fit"]["frf"]
        assert len(frf["freq_hz"]) == len(frf["sigma_n"]) == len(frf["sigma_nl"]) == len(frf["fit_re"]) == 25
        prop = server.get(f"/api/tune/proposals/{job['proposal_id']}")
        assert prop["acceptable"], prop["problems"]
        assert prop["gain_margin_db"] >= 6.0                     # None: no crossover (|L| < 1), no PM limit
        assert prop["phase_margin_deg"] is None or prop["phase_margin_deg"] >= 45.0
        # the loop is back with the operator, idle, and nothing was applied
        frame = server.wait_state(lambda f: f["owner"] == "operator", 10.0, "operator owns the loop again")
        assert frame["mode"] == "idle"
        assert server.get("/api/tune/gains")["in_effect"] == before
        assert frame["controller"]["kp_nm_per_rad"] == pytest.approx(before["kp_nm_per_rad"])

        pid = prop["id"]
        assert server.http.post(f"/api/tune/proposals/{pid}/apply").status_code == 401
        assert server.http.post("/api/tune/proposals/nope/apply", headers=auth(token)).status_code == 404
        assert server.get("/api/tune/gains")["in_effect"] == before
        r = server.http.post(f"/api/tune/proposals/{pid}/apply", headers=auth(token))
        assert r.status_code == 200, r.text
        g = r.json()
        assert g["in_effect"]["source"] == pid and g["previous"] == before
        assert g["in_effect"]["kp_nm_per_rad"] == pytest.approx(prop["kp_nm_per_rad"])
        assert g["in_effect"]["repetitive_window"] == prop["repetitive"]["window"]
        server.wait_state(lambda f: f["controller"]["kp_nm_per_rad"] == pytest.approx(prop["kp_nm_per_rad"]),
                          10.0, "telemetry shows the applied k_p")
        assert server.http.post(f"/api/tune/proposals/{pid}/apply", headers=auth(token)).status_code == 409

        r = server.http.post("/api/tune/revert", headers=auth(token))
        assert r.status_code == 200, r.text
        assert r.json()["in_effect"] == before
        # a second, far too weak run: a poor fit is refused, and the first proposal is now stale
        weak = {**SHORT, "amplitude_nm": 1e-12, "realisations": 2, "periods": 2, "transient_periods": 0}
        r = server.http.post("/api/tune/identify", json=weak, headers=auth(token))
        assert r.status_code == 200, r.text
        job2 = _wait_job(server, r.json()["id"])
        assert job2["state"] == "done", job2
        prop2 = server.get(f"/api/tune/proposals/{job2['proposal_id']}")
        assert not prop2["acceptable"] and any("poor fit" in x for x in prop2["problems"]), prop2
        stale = server.http.post(f"/api/tune/proposals/{pid}/apply", headers=auth(token))
        assert stale.status_code == 409 and "stale" in stale.json()["detail"]
        server.wait_state(lambda f: f["owner"] == "operator", 10.0, "operator owns the loop again")
        poor = server.http.post(f"/api/tune/proposals/{prop2['id']}/apply", headers=auth(token))
        assert poor.status_code == 422 and "poor fit" in poor.json()["detail"]
        assert server.get("/api/tune/gains")["in_effect"] == before
    server.release(token)


def test_identify_cancel_leaves_the_loop_idle_with_the_operator(server: Server) -> None:
    token = server.claim("tuner")
    with Presence(server, token):
        r = server.http.post("/api/tune/identify", json={**SHORT, "realisations": 10}, headers=auth(token))
        assert r.status_code == 200, r.text
        jid = r.json()["id"]
        server.wait_state(lambda f: (f.get("trial") or {}).get("name") == "identify", 20.0, "the run is in the loop")
        before = server.get("/api/tune/gains")["in_effect"]
        r = server.http.post(f"/api/tune/identify/{jid}/cancel", headers=auth(token))
        assert r.status_code == 200, r.text
        assert r.json()["state"] == "cancelled" and r.json()["proposal_id"] is None
        # the answer comes once the loop is back with the operator: the server's newest frame says so
        # (it answered before the give-back, and a poll for the operator could be met by a frame
        # from before the run)
        f = server.state()
        assert f["owner"] == "operator" and f["mode"] == "idle" and f["trial"] is None, (f["owner"], f["mode"])
        assert server.get("/api/tune/gains")["in_effect"] == before
        assert server.http.post(f"/api/tune/identify/{jid}/cancel", headers=auth(token)).status_code == 409
    server.release(token)


def test_identify_rejects_bad_requests(server: Server) -> None:
    token = server.claim("tuner")
    try:
        for bad in ({"period_s": 0.0}, {"axis": "gamma"}, {"extra": 1}, {"f_max_hz": 60.0},
                    {"realisations": 20, "periods": 20, "period_s": 60.0}, {"period_s": 0.333}):
            r = server.http.post("/api/tune/identify", json={**SHORT, **bad}, headers=auth(token))
            assert r.status_code == 422, (bad, r.text)
            assert r.json()["detail"]
        assert server.http.get("/api/tune/identify/nope").status_code == 404
        assert server.http.get("/api/tune/proposals/nope").status_code == 404
    finally:
        server.release(token)
