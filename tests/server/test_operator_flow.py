"""``/ws/operator`` under a burst: newest command wins, every message is answered once, in order.

Oracle: the loop's own telemetry (``operator.seq`` of the command each period applied).
"""

from __future__ import annotations

import json

from websockets.sync.client import connect

from tests.harness import Server, wait_for


def test_burst_of_commands_newest_wins(server: Server) -> None:
    token = server.claim()
    ws = connect(f"{server.ws}/ws/operator?token={token}")
    try:
        assert json.loads(ws.recv(timeout=5))["type"] == "hello"
        ws.send(json.dumps({"type": "mode", "mode": "manual", "seq": 1}))
        assert json.loads(ws.recv(timeout=5))["ok"]
        seqs = list(range(100, 160))
        ws.send(json.dumps({"type": "command", "seq": 99, "enable": True, "advancer_mm_s": 1.0e9}))
        for s in seqs:                                   # a burst, nothing awaited in between
            ws.send(json.dumps({"type": "command", "seq": s, "enable": True, "torque_norm": [0.1, 0.0]}))
        ws.send(json.dumps({"type": "ping", "seq": 7}))
        replies = [json.loads(ws.recv(timeout=10)) for _ in range(len(seqs) + 2)]
        # (before closing: a disconnect submits an explicit zero command with seq 0)
        f = server.wait_state(lambda f: f["operator"]["seq"] == seqs[-1])
    finally:
        ws.close()
    assert replies[0]["seq"] == 99 and replies[0]["ok"] is False        # invalid: rejected, not superseded
    acks = replies[1:-1]
    assert [a["seq"] for a in acks] == seqs                               # each once, in order
    assert all(a["type"] == "ack" and a["ok"] for a in acks)
    assert replies[-1]["type"] == "pong" and replies[-1]["seq"] == 7
    superseded = {a["seq"] for a in acks if a.get("superseded")}
    assert superseded and seqs[-1] not in superseded                      # the newest always reaches the loop
    assert f["operator"]["enable"] is True
    server.release(token)
    # no period ever applied a superseded command: read them back from the live recording once it
    # holds the newest (the recorder flushes every 0.5 s: a fixed 1 s wait assumed it flushed on time)
    from control.recording import read_messages

    def applied() -> set[int] | None:
        seen = set()
        for path in (server.record_dir / "live").glob("*.mcap"):
            for _, _, frame in read_messages(path, {"/telemetry"}):
                seen.add(frame["operator"]["seq"])
        return seen if seqs[-1] in seen else None

    assert not wait_for(applied, 30.0, 0.2, "the newest command in the live recording") & superseded
