"""``/ws/operator`` under a burst and behind a slow loop: every message answered once, acks in
order, newest command wins, pings answered at once, and the loop sees the operator's commands at
the rate they are sent however long its replies take (docs/architecture.md §7.4).

Oracle: the loop's own telemetry in the live recording (every period's ``operator.seq``, state and
command age), not the server's acks.  The slow loop is the ``reply_delay_ms`` fault knob of the
loop process (``server/loop_process.py``): every reply leaves the loop that long after the command
was applied.  A stalled server is a SIGSTOP of its process (the loop process runs on).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from collections.abc import Iterator

import pytest
from websockets.sync.client import connect

from control.recording import read_messages
from tests.harness import Driver, Server, record_figure, recorded_frames, wait_for

SLOW_REPLY_MS = 600.0      # > the 250 ms deadman: one command per round trip lets it lapse
BURST_REPLY_MS = 1000.0    # under loop_call_timeout_s (2 s): the acks come late, not as timeouts


@pytest.fixture
def slow_replies(server: Server) -> Iterator[None]:
    """The caller sets ``reply_delay_ms``; cleared (with every twin knob) afterwards."""
    try:
        yield
    finally:
        server.knobs(clear=True)


def _frames_of_live(server: Server, t_from: float = 0.0, t_to: float = float("inf")) -> list[tuple[float, dict]]:
    """(wall s, frame) of every loop frame the live recording holds in [t_from, t_to], in period order."""
    got = [tf for path in sorted((server.record_dir / "live").glob("*.mcap"))
           for tf in recorded_frames(path, t_from, t_to)]
    return sorted(got, key=lambda tf: tf[1]["seq"])


def _burst(server: Server, ws, seqs: list[int]) -> tuple[list[dict], dict]:
    """Manual mode, then an invalid command, ``seqs`` as one burst and a ping; every reply, and
    the loop's frame once it applied the newest command."""
    assert json.loads(ws.recv(timeout=5))["type"] == "hello"
    ws.send(json.dumps({"type": "mode", "mode": "manual", "seq": 1}))
    assert json.loads(ws.recv(timeout=10))["ok"]
    ws.send(json.dumps({"type": "command", "seq": 99, "enable": True, "advancer_mm_s": 1.0e9}))
    for s in seqs:                                   # a burst, nothing awaited in between
        ws.send(json.dumps({"type": "command", "seq": s, "enable": True, "torque_norm": [0.1, 0.0]}))
    ws.send(json.dumps({"type": "ping", "seq": 7}))
    replies = [json.loads(ws.recv(timeout=30)) for _ in range(len(seqs) + 2)]
    # (before closing: a disconnect submits an explicit zero command with seq 0)
    return replies, server.wait_state(lambda f: f["operator"]["seq"] == seqs[-1], timeout_s=10)


def test_burst_of_commands_newest_wins(server: Server, slow_replies: None) -> None:
    token = server.claim()
    server.knobs(reply_delay_ms=BURST_REPLY_MS)
    ws = connect(f"{server.ws}/ws/operator?token={token}")
    try:
        replies, f = _burst(server, ws, seqs := list(range(100, 250)))
    finally:
        ws.close()
        server.release(token)
    pongs = [i for i, r in enumerate(replies) if r["type"] == "pong"]
    acks = [r for r in replies if r["type"] == "ack"]
    assert len(pongs) == 1 and replies[pongs[0]]["seq"] == 7
    # the ping did not wait behind the commands owed an ack from the slow loop
    first_loop_ack = next(i for i, r in enumerate(replies) if r["seq"] in seqs and not r.get("superseded"))
    assert pongs[0] < first_loop_ack, [(r.get("seq"), r.get("superseded")) for r in replies[:first_loop_ack + 1]]
    assert acks[0]["seq"] == 99 and acks[0]["ok"] is False                # invalid: rejected, not superseded
    assert "advancer_mm_s" in acks[0]["error"]
    assert [a["seq"] for a in acks[1:]] == seqs                            # each once, in order
    assert all(a["ok"] for a in acks[1:]), [a for a in acks if not a["ok"]][:3]
    superseded = {a["seq"] for a in acks if a.get("superseded")}
    assert superseded and seqs[-1] not in superseded                      # the newest always reaches the loop
    assert f["operator"]["enable"] is True

    # no period ever applied a superseded command: read them back from the live recording once it
    # holds the newest (the recorder flushes every 0.5 s)
    def applied() -> set[int] | None:
        seen = set()
        for path in (server.record_dir / "live").glob("*.mcap"):
            for _, _, frame in read_messages(path, {"/telemetry"}):
                seen.add(frame["operator"]["seq"])
        return seen if seqs[-1] in seen else None

    assert not wait_for(applied, 30.0, 0.2, "the newest command in the live recording") & superseded


def test_estop_behind_a_full_window(server: Server, slow_replies: None) -> None:
    """An e-stop behind more commands than the forwarding window holds, all owed acks from a slow
    loop: the loop e-stops, every message is acked once in order, the e-stop's last and ok."""
    token = server.claim("estop-window")
    server.knobs(reply_delay_ms=BURST_REPLY_MS)
    ws = connect(f"{server.ws}/ws/operator?token={token}")
    try:
        assert json.loads(ws.recv(timeout=5))["type"] == "hello"
        ws.send(json.dumps({"type": "mode", "mode": "manual", "seq": 1}))
        assert json.loads(ws.recv(timeout=10))["ok"]
        seqs = list(range(300, 400))
        for s in seqs:
            ws.send(json.dumps({"type": "command", "seq": s, "enable": True, "torque_norm": [0.1, 0.0]}))
        ws.send(json.dumps({"type": "estop", "reason": "test: behind a full window", "seq": 400}))
        f = server.wait_state(lambda f: f["state"] == "estop", timeout_s=10, what="the e-stop applied")
        replies = [json.loads(ws.recv(timeout=30)) for _ in range(len(seqs) + 1)]
    finally:
        ws.close()
        server.knobs(clear=True)
        server.release(token)
    assert [r["seq"] for r in replies] == [*seqs, 400]
    assert replies[-1]["ok"] is True and not replies[-1].get("superseded")
    assert f["state"] == "estop"                 # (the next claim resets it)


def test_slow_loop_replies_do_not_slow_the_commands(server: Server, slow_replies: None) -> None:
    """An operator at 40 Hz behind a loop whose every reply takes 600 ms: the loop still gets
    (nearly) every command, in order, and the deadman holds only if the operator lets go.

    Waiting for each ack before forwarding the next command (the server before this test) let
    through one command per round trip: 1 in ~25 of the sent commands, the deadman lapsing for
    more than half of the periods."""
    token = server.claim("slow-loop")
    drv = Driver(server, token, torque_norm=(0.05, 0.0))
    try:
        assert drv.send({"type": "mode", "mode": "manual"})["ok"]
        server.knobs(reply_delay_ms=SLOW_REPLY_MS)
        drv.start()
        wait_for(lambda: len(drv.acks) >= 20, 30.0, 0.05, "the first acks behind the slow loop")
        t_from = time.time()                   # the pipeline is full: every round trip is 600 ms
        n_from = len(drv.acks)
        wait_for(lambda: len(drv.acks) >= n_from + 120, 60.0, 0.05, "120 more acks")
        t_to = time.time()
        drv.stop()
        assert not drv.errors, drv.errors[:3]             # every ack for the oldest unanswered: in order
        frames = wait_for(lambda: (fr := _frames_of_live(server, t_from, t_to + 5.0)) and
                          fr[-1][0] >= t_to and fr, 30.0, 0.2, "the window in the live recording")
    finally:
        with contextlib.suppress(Exception):
            server.knobs(clear=True)
        drv.close()
        server.release(token)
    win = [f for t, f in frames if t <= t_to and f["operator"]["seq"] > 1000]
    assert len(win) >= 100, len(win)
    op_seqs = [f["operator"]["seq"] for f in win]
    assert op_seqs == sorted(op_seqs)                     # never an older command after a newer one
    sent = op_seqs[-1] - op_seqs[0] + 1                   # the driver numbers its commands 1, 2, 3, ...
    applied = len(set(op_seqs))
    holds = sum(f["state"] == "hold" for f in win)
    superseded = sum(bool(a.get("superseded")) for a in drv.acks[n_from:])
    ages = sorted(f["operator"]["cmd_age_ms"] for f in win)
    record_figure("operator_slow_loop_replies", reply_delay_ms=SLOW_REPLY_MS, frames=len(win),
                  commands_sent=sent, commands_applied=applied, superseded=superseded, hold_frames=holds,
                  cmd_age_ms_p50=round(ages[len(ages) // 2], 1), cmd_age_ms_max=round(ages[-1], 1),
                  window_s=round(t_to - t_from, 2))
    # one command per >= 600 ms round trip: <= 1 in 24 applied, >= 58 % of the periods held (age > 250 ms)
    # (a loaded server reads some commands two or three at a time: only the newest is forwarded)
    assert applied >= 0.25 * sent, (applied, sent)
    assert holds <= 0.4 * len(win), (holds, len(win))         # (a loaded machine's own stalls hold some)


def test_reply_delay_knob_refuses_bad_values(server: Server) -> None:
    for bad in (-1.0, 5001.0, "abc", True):
        r = server.http.post("/api/debug/fault_knobs", json={"set": {"reply_delay_ms": bad}})
        assert r.status_code in (409, 422), (bad, r.text)
    # an unknown knob beside it: refused, the delay not set (the next call answers at once)
    r = server.http.post("/api/debug/fault_knobs", json={"set": {"reply_delay_ms": 4000.0, "no_such_knob": 1}})
    assert r.status_code == 409 and "no_such_knob" in r.json()["detail"], r.text
    t0 = time.monotonic()
    server.knobs(clear=True)
    assert time.monotonic() - t0 < 3.5          # not held back by a 4 s delay (the loop call timeout is 2 s)


def test_server_stall_holds_the_deadman_then_the_newest_command_wins(server: Server) -> None:
    """The server stopped for 1 s while the operator keeps sending at 40 Hz: the loop holds (the
    deadman lapses: its newest command ages, the server's path to it is stalled), and after the
    stall the backlog the server finds is not replayed: its older commands are acked superseded and
    never applied, the loop runs again on the newest, every command acked once, in order."""
    token = server.claim("stall")
    drv = Driver(server, token, torque_norm=(0.05, 0.0))
    try:
        assert drv.send({"type": "mode", "mode": "manual"})["ok"]
        drv.start()
        wait_for(lambda: len(drv.acks) >= 20, 30.0, 0.05, "the first acks")
        t_from = time.time()
        seq_stop = drv.seq
        os.kill(server.pid, signal.SIGSTOP)
        try:
            time.sleep(1.0)         # the fault's length: the driver sends ~40 commands meanwhile
        finally:
            os.kill(server.pid, signal.SIGCONT)
        seq_cont = drv.seq
        wait_for(lambda: any(a["seq"] > seq_cont + 20 for a in drv.acks), 60.0, 0.05, "acks after the stall")
        drv.stop()
        t_to = time.time()
        assert not drv.errors, drv.errors[:3]
        frames = wait_for(lambda: (fr := _frames_of_live(server, t_from, t_to + 5.0)) and fr[-1][0] >= t_to and fr,
                          30.0, 0.2, "the stall in the live recording")
    finally:
        drv.close()
        server.release(token)
    backlog = [a for a in drv.acks if seq_stop < a["seq"] <= seq_cont]
    superseded = {a["seq"] for a in backlog if a.get("superseded")}
    assert len(backlog) == seq_cont - seq_stop and all(a["ok"] for a in backlog)
    assert superseded, "the stall's backlog was forwarded command by command"
    win = [f for t, f in frames if t <= t_to and f["operator"]["seq"] > seq_stop - 20]
    op_seqs = [f["operator"]["seq"] for f in win]
    assert op_seqs == sorted(op_seqs)                                  # never an older command after a newer one
    assert not set(op_seqs) & superseded                               # the backlog's stale commands never applied
    held = [f for f in win if f["state"] == "hold"]
    assert held and max(f["operator"]["cmd_age_ms"] for f in held) > 500.0, "the deadman did not lapse in the stall"
    assert any(f["state"] == "running" and f["operator"]["seq"] > seq_cont for f in win)   # running again after
    record_figure("operator_server_stall", stall_s=1.0, backlog=len(backlog), backlog_superseded=len(superseded),
                  hold_frames_recorded=len(held), max_cmd_age_ms=round(max(f["operator"]["cmd_age_ms"] for f in held)))
