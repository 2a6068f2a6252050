"""Routing-only tests: the app in process (the ``client`` fixture: ``TestClient``), no loop process.

What a rejected request must do (the status and a message naming the problem) and that it
changes nothing, for the 400/401/403/409/413/415/422 paths; the ClaimError handler behind
routes and dependencies; cancel of a trial that has already ended.  Oracles: the status codes
of docs/architecture.md §7.3 and the server's own state read back (claim, events, registry).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.config import load_app_config
from server.state import ServerState
from tests.server.conftest import ROUTING_MAX_BODY_B as MAX_BODY_B


def state_of(client: TestClient) -> ServerState:
    return client.app.state.st  # type: ignore[attr-defined]


def claim(client: TestClient, name: str = "alice") -> dict[str, str]:
    r = client.post("/api/operator/claim", json={"name": name})
    assert r.status_code == 200, r.text
    return {"Authorization": f"Bearer {r.json()['token']}"}


def test_control_calls_need_the_operator_token(client: TestClient) -> None:
    r = client.put("/api/mode", json={"mode": "manual"})
    assert r.status_code == 401 and "missing operator token" in r.json()["detail"]
    r = client.put("/api/setpoint", json={"alpha_deg": 1.0, "beta_deg": 0.0}, headers={"Authorization": "Bearer x"})
    assert r.status_code == 403 and r.json() == {"detail": "wrong or expired operator token"}
    r = client.post("/api/operator/release", headers={"Authorization": "Basic abc"})
    assert r.status_code == 401
    assert state_of(client).claims.current is None
    assert client.post("/api/estop").status_code == 409        # open to anyone; no loop here to take it


def test_second_claim_refused_and_first_kept(client: TestClient) -> None:
    h = claim(client, "alice")
    r = client.post("/api/operator/claim", json={"name": "bob"})
    assert r.status_code == 409 and "alice" in r.json()["detail"]
    st = state_of(client)
    assert st.claims.current is not None and st.claims.current.name == "alice"
    assert client.get("/api/health").json()["operator"]["name"] == "alice"
    assert client.post("/api/operator/release", headers=h).status_code == 200
    assert st.claims.current is None
    assert client.post("/api/operator/release", headers=h).status_code == 403     # the token died with it


def test_bodies_checked_against_the_command_models(client: TestClient) -> None:
    h = claim(client)
    n_events = client.get("/api/events").json()["newest_id"]
    cases = [
        ("/api/mode", {"mode": "warp"}, "mode"),
        ("/api/mode", {"mode": "manual", "extra": 1}, "extra"),
        ("/api/setpoint", {"alpha_deg": 91.0, "beta_deg": 0.0}, "alpha_deg"),
        ("/api/setpoint", {"alpha_deg": "1", "beta_deg": 0.0}, "alpha_deg"),
        ("/api/command", {"torque_body_nm": [2e-4, 0.0]}, "torque_body_nm"),
        ("/api/command", {"enable": "yes"}, "enable"),
        ("/api/command", {"type": "estop"}, "type"),
    ]
    for path, body, field in cases:
        r = client.put(path, json=body, headers=h)
        assert r.status_code == 422, (path, body, r.text)
        assert field in r.json()["detail"] and r.json()["errors"], r.json()
    # a valid body passes the model and reaches the loop, which is not running here: 409
    r = client.put("/api/command", json={"torque_norm": [0.1, 0.0]}, headers=h)
    assert r.status_code == 409 and "not running" in r.json()["detail"]
    assert client.get("/api/events").json()["newest_id"] == n_events


def test_body_guard(client: TestClient) -> None:
    h = claim(client)
    big = json.dumps({"reason": "x" * MAX_BODY_B})
    r = client.post("/api/estop", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and str(MAX_BODY_B) in r.json()["detail"]
    r = client.put("/api/setpoint", content='{"alpha_deg": NaN, "beta_deg": 0}', headers=h)
    assert r.status_code == 400 and "NaN" in r.json()["detail"]
    r = client.put("/api/mode", content="mode=manual", headers={**h, "Content-Type": "text/plain"})
    assert r.status_code == 415
    r = client.post("/api/operator/claim", content="[" * 100_000 + "]" * 100_000)
    assert r.status_code == 413
    assert state_of(client).claims.current is not None and state_of(client).claims.current.name == "alice"


def test_api_key_guards_claim_and_trials(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("EMNS_ROUTING_KEY", "k3y")
    cfg = load_app_config(extra={"server": {"record_dir": str(tmp_path), "viser_enabled": False,
                                            "record_live": False, "api_key_env": "EMNS_ROUTING_KEY"}})
    with TestClient(create_app(cfg, start_loop=False)) as client:
        assert client.post("/api/operator/claim").status_code == 401
        r = client.post("/api/operator/claim", headers={"X-API-Key": "wrong"})
        assert r.status_code == 403 and "k3y" not in r.text
        assert client.post("/api/trials/abc/cancel").status_code == 401           # the dependency
        assert client.post("/api/trials/abc/cancel", headers={"X-API-Key": "k3y"}).status_code == 404
        assert client.post("/api/operator/claim", headers={"X-API-Key": "k3y"}).status_code == 200


def test_cancel_of_an_ended_trial_is_409(client: TestClient) -> None:
    reg = state_of(client).registry
    done = reg.create("a", {"name": "a"}, realtime=False)
    reg.start(done)
    reg.finish(done, "done", metrics={})
    r = client.post(f"/api/trials/{done}/cancel")
    assert r.status_code == 409 and "already ended (done)" in r.json()["detail"]
    # a realtime trial the loop has finished while its result is still being recorded: the record
    # says running, but the manager no longer tracks it
    ending = reg.create("b", {"name": "b"}, realtime=True)
    reg.start(ending)
    assert state_of(client).trials.realtime_id is None
    r = client.post(f"/api/trials/{ending}/cancel")
    assert r.status_code == 409 and "already ended" in r.json()["detail"]
    assert reg.get(ending)["status"] == "running" and reg.get(done)["status"] == "done"
    assert client.post("/api/trials/nope/cancel").status_code == 404


def test_debug_endpoints_hidden_unless_enabled(client: TestClient) -> None:
    assert client.post("/api/debug/kill_loop").status_code == 404
    assert client.post("/api/debug/fault_knobs", json={"clear": True}).status_code == 404


def test_operator_websocket_refuses_without_a_valid_token(client: TestClient) -> None:
    with client.websocket_connect("/ws/operator") as ws:
        ws.send_text(json.dumps({"type": "command"}))
        assert "first message must be" in ws.receive_json()["error"]
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_text()
        assert e.value.code == 4401
    with client.websocket_connect("/ws/operator?token=nope") as ws:
        assert ws.receive_json()["error"] == "wrong or expired operator token"
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_text()
        assert e.value.code == 4403


def test_telemetry_websocket_rejects_bad_credit(client: TestClient) -> None:
    with client.websocket_connect("/ws/telemetry?credit=0") as ws:
        ws.send_text(json.dumps({"type": "credit", "n": 0}))
        assert "credit n must be" in ws.receive_json()["error"]
        ws.send_text('{"type": "credit", "n": NaN}')
        assert "NaN" in ws.receive_json()["error"]
        ws.send_text(json.dumps({"type": "subscribe"}))
        assert "unknown message type" in ws.receive_json()["error"]


def test_without_a_loop_no_view_starts_or_binds_a_port(tmp_path: Path) -> None:
    """``start_loop=False`` (routing only) starts neither viser nor the Foxglove server, even when the
    config enables them: their ports stay free for the next app."""
    import socket

    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    cfg = load_app_config(extra={"server": {"record_dir": str(tmp_path), "viser_enabled": True,
                                            "viser_port": ports[0], "foxglove_port": ports[1],
                                            "record_live": False}})
    with TestClient(create_app(cfg, start_loop=False)) as client:
        st = state_of(client)
        assert st.viser is None and st.foxglove is None
        for port in ports:
            with socket.socket() as s:
                s.bind(("127.0.0.1", port))          # free: nothing listens there
