"""WebSocket abuse of a running ``emns serve``: hostile messages, huge frames, floods, connection churn.

What must hold: the server stays up and answers every bad message with an error (or closes the
connection for a frame above ``ws_max_size``), the operator's commands keep being acked with
their ``seq`` during and after, nothing reaches the loop (reference, mode and owner unchanged),
the loop keeps running (periods advance: a blocked loop would not), and the server's resources
come back (telemetry clients, open file descriptors, threads; RSS within a stated tolerance).
Timing figures (ack latency, period errors, overruns) are printed, not asserted.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.harness import Driver, Server, Telemetry, abrupt_close, operator_ws, record_figure, wait_for, ws_send

MAX_FRAME = 65536          # server.max_body_bytes, passed to uvicorn as ws_max_size
FLOOD_N = 5000
FLOOD_BUDGET_S = 5.0
CHURN_HELD = 200
CHURN_CYCLES = 200
# RSS tolerance after 400 connections have come and gone (CPython keeps freed arenas): 40 MB
RSS_TOLERANCE_KB = 40_000
FD_TOLERANCE = 8
# a connection's opening handshake: not what is tested (a churn handshake took > 15 s at load 40)
CONNECT_TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(Path(tmp_path_factory.mktemp("wsabuse")), overlay={"server": {"claim_timeout_s": 60.0}},
               fault_injection=False, log_level="warning")
    try:
        yield s
    finally:
        s.stop()
        s.reap_group()


def loop_window(h0: dict, h1: dict, wall_s: float) -> dict:
    """Loop figures between two /api/health readings: periods run vs nominal, overruns, skipped."""
    a, b = h0["loop"]["stats"], h1["loop"]["stats"]
    periods = b["periods"] - a["periods"]
    return {"periods": periods, "nominal": round(wall_s * 100), "overruns": b["overruns"] - a["overruns"],
            "skipped": b["skipped_periods"] - a["skipped_periods"],
            "period_error_p99_ms": b["period_error_ms"]["p99"], "compute_p99_ms": b["compute_ms"]["p99"]}


def closed_code(ws, timeout_s: float = 5.0) -> int | None:
    """Read until the server closes the connection; its close code (None if it stayed open)."""
    t_end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < t_end:
            ws.recv(timeout=max(0.05, t_end - time.monotonic()))
    except ConnectionClosed as exc:
        return exc.rcvd.code if exc.rcvd is not None else 1006
    except TimeoutError:
        return None
    return None


HOSTILE = [
    "not json", "", "   ", "[1, 2]", '"a string"', "42", "null", "true",
    '{"type": "credit", "n": NaN}', '{"type": "credit", "n": Infinity}', '{"type": "credit", "n": -Infinity}',
    '{"type": "credit", "n": 1e999}', '{"type": "credit", "n": "5"}', '{"type": "credit", "n": 2.5}',
    '{"type": "credit", "n": true}', '{"type": "credit", "n": -1}', '{"type": "credit", "n": 99999999999}',
    '{"type": "ack", "seq": NaN}',
    '{"type": "setpoint", "alpha_deg": NaN, "beta_deg": 0}', '{"type": "setpoint", "alpha_deg": 1e999, "beta_deg": 0}',
    '{"type": "setpoint", "alpha_deg": 500, "beta_deg": 0}', '{"type": "setpoint", "alpha_deg": [1], "beta_deg": 0}',
    '{"type": "command", "enable": true, "torque_body_nm": [Infinity, 0]}',
    '{"type": "command", "enable": "maybe", "torque_norm": [0.5, 0]}',
    '{"type": "command", "enable": true, "torque_norm": [5.0, 0]}',
    '{"type": "mode", "mode": "warp"}', '{"type": "mode", "mode": "manual", "seq": -3}',
    '{"type": "claim", "owner": "trial"}', '{"type": "auth", "token": "x"}', '{"type": "reset", "extra": 1}',
    '{"type": {"nested": true}}', "[" * 20000, '{"a":' * 5000 + "1" + "}" * 5000,
    "\ud800 lone surrogate".encode("utf-8", "surrogatepass").decode("utf-8", "replace"),
    '{"type": "setpoint", "alpha_deg": 1, "beta_deg": 0, "pad": "' + "x" * 60000 + '"}',
]
BINARY = [b"\x00\xff\xfe\xfd", b"\x89PNG\r\n\x1a\n" + bytes(range(256)), b'{"type": "credit", "n": 4}']


def test_hostile_messages_are_answered_and_change_nothing(server: Server) -> None:
    s = server
    token = s.claim("hostile")
    try:
        op = operator_ws(s, token)
        assert ws_send(op, {"type": "setpoint", "alpha_deg": 2.5, "beta_deg": -1.0, "seq": 1})["ok"]
        ref0 = s.wait_state(lambda f: abs(f["ref"]["alpha_deg"] - 2.5) < 1e-6)["ref"]
        tele = connect(f"{s.ws}/ws/telemetry?credit=1", open_timeout=10)
        assert json.loads(tele.recv(timeout=5))["type"] == "telemetry"
        n_answered = 0
        for j in HOSTILE:
            r = ws_send(op, j)
            assert r["type"] == "ack" and r["ok"] is False and r["error"], (j[:60], r)
            tele.send(j)
            t = json.loads(tele.recv(timeout=5))
            assert t["type"] == "error" and t["error"], (j[:60], t)
            n_answered += 2
        for b in BINARY:
            op.send(b)
            assert "binary" in json.loads(op.recv(timeout=5))["error"]
            tele.send(b)
            assert "binary" in json.loads(tele.recv(timeout=5))["error"]
            n_answered += 2
        # both connections still work: a command is acked with its seq, credit brings a frame
        ack = ws_send(op, {"type": "command", "seq": 4242, "enable": False})
        assert ack["ok"] and ack["seq"] == 4242, ack
        tele.send(json.dumps({"type": "credit", "n": 1}))
        assert json.loads(tele.recv(timeout=5))["type"] == "telemetry"
        time.sleep(0.1)
        f = s.state()
        assert f["ref"] == ref0 and f["owner"] == "operator" and f["mode"] == "idle"
        # authentication phase: binary, junk or a wrong token close with 4401/4403; silence times out
        codes = {}
        for name, first in (("binary", b"\x00\x01"), ("junk", "{{{"), ("nan", '{"type":"auth","token":NaN}'),
                            ("wrong_token", json.dumps({"type": "auth", "token": "A" * 43}))):
            w = connect(f"{s.ws}/ws/operator", open_timeout=10)
            w.send(first)
            codes[name] = closed_code(w)
        assert codes["binary"] == codes["junk"] == codes["nan"] == 4401, codes
        assert codes["wrong_token"] == 4403, codes
        op.close()
        tele.close()
        assert s.health()["loop"]["alive"] and s.alive()
        record_figure("ws_hostile_messages", answered=n_answered, auth_close_codes=codes)
    finally:
        s.release(token)


def test_frames_above_the_limit_close_the_connection_only(server: Server) -> None:
    s = server
    token = s.claim("huge")
    try:
        results = {}
        for name, url in (("telemetry", f"{s.ws}/ws/telemetry"), ("operator", f"{s.ws}/ws/operator?token={token}")):
            for size in (MAX_FRAME + 1, 4 * MAX_FRAME, 1 << 22):
                w = connect(url, open_timeout=10, max_size=None)
                w.recv(timeout=5)                       # first telemetry frame / hello
                t0 = time.monotonic()
                with contextlib.suppress(ConnectionClosed):
                    w.send("x" * size)
                code = closed_code(w)
                results[f"{name}_{size}"] = (code, round((time.monotonic() - t0) * 1e3, 1))
                # 1009 from the server; for a frame far above the socket buffers the client may be
                # cut mid-send (1006) — either way only that connection is closed
                assert code == 1009 or (size > 4 * MAX_FRAME and code == 1006), (name, size, code)
            bw = connect(url, open_timeout=10, max_size=None)   # binary above the limit too
            bw.recv(timeout=5)
            with contextlib.suppress(ConnectionClosed):
                bw.send(b"\x00" * (MAX_FRAME + 1))
            assert closed_code(bw) == 1009
        # the server is up, the operator's connection works
        op = operator_ws(s, token)
        ack = ws_send(op, {"type": "command", "seq": 77, "enable": False})
        assert ack["ok"] and ack["seq"] == 77
        op.close()
        assert s.health()["loop"]["alive"]
        record_figure("ws_huge_frames", close_code_and_ms=results)
    finally:
        s.release(token)


def _flood(url: str, messages: list[str], out: dict, budget_s: float, finished: Callable[[list[dict]], bool]) -> None:
    """Send every one of ``messages``, paced to spread them over just under ``budget_s`` (bursts
    of 50; a client the machine slows sends them more slowly, but all of them: stopping at the
    budget left a loaded machine's flood 3151 of 5000 short); a reader thread drains the answers
    until ``finished(answers)`` (≤ 60 s)."""
    w = connect(url, open_timeout=10, max_queue=None)
    if "operator" in url:
        w.recv(timeout=5)                     # hello
    answers: list[dict] = []
    done = threading.Event()

    def reader() -> None:
        while not done.is_set():
            try:
                answers.append(json.loads(w.recv(timeout=0.5)))
            except TimeoutError:
                continue
            except Exception:
                return

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    t0 = time.monotonic()
    sent = 0
    rate = len(messages) / budget_s * 1.05          # paced: a sustained flood over (just under) the budget
    for m in messages:
        if sent % 50 == 0:
            time.sleep(max(0.0, t0 + sent / rate - time.monotonic()))
        w.send(m)
        sent += 1
    out["sent"] = sent
    out["send_s"] = round(time.monotonic() - t0, 3)
    t_end = time.monotonic() + 60.0
    while not finished(answers) and time.monotonic() < t_end:
        time.sleep(0.05)
    out["answered_s"] = round(time.monotonic() - t0, 3)
    done.set()
    th.join(2)
    out["answers"] = answers
    w.close()


def test_floods_do_not_starve_the_operator_or_the_loop(server: Server) -> None:
    s = server
    token = s.claim("flood")
    drv = Driver(s, token)
    try:
        assert drv.send({"type": "mode", "mode": "manual"})["ok"]
        drv.start()
        time.sleep(1.5)
        n_before = len(drv.acks)
        lat_before = _ack_latencies(drv.acks)
        h0, t0 = s.health(), time.monotonic()
        op_out: dict = {}
        tele_out: dict = {}
        cmd_msgs = [json.dumps({"type": "command", "seq": 10_000 + k, "enable": True, "torque_norm": [0.0, 0.0]})
                    for k in range(FLOOD_N)]
        junk_msgs = [("{{junk" if k % 3 == 0 else json.dumps({"type": "credit", "n": 1 + k % 5}))
                     for k in range(FLOOD_N)]
        n_junk = sum(1 for m in junk_msgs if m.startswith("{{"))
        last_seq = 10_000 + FLOOD_N - 1
        th = [threading.Thread(target=_flood, args=(
                  f"{s.ws}/ws/operator?token={token}", cmd_msgs, op_out, FLOOD_BUDGET_S,
                  lambda ans: any(a.get("seq") == last_seq for a in ans))),
              threading.Thread(target=_flood, args=(
                  f"{s.ws}/ws/telemetry?credit=1", junk_msgs, tele_out, FLOOD_BUDGET_S,
                  lambda ans: sum(1 for a in ans if a.get("type") == "error") >= n_junk))]
        for t in th:
            t.start()
        for t in th:
            t.join(90)
        wall = time.monotonic() - t0
        h1 = s.health()
        during = drv.acks[n_before:]
        time.sleep(1.0)
        after = drv.acks[n_before + len(during):]
        drv.stop()
        assert not drv.errors, drv.errors
        # the operator's own commands were acked, ok, with their seq, during and after the flood
        assert len(during) >= 10 and len(after) >= 5, (len(during), len(after))
        refused = [a for a in during + after if not (a["type"] == "ack" and a["ok"])]
        assert not refused, refused[:3]
        seqs = [a["seq"] for a in during + after]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        # the flooding connection: newest command wins (/ws/operator acks a command read together with
        # a newer one as superseded and never applies it late; with 256 replies owed it stops reading
        # until the client takes them).  Every ack names a seq that was sent, in order, once; the
        # newest is answered.
        op_acks = [a for a in op_out["answers"] if a.get("type") == "ack"]
        op_seqs = [a["seq"] for a in op_acks]
        assert op_out["sent"] == FLOOD_N and op_acks, op_out["sent"]
        assert op_seqs == sorted(op_seqs) and len(set(op_seqs)) == len(op_seqs)
        assert set(op_seqs) <= set(range(10_000, 10_000 + FLOOD_N))
        assert op_seqs[-1] == last_seq and all(a["ok"] for a in op_acks)
        applied = [a for a in op_acks if not a.get("superseded")]
        assert tele_out["sent"] == FLOOD_N
        tele_errors = [a for a in tele_out["answers"] if a.get("type") == "error"]
        assert len(tele_errors) == n_junk, (len(tele_errors), n_junk)     # every junk message answered
        assert s.alive() and h1["loop"]["alive"]
        win = loop_window(h0, h1, wall)
        assert win["periods"] >= 0.25 * win["nominal"], win        # the loop was not blocked
        lat_during = _ack_latencies(during)
        record_figure("ws_flood", operator_flood_sent=op_out["sent"], operator_flood_send_s=op_out["send_s"],
                      operator_flood_all_acked_s=op_out["answered_s"],
                      operator_flood_acked=len(op_acks), operator_flood_applied=len(applied),
                      operator_flood_superseded=len(op_acks) - len(applied),
                      operator_flood_unanswered=FLOOD_N - len(op_acks),
                      telemetry_flood_sent=tele_out["sent"], telemetry_flood_send_s=tele_out["send_s"],
                      telemetry_flood_errors_answered=len(tele_errors),
                      telemetry_flood_all_answered_s=tele_out["answered_s"],
                      telemetry_flood_frames=sum(1 for a in tele_out["answers"] if a.get("type") == "telemetry"),
                      driver_ack_ms_before=lat_before, driver_ack_ms_during=lat_during,
                      driver_acks_during=len(during), loop=win)
    finally:
        drv.close()
        s.release(token)


def _ack_latencies(acks: list[dict]) -> dict:
    """Round trip of the driver's commands (send → ack), ms."""
    d = np.array([a["_rtt_ms"] for a in acks if "_rtt_ms" in a])
    if d.size == 0:
        return {}
    return {"n": int(d.size), "p50": round(float(np.percentile(d, 50)), 1),
            "p99": round(float(np.percentile(d, 99)), 1), "max": round(float(d.max()), 1)}


def test_connection_churn_returns_resources(server: Server) -> None:
    s = server
    token = s.claim("churn")
    drv = Driver(s, token)
    try:
        drv.start()
        # the baseline is no client: an earlier test's closed connections may still be unregistering
        # (a count read now could include one that leaves later, and the count never came back to it)
        base_clients = 0
        wait_for(lambda: s.health()["clients"]["telemetry"] == base_clients, 20.0,
                 what="the earlier tests' telemetry clients unregistered")
        watchers = [Telemetry(s) for _ in range(3)]
        time.sleep(1.0)
        p0 = s.proc_figures()
        h0, t0 = s.health(), time.monotonic()
        held = []
        for _ in range(CHURN_HELD):
            held.append(connect(f"{s.ws}/ws/telemetry?credit=2", open_timeout=CONNECT_TIMEOUT_S))
        n_peak = wait_for(lambda: (n := s.health()["clients"]["telemetry"]) >= base_clients + 3 + CHURN_HELD and n,
                          20.0, what="all held clients registered")
        p_peak = s.proc_figures()
        for k, w in enumerate(held):
            if k % 2:
                abrupt_close(w)
            else:
                w.close()
        for k in range(CHURN_CYCLES):
            w = connect(f"{s.ws}/ws/telemetry?credit=1", open_timeout=CONNECT_TIMEOUT_S)
            if k % 4 == 0:
                w.recv(timeout=5)
            if k % 2:
                abrupt_close(w)
            else:
                w.close()
        # silent operator connections that never authenticate are closed by the server (5 s)
        silent = [connect(f"{s.ws}/ws/operator", open_timeout=CONNECT_TIMEOUT_S) for _ in range(50)]
        t_silent = time.monotonic()
        silent_codes = [closed_code(w, timeout_s=12.0) for w in silent]
        silent_s = time.monotonic() - t_silent
        assert all(c == 4401 for c in silent_codes), set(silent_codes)
        wait_for(lambda: s.health()["clients"]["telemetry"] == base_clients + 3, 20.0,
                 what="telemetry clients back to the baseline")
        for w in watchers:
            w.close()
        wait_for(lambda: s.health()["clients"]["telemetry"] == base_clients, 10.0, what="watchers unregistered")
        time.sleep(1.0)
        wall = time.monotonic() - t0
        h1 = s.health()
        p1 = s.proc_figures()
        drv.stop()
        assert not drv.errors and drv.acks and all(a["ok"] for a in drv.acks), drv.errors
        assert p1["server_fds"] <= p0["server_fds"] + FD_TOLERANCE, (p0, p1)
        assert p1["server_threads"] <= p0["server_threads"] + 4, (p0, p1)
        assert p1["server_rss_kb"] - p0["server_rss_kb"] <= RSS_TOLERANCE_KB, (p0, p1)
        assert p1["loop_fds"] == p0["loop_fds"], (p0, p1)
        win = loop_window(h0, h1, wall)
        assert win["periods"] >= 0.25 * win["nominal"], win
        frames = [f for w in watchers for f in w.frames]
        record_figure("ws_churn", held=CHURN_HELD, churn_cycles=CHURN_CYCLES, silent_unauth=len(silent),
                      silent_closed_within_s=round(silent_s, 2), peak_clients=n_peak,
                      server_rss_kb=(p0["server_rss_kb"], p_peak["server_rss_kb"], p1["server_rss_kb"]),
                      server_fds=(p0["server_fds"], p_peak["server_fds"], p1["server_fds"]),
                      server_threads=(p0["server_threads"], p1["server_threads"]),
                      loop_rss_kb=(p0["loop_rss_kb"], p1["loop_rss_kb"]), watcher_frames=len(frames),
                      driver_acks=len(drv.acks), loop=win)
    finally:
        drv.close()
        s.release(token)
