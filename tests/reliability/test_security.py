"""Security basics (SECURITY.md): loopback bind, CORS closed, random tokens compared with
``hmac.compare_digest``, the API key (from a file here) and tokens never in the server's log,
request size limits."""

from __future__ import annotations

import base64
import hmac
import json
import secrets
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from websockets.sync.client import connect

import server.auth as auth_mod
from server.auth import ClaimError, ClaimManager
from server.config import load_app_config
from tests.harness import Server, operator_ws, record_figure, ws_send

KEY = "emns-" + secrets.token_urlsafe(24)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tmp = Path(tmp_path_factory.mktemp("security"))
    key_file = tmp / "api.key"
    key_file.write_text(KEY + "\n")
    key_file.chmod(0o600)
    s = Server(tmp, overlay={"server": {"api_key_file": str(key_file)}}, fault_injection=False,
               api_key=KEY, log_level="debug")              # everything logged: the key must still be absent
    try:
        yield s
    finally:
        s.stop()
        s.reap_group()


def listening_addresses(port: int) -> set[str]:
    """Local addresses with a LISTEN socket on ``port`` (IPv4 and IPv6, from /proc/net)."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            addr, p = f[1].rsplit(":", 1)
            if f[3] == "0A" and int(p, 16) == port:
                if len(addr) == 8:
                    out.add(".".join(str(b) for b in reversed(bytes.fromhex(addr))))
                else:
                    out.add(addr)
    return out


def test_default_bind_is_loopback(server: Server) -> None:
    s = load_app_config().server
    assert s.host == "127.0.0.1" and s.viser_host == "127.0.0.1"
    # the server was started without --host: it listens on loopback only
    addrs = listening_addresses(server.port)
    assert addrs == {"127.0.0.1"}, addrs
    assert server.http.get("/api/config").json()["server"]["host"] == "127.0.0.1"
    record_figure("security_bind", listening=sorted(addrs))


def test_cors_closed(server: Server) -> None:
    h = server.http
    pre = h.options("/api/mode", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "PUT",
                                          "Access-Control-Request-Headers": "authorization,content-type"})
    assert "access-control-allow-origin" not in pre.headers, dict(pre.headers)
    assert "access-control-allow-methods" not in pre.headers
    simple = h.get("/api/state", headers={"Origin": "http://evil.example"})
    assert simple.status_code == 200 and "access-control-allow-origin" not in simple.headers
    post = h.post("/api/estop", json={"reason": "cors probe"}, headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in post.headers
    token = server.claim("cors")            # (an e-stop is always allowed: reset it)
    try:
        assert h.post("/api/reset", headers=server.headers(token)).status_code == 200
    finally:
        server.release(token)
    record_figure("security_cors", preflight_status=pre.status_code, allow_origin=None)


def test_tokens_random_and_compared_in_constant_time(monkeypatch: pytest.MonkeyPatch) -> None:
    cm = ClaimManager(60.0)
    tokens = []
    for k in range(200):
        c = cm.claim(f"op{k}")
        tokens.append(c.token)
        cm.release(c.token)
    assert len(set(tokens)) == len(tokens)
    raw = [base64.urlsafe_b64decode(t + "=" * (-len(t) % 4)) for t in tokens]
    assert min(len(r) for r in raw) * 8 >= 128
    # every bit position takes both values across the tokens (no constant bytes, no counter)
    bits = [[(r[i // 8] >> (i % 8)) & 1 for r in raw] for i in range(len(raw[0]) * 8)]
    assert all(0 < sum(b) < len(b) for b in bits)
    # comparisons go through hmac.compare_digest (observed, not timed)
    calls: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(auth_mod.hmac, "compare_digest", spy)
    c = cm.claim("alice")
    near = [c.token[:-1] + ("A" if c.token[-1] != "A" else "B"), c.token[:-1], c.token + "x", c.token.swapcase(), ""]
    for bad in near:
        with pytest.raises(ClaimError) as e:
            cm.verify(bad)
        assert e.value.status == 403
    assert cm.verify(c.token) is c
    assert len(calls) == len(near) + 1 and all(b == c.token.encode() for _, b in calls)
    calls.clear()
    keyed = ClaimManager(60.0, api_key="k3y")
    with pytest.raises(ClaimError):
        keyed.claim("x", api_key="k3z")
    assert calls == [(b"k3z", b"k3y")]
    record_figure("security_tokens", tokens=len(tokens), token_bits=len(raw[0]) * 8,
                  compare_digest_calls_for_6_verifies=len(near) + 1)


def test_api_key_and_token_never_logged(server: Server) -> None:
    h = server.http
    r = h.post("/api/operator/claim", json={"name": "nokey"})
    assert r.status_code == 401 and KEY not in r.text
    wrong = KEY[:-1] + ("A" if KEY[-1] != "A" else "B")   # a key one character off (never the key itself)
    r = h.post("/api/operator/claim", json={"name": "wrong"}, headers={"X-API-Key": wrong})
    assert r.status_code == 403 and KEY not in r.text
    r = h.post("/api/trials", json={"name": "nokey", "duration_s": 0.5})
    assert r.status_code == 401
    token = server.claim("keyed")
    try:
        op = operator_ws(server, token)                       # token in the query string, as the web console does
        assert ws_send(op, {"type": "command", "seq": 3, "enable": False})["ok"]
        op.close()
        w = connect(f"{server.ws}/ws/operator", open_timeout=10)
        w.send(json.dumps({"type": "auth", "token": token}))
        assert json.loads(w.recv(timeout=5))["type"] == "hello"
        w.close()
        assert h.put("/api/mode", json={"mode": "idle"}, headers=server.headers(token)).status_code == 200
    finally:
        server.release(token)
    cfg = h.get("/api/config").text
    assert KEY not in cfg
    log = server.log_path.read_text(errors="replace")
    assert "DEBUG" in log or "INFO" in log, "the server logged nothing: the check would be empty"
    assert KEY not in log
    assert token not in log, [ln for ln in log.splitlines() if token in ln][:2]
    assert "token=***" in log                                 # the query string was logged, redacted
    record_figure("security_secrets_in_log", log_bytes=len(log), key_in_log=False, token_in_log=False,
                  redacted_lines=log.count("token=***"))


def test_request_size_limits(server: Server) -> None:
    h = server.http
    token = server.claim("limits")
    hd = {**server.headers(token), "content-type": "application/json"}
    limit = server.overlay.get("server", {}).get("max_body_bytes", 65536)
    ref0 = server.state()["ref"]
    try:
        big = b'{"alpha_deg": 1, "beta_deg": 0, "pad": "' + b"x" * (limit + 10) + b'"}'
        r = h.put("/api/setpoint", content=big, headers=hd)
        assert r.status_code == 413 and "limit" in r.json()["detail"]

        def chunks() -> Iterator[bytes]:                      # no Content-Length: chunked, checked while streaming
            yield b'{"alpha_deg": 1, "beta_deg": 0, "pad": "'
            for _ in range(limit // 4096 + 2):
                yield b"x" * 4096
            yield b'"}'

        r = h.put("/api/setpoint", content=chunks(), headers=hd)
        assert r.status_code == 413, r.text
        r = h.put("/api/setpoint", content=b"[" * (limit - 100), headers=hd)
        assert r.status_code == 400 and "deeply" in r.json()["detail"]       # was a 500 (RecursionError)
        r = h.put("/api/setpoint", content=b"alpha=1", headers={**server.headers(token),
                                                                "content-type": "application/x-www-form-urlencoded"})
        assert r.status_code == 415
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:   # httpx refuses to send it
            sock.sendall(b"PUT /api/setpoint HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                         b"Authorization: Bearer " + token.encode() + b"\r\nContent-Length: abc\r\n\r\n{}")
            status_line = sock.recv(4096).split(b"\r\n", 1)[0]
        assert b" 400 " in status_line, status_line
        assert server.state()["ref"] == ref0                  # none of them reached the loop
        assert server.health()["loop"]["alive"]
    finally:
        server.release(token)
    record_figure("security_size_limits", max_body_bytes=limit, over_limit=413, chunked_over_limit=413,
                  deep_nesting=400, wrong_content_type=415)
