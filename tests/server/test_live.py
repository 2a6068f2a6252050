"""The live console against a real server (uvicorn subprocess, loop process, twin), real clients.

Oracles: the loop's own telemetry (owner, state, currents, torque command, the operator
command's age in loop time) and the contracts of docs/architecture.md §6/§7 — never the server's word alone.
"""

from __future__ import annotations

import json
import threading
import time

import pytest
from websockets.sync.client import connect

from tests.harness import Presence, Server, Telemetry, auth, wait_for

TAU = [2.0e-6, -1.0e-6]


def operator_ws(server: Server, token: str):
    ws = connect(f"{server.ws}/ws/operator?token={token}")
    hello = json.loads(ws.recv(timeout=5))
    assert hello["type"] == "hello"
    return ws


def send(ws, msg: dict | str) -> dict:
    ws.send(msg if isinstance(msg, str) else json.dumps(msg))
    return json.loads(ws.recv(timeout=5))


def test_read_endpoints_and_openapi(server: Server) -> None:
    paths = server.http.get("/openapi.json").json()["paths"]
    for p in ("/api/health", "/api/state", "/api/config", "/api/operator/claim", "/api/operator/release",
              "/api/mode", "/api/setpoint", "/api/command", "/api/estop", "/api/reset", "/api/trials",
              "/api/trials/{tid}", "/api/trials/{tid}/timeseries", "/api/trials/{tid}/recording",
              "/api/trials/{tid}/cancel"):
        assert p in paths, p
    h = server.http.get("/api/health").json()
    assert h["status"] == "ok" and h["loop"]["alive"] and h["loop"]["stats"]["periods"] > 0
    f = server.state()
    for key in ("seq", "t", "state", "mode", "owner", "faults", "tip", "ref", "currents", "field", "torque",
                "allocation", "advancer", "thermal", "timing", "operator"):
        assert key in f, key
    assert f["currents"]["limit"] == 45.0
    assert server.http.get("/api/config").json()["server"]["host"] == "127.0.0.1"
    assert server.http.get("/").status_code == 200            # the web console


def test_rest_rejections_change_nothing(server: Server) -> None:
    h = server.http
    assert h.put("/api/mode", json={"mode": "manual"}).status_code == 401
    assert h.put("/api/mode", json={"mode": "manual"}, headers=auth("nope")).status_code == 403
    token = server.claim()
    try:
        assert h.post("/api/operator/claim", json={"name": "other"}).status_code == 409
        hd = auth(token)
        assert h.put("/api/setpoint", json={"alpha_deg": 1.5, "beta_deg": -0.5}, headers=hd).status_code == 200
        ref0 = server.wait_state(lambda f: abs(f["ref"]["alpha_deg"] - 1.5) < 1e-6)["ref"]
        bad = [
            (b'{"alpha_deg": NaN, "beta_deg": 0}', 400),
            (b'{"alpha_deg": Infinity, "beta_deg": 0}', 400),
            (b'{"alpha_deg": 1e999, "beta_deg": 0}', 422),
            (b'{"alpha_deg": 5, "beta_deg": 0, "gamma": 1}', 422),
            (b'{"alpha_deg": 500, "beta_deg": 0}', 422),
            (b'{"alpha_deg": "x", "beta_deg": 0}', 422),
            (b'{"alpha_deg": 5,', 400),
            (b'{"alpha_deg": 5, "beta_deg": 0, "pad": "' + b"x" * 70000 + b'"}', 413),
        ]
        for body, code in bad:
            r = h.put("/api/setpoint", content=body, headers={**hd, "content-type": "application/json"})
            assert r.status_code == code, (body[:60], r.status_code, r.text[:200])
            assert r.json()["detail"]
        r = h.put("/api/command", json={"torque_body_nm": [1.0, 0.0]}, headers=hd)
        assert r.status_code == 422 and "torque" in r.text
        assert h.put("/api/mode", json={"mode": "warp"}, headers=hd).status_code == 422
        assert h.get("/api/trials/doesnotexist").status_code == 404
        time.sleep(0.1)
        f = server.state()
        assert f["ref"] == ref0 and f["owner"] == "operator"
    finally:
        server.release(token)
    server.wait_state(lambda f: f["owner"] is None)


def zero_torque(f: dict) -> bool:
    return all(x == 0 for x in f["torque"]["cmd_body_nm"])


def drive(ws, tele: Telemetry, first_seq: int, min_count: int, applied, timeout_s: float = 60.0) -> int:
    """Enabled ``TAU`` commands at ~50 Hz from ``first_seq`` on: at least ``min_count``, and on
    until the loop's frames show ``applied(frame)``; the last seq sent.  A fixed count is not
    enough: the acks come from the loop's pipe thread, so on a loaded machine the loop thread can
    stall through a whole burst and then apply only its newest command (here the release)."""
    seq, t_end = first_seq - 1, time.monotonic() + timeout_s
    while seq < first_seq + min_count - 1 or not any(applied(g) for g in tele.snapshot()):
        assert time.monotonic() < t_end, f"no period applied commands {first_seq}..{seq} within {timeout_s} s"
        seq += 1
        ack = send(ws, {"type": "command", "seq": seq, "enable": True, "torque_body_nm": TAU})
        assert ack["ok"] and ack["seq"] == seq, ack
        time.sleep(0.02)
    return seq


def test_manual_torque_deadman_and_enable_release(server: Server) -> None:
    tele = Telemetry(server)
    token = server.claim()
    ws = operator_ws(server, token)
    try:
        ack = send(ws, {"type": "mode", "mode": "manual", "seq": 7})
        assert ack == {**ack, "type": "ack", "seq": 7, "ok": True}
        last = drive(ws, tele, 1, 59, lambda g: g["state"] == "running" and g["operator"]["seq"] >= 5)   # >= 1.2 s
        t_stop = time.time()
        # wait (on the loop's own frames) for the deadman: a period that still applies the last
        # command with its age past 250 ms
        tele.wait(lambda fr: any(g["operator"]["seq"] == last and g["operator"]["cmd_age_ms"] > 250.0 for g in fr),
                  what="a frame past the deadman")
        frames = tele.snapshot()
        driving = [f for f in frames if f["state"] == "running" and f["operator"]["seq"] >= 5]
        assert driving, "no running frames"
        f = driving[-1]
        assert f["torque"]["cmd_body_nm"] == pytest.approx(TAU, rel=1e-6)
        assert max(abs(x) for x in f["currents"]["cmd"]) > 0.1
        # deadman: after the last command, torque is zero once its age exceeds 250 ms (+ one period)
        after = [g for g in frames if g["loop_wall_t"] >= t_stop - 0.05 and g["operator"]["seq"] == last]
        nonzero = [g for g in after if not zero_torque(g)]
        zero = [g for g in after if zero_torque(g)]
        assert zero, "torque never returned to zero after the commands stopped"
        # no torque on any period whose command is older than 250 ms; torque on every younger one
        # (the loop's own clock is the oracle, so skipped periods on a loaded machine do not blur it)
        assert all(g["operator"]["cmd_age_ms"] <= 250.0 + 1e-6 for g in nonzero)
        assert all(zero_torque(g) for g in after if g["operator"]["cmd_age_ms"] > 250)
        assert zero[0]["state"] in ("hold", "fault"), zero[0]["faults"]   # fault only on a stalled, overloaded machine
        if server.state()["state"] == "fault":       # that stall's fault is latched: clear it, manual again
            assert server.http.post("/api/reset", headers=auth(token)).status_code == 200
            server.wait_state(lambda f: f["state"] != "fault", timeout_s=30.0, what="fault reset")
            assert send(ws, {"type": "mode", "mode": "manual", "seq": 8})["ok"]
        # enable released: zero from the first period that applied that command

        first = max(100, last + 1)

        def fresh(g: dict) -> bool:
            return g["operator"]["seq"] >= first and g["operator"]["cmd_age_ms"] <= 250.0 and g["state"] == "running"

        rel_seq = drive(ws, tele, first, 20, fresh) + 1
        assert send(ws, {"type": "command", "seq": rel_seq, "enable": False, "torque_body_nm": TAU})["ok"]
        tele.wait(lambda fr: any(g["operator"]["seq"] == rel_seq for g in fr), what=f"a frame applying {rel_seq}")
        frames = tele.snapshot()
        i_rel = next(i for i, g in enumerate(frames) if g["operator"]["seq"] == rel_seq)
        rel = frames[i_rel]
        assert zero_torque(rel) and rel["operator"]["enable"] is False
        # the periods before it that applied a fresh enabled command drove the torque (the loop
        # applies the newest command, and the telemetry client may miss frames: which seq the last
        # of them carried is not fixed, so any from `first` on counts)
        prev = [g for g in frames[:i_rel] if g["operator"]["seq"] < rel_seq and fresh(g)]
        assert prev, [(g["operator"], g["state"]) for g in frames[:i_rel] if g["operator"]["seq"] >= first]
        assert all(g["torque"]["cmd_body_nm"] == pytest.approx(TAU, rel=1e-6) for g in prev)
    finally:
        ws.close()
        tele.close()
        server.release(token)


def test_operator_ws_junk_is_rejected_and_connection_survives(server: Server) -> None:
    # wrong token: closed with an error
    bad = connect(f"{server.ws}/ws/operator?token=wrong")
    assert "wrong" in json.loads(bad.recv(timeout=5))["error"]
    bad.close()
    token = server.claim()
    # token in the first message instead of the query
    ws = connect(f"{server.ws}/ws/operator")
    ws.send(json.dumps({"type": "auth", "token": token}))
    assert json.loads(ws.recv(timeout=5))["type"] == "hello"
    try:
        ack = send(ws, {"type": "setpoint", "alpha_deg": 2.0, "beta_deg": 1.0, "seq": 1})
        assert ack["ok"], ack
        ref0 = server.wait_state(lambda f: abs(f["ref"]["alpha_deg"] - 2.0) < 1e-6)["ref"]
        junk = [
            "not json",
            "[1, 2]",
            '{"type": "setpoint", "alpha_deg": NaN, "beta_deg": 0}',
            '{"type": "setpoint", "alpha_deg": 1e999, "beta_deg": 0}',
            '{"type": "setpoint", "alpha_deg": 200, "beta_deg": 0}',
            '{"type": "setpoint", "alpha_deg": 1, "beta_deg": 0, "extra": 1}',
            '{"type": "warp"}',
            '{"type": "claim", "owner": "trial"}',
            '{"type": "command", "enable": true, "torque_body_nm": [Infinity, 0]}',
            '{"type": "mode", "mode": "manual", "seq": -3}',
        ]
        for j in junk:
            r = send(ws, j)
            assert r["type"] == "ack" and r["ok"] is False and r["error"], (j, r)
        pong = send(ws, {"type": "ping", "seq": 5})
        assert pong["type"] == "pong" and pong["seq"] == 5
        time.sleep(0.1)
        f = server.state()
        assert f["ref"] == ref0 and f["owner"] == "operator" and f["mode"] == "idle"
    finally:
        ws.close()
        server.release(token)


def test_estop_latched_until_reset_with_token(server: Server) -> None:
    token = server.claim()
    hd = auth(token)
    try:
        assert server.http.put("/api/mode", json={"mode": "manual"}, headers=hd).status_code == 200
        assert server.http.post("/api/estop", json={"reason": "test"}).status_code == 200   # no token needed
        f = server.wait_state(lambda f: f["state"] == "estop")
        assert all(x == 0 for x in f["currents"]["cmd"])
        assert server.http.put("/api/mode", json={"mode": "manual"}, headers=hd).status_code == 409
        time.sleep(0.3)
        assert server.state()["state"] == "estop"                           # latched
        assert server.http.post("/api/reset").status_code == 401            # reset needs the token
        assert server.state()["state"] == "estop"
        assert server.http.post("/api/reset", headers=hd).status_code == 200
        server.wait_state(lambda f: f["state"] != "estop")
    finally:
        server.release(token)


def test_pose_loss_fault_latched(server: Server) -> None:
    token = server.claim()
    hd = auth(token)
    ws = operator_ws(server, token)
    stop = threading.Event()

    def hold_enable() -> None:                 # the operator keeps the deadman pressed
        seq = 1000
        while not stop.is_set():
            seq += 1
            send(ws, {"type": "command", "seq": seq, "enable": True, "torque_norm": [0.0, 0.0]})
            time.sleep(0.04)

    th = threading.Thread(target=hold_enable, daemon=True)
    try:
        assert send(ws, {"type": "mode", "mode": "attitude"})["ok"]
        th.start()
        server.wait_state(lambda f: f["state"] == "running")
        r = server.http.post("/api/debug/fault_knobs", json={"set": {"camera_dropout": True}})
        assert r.status_code == 200, r.text
        f = server.wait_state(lambda f: f["state"] == "fault" and any(
            "pose" in (x["code"] + x["message"]).lower() for x in f["faults"]), timeout_s=3)
        assert not f["tip"]["valid"]
        server.http.post("/api/debug/fault_knobs", json={"clear": True})
        f = server.wait_state(lambda f: f["tip"]["valid"], what="pose back")
        assert f["state"] == "fault"                                          # pose back, fault latched
        stop.set()
        th.join(2)
        assert server.http.post("/api/reset", headers=hd).status_code == 200
        server.wait_state(lambda f: f["state"] != "fault")
    finally:
        stop.set()
        th.join(2) if th.is_alive() else None
        ws.close()
        server.http.post("/api/debug/fault_knobs", json={"clear": True})
        server.release(token)


def test_claim_timeout_releases(server: Server) -> None:
    t_claim = time.monotonic()
    token = server.claim("vanishing")
    server.wait_state(lambda f: f["owner"] == "operator")
    # claim_timeout_s = 5 in the harness: released after 5 s without a message, not before
    wait_for(lambda: server.health()["operator"]["claimed"] is False, 20.0, 0.1, "claim released")
    assert time.monotonic() - t_claim >= 5.0
    server.wait_state(lambda f: f["owner"] is None)
    assert server.http.put("/api/mode", json={"mode": "manual"}, headers=auth(token)).status_code == 403


def test_realtime_trial_refused_while_operator_holds(server: Server) -> None:
    token = server.claim()
    try:
        r = server.http.post("/api/trials", json={"name": "rt", "duration_s": 1.0, "realtime": True})
        assert r.status_code == 409 and "operator" in r.json()["detail"]
    finally:
        server.release(token)


def test_batch_trial_to_metrics(server: Server) -> None:
    spec = {"name": "short_alpha", "tip_distance_m": 0.437, "duration_s": 2.0, "pose_source": "twin_pose",
            "reference": {"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 0.75}, "realtime": False}
    r = server.http.post("/api/trials", json=spec)
    assert r.status_code == 200, r.text
    tid = r.json()["id"]
    # a generous wait (the trial worker's start-up and 200 periods took > 90 s at load 33 on 2 cores)
    t_end = time.monotonic() + 300
    rec = server.http.get(f"/api/trials/{tid}").json()
    while rec["status"] in ("queued", "running") and time.monotonic() < t_end:
        time.sleep(0.3)
        rec = server.http.get(f"/api/trials/{tid}").json()
    assert rec["status"] == "done", rec
    assert rec["progress"] == 1.0 and rec["metrics"]["rmse_deg"]["alpha"] is not None
    assert rec["metrics"]["samples"] >= 190
    ts = server.http.get(f"/api/trials/{tid}/timeseries")
    assert ts.status_code == 200 and ts.text.splitlines()[0].startswith("t_s,alpha_deg")
    assert len(ts.text.splitlines()) == rec["metrics"]["samples"] + 1
    mc = server.http.get(f"/api/trials/{tid}/recording")
    assert mc.status_code == 200 and mc.content[:8] == b"\x89MCAP0\r\n"
    assert any(t["id"] == tid for t in server.http.get("/api/trials").json())
    assert server.http.post(f"/api/trials/{tid}/cancel").status_code == 409     # already done
    # the live loop was not touched by the batch trial
    assert server.state()["trial"] is None


def test_loop_death_reported_and_reset_restarts(server: Server) -> None:
    token = server.claim()
    try:
        seq0 = server.state()["seq"]
        assert server.http.post("/api/debug/kill_loop").status_code == 200
        t_end = time.monotonic() + 5
        h = server.http.get("/api/health").json()
        while h["loop"]["alive"] and time.monotonic() < t_end:
            time.sleep(0.05)
            h = server.http.get("/api/health").json()
        assert h["status"] == "fault" and h["state"] == "fault" and "loop process died" in h["reason"]
        assert server.state()["state"] == "fault"
        r = server.http.put("/api/mode", json={"mode": "manual"}, headers=auth(token))
        assert r.status_code == 409 and "loop" in r.json()["detail"]
        # the operator's console stays open through the restart (on a loaded machine the restart
        # can outlast the 5 s claim timeout of a silent operator)
        with Presence(server, token):
            assert server.http.post("/api/reset", headers=auth(token)).status_code == 200
            h = wait_for(lambda: (x := server.health())["status"] == "ok" and x, 10.0, 0.05, "health ok after reset")
            assert h["loop"]["alive"] and h["loop"]["starts"] == 2
            # a frame of the new loop (its seq restarted) that carries the claim handed over to it
            server.wait_state(lambda f: f["seq"] < seq0 and f["owner"] == "operator", timeout_s=10.0,
                              what="the claim handed to the new loop")
    finally:
        server.release(token)
