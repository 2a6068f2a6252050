"""The session timeline against a real ``emns serve`` (``tests/harness.py``): real actions (claim,
mode, driving into the current limit, e-stop, reset, an injected pose loss, release) appear as
events on ``GET /api/events`` (paged), on ``/ws/events`` and in the live MCAP recording; the
constraint episode's bounds are checked against the recorded telemetry frames (the oracle: the
loop's own ``allocation.active_constraint`` per period)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from websockets.sync.client import connect

from control.recording import read_messages
from tests.harness import Driver, Server, auth, recorded_frames, wait_for

# A low per-coil limit: the manual stick's full torque needs more current than this, so driving
# it makes the constrained allocation active (a real episode, not an injected one).
OVERLAY = {"coils": {"current_limit_a": 4.0}, "server": {"constraint_min_on_s": 0.05, "constraint_min_off_s": 0.25}}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("events"), OVERLAY)
    try:
        yield s
    finally:
        s.stop()


def log_lines(path: Path) -> list[bytes]:
    """The raw ``/log`` messages of a recording still being written (up to its last whole chunk)."""
    import io

    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out, log_ids = [], set()
    try:
        for rec in StreamReader(io.BytesIO(path.read_bytes()), skip_magic=False).records:
            if isinstance(rec, Channel) and rec.topic == "/log":
                log_ids.add(rec.id)
            elif isinstance(rec, Message) and rec.channel_id in log_ids:
                out.append(rec.data)
    except (McapError, EOFError, ValueError):
        pass
    return out


def all_events(server: Server, since: int = 0, limit: int = 3) -> list[dict]:
    """Every event after ``since``, read in pages of ``limit``."""
    out = []
    while True:
        page = server.get(f"/api/events?since={since}&limit={limit}")
        out += page["events"]
        if not page["events"]:
            return out
        assert not page["truncated"]
        since = page["next_since"]


def wait_event(server: Server, since: int, pred, what: str, timeout_s: float = 30.0) -> dict:
    return wait_for(lambda: next((e for e in all_events(server, since, 200) if pred(e)), None), timeout_s, 0.1, what)


def test_real_actions_on_the_timeline_the_push_and_the_recording(server: Server) -> None:
    since = server.get("/api/events?limit=1")["newest_id"]
    ws = connect(f"{server.ws}/ws/events?since={since}", open_timeout=10)
    token = server.claim("alice")
    hd = auth(token)
    drv = Driver(server, token, torque_norm=(1.0, 0.0))
    drv2 = Driver(server, token)
    try:
        assert server.http.put("/api/mode", json={"mode": "manual"}, headers=hd).status_code == 200
        drv.start()
        start = wait_event(server, since, lambda e: e["kind"] == "constraint_start", "constraint episode start")
        drv.torque_norm[:] = [0.0, 0.0]             # still enabled, no torque: the limit lets go
        end = wait_event(server, since, lambda e: e["kind"] == "constraint_end", "constraint episode end")
        drv.stop()
        assert server.http.post("/api/estop", json={"reason": "timeline test"}).status_code == 200
        server.wait_state(lambda f: f["state"] == "estop")
        assert server.http.post("/api/reset", headers=hd).status_code == 200
        server.wait_state(lambda f: f["state"] == "idle")
        assert server.http.put("/api/mode", json={"mode": "attitude"}, headers=hd).status_code == 200
        drv2.start()                                # the operator holds the deadman in attitude mode
        server.wait_state(lambda f: f["state"] == "running")
        server.knobs(camera_dropout=True)
        wait_event(server, since, lambda e: e["kind"] == "fault", "pose-loss fault")
        server.knobs(clear=True)
        drv2.stop()
        server.wait_state(lambda f: f["tip"]["valid"], what="pose back")
        assert server.http.post("/api/reset", headers=hd).status_code == 200
        wait_event(server, since, lambda e: e["kind"] == "fault_cleared", "fault cleared")
    finally:
        drv.close()
        drv2.close()
        server.knobs(clear=True)
        server.release(token)
    rel = wait_event(server, since, lambda e: e["kind"] == "release", "release")

    evs = all_events(server, since)
    ids = [e["id"] for e in evs]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    kinds = [e["kind"] for e in evs]
    for k in ("claim", "mode", "constraint_start", "constraint_end", "estop", "reset", "fault", "fault_cleared",
              "release"):
        assert k in kinds, (k, kinds)
    by = {k: next(e for e in evs if e["kind"] == k) for k in kinds}
    assert "alice" in by["claim"]["message"] and by["mode"]["message"] == "idle -> manual"
    assert by["mode"]["source"] == "loop" and by["estop"]["message"] == "timeline test"
    assert any(e["kind"] == "mode" and e["message"] == "idle -> attitude" for e in evs)
    assert by["fault"]["data"]["code"] == "pose_loss", by["fault"]
    assert kinds.index("claim") < kinds.index("mode") < kinds.index("constraint_start") < kinds.index("estop")
    assert end["data"]["start_id"] == start["id"] and end["duration_s"] > 0.05

    # pushed: /ws/events delivered the same events, in order, from `since` on
    pushed: list[dict] = []
    while not pushed or pushed[-1]["id"] < rel["id"]:
        pushed.append(json.loads(ws.recv(timeout=10)))
    ws.close()
    assert [p["id"] for p in pushed] == [e["id"] for e in evs if e["id"] <= rel["id"]]
    assert all(p["type"] == "event" for p in pushed)

    # recorded: the live MCAP's /events channel holds them (flushed within recording_flush_s)
    rec = Path(server.health()["recording"])
    wait_for(lambda: {e["id"] for e in evs} <= {m.get("id") for _, _, m in read_messages(rec, {"/events"})},
             10.0, 0.2, "events in the recording")
    recorded = {m["id"]: m for _, _, m in read_messages(rec, {"/events"}) if m.get("id") in set(ids)}
    assert recorded[end["id"]] == end
    # and the server's own events on Foxglove's /log (foxglove.Log, protobuf: its text is in the bytes)
    wait_for(lambda: any(b"estop: timeline test" in d for d in log_lines(rec))
             and any(b"constraint_end" in d for d in log_lines(rec)), 10.0, 0.2, "server events on /log")

    # the episode against the recorded periods: active at its first and last period, and inactive
    # for the debounce time before and after it (the loop's clock, frame by frame)
    frames = [f for _, f in recorded_frames(rec)]
    t0, t1 = end["t_loop_s"] - end["duration_s"], end["t_loop_s"]
    act = [(f["t"], f["allocation"]["active_constraint"]) for f in frames]
    eps = 1e-6                                      # the frames' times are rounded to the microsecond

    def at(t_s: float) -> bool:
        return next(a for t, a in act if abs(t - t_s) < eps)

    assert at(t0) and at(t1)
    on_s, off_s = OVERLAY["server"]["constraint_min_on_s"], OVERLAY["server"]["constraint_min_off_s"]
    assert t1 - t0 >= on_s
    after = [a for t, a in act if t1 + eps < t <= t1 + off_s - 1e-3]
    before = [a for t, a in act if t0 - off_s + 1e-3 <= t < t0 - eps]
    assert after and before and not any(after) and not any(before)
