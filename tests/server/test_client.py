"""The Python client against a real ``emns serve``: claim, mode, set-point, streaming teleop with
the deadman (the Bearer header on /ws/operator), e-stop and reset, trials, telemetry with credit."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

from server.client import EmnsClient, EmnsError, _raise_for
from tests.harness import Server


@pytest.fixture
def emns(server: Server):
    c = EmnsClient(server.url)
    yield c
    if c.token is not None:
        c.release()
    c.close()


def test_reads_and_refusals(emns: EmnsClient) -> None:
    assert emns.health()["loop"]["alive"] is True
    assert "seq" in emns.state()
    with pytest.raises(EmnsError, match="claim"):
        emns.set_mode("attitude")                         # no seat: refused before anything is sent
    emns.claim("client-test")
    with pytest.raises(EmnsError) as exc:
        emns.set_mode("warp")                             # the server's 422 with its message
    assert exc.value.status == 422
    other = EmnsClient(emns.base_url)
    with pytest.raises(EmnsError) as exc:
        other.claim("second")                             # one operator at a time
    assert exc.value.status == 409
    other.close()


def test_teleop_holds_the_deadman_and_lets_go(emns: EmnsClient, server: Server) -> None:
    emns.claim("client-teleop")
    emns.set_mode("manual")
    with emns.teleop(rate_hz=50) as pad:
        pad.hold(torque_norm=(0.4, 0.0))
        f = server.wait_state(lambda f: f["state"] == "running" and abs(f["torque"]["cmd_body_nm"][0]) > 0,
                              timeout_s=10, what="driving with the deadman held")
        assert f["operator"]["enable"] is True
        pad.let_go()
        server.wait_state(lambda f: f["state"] == "hold" and f["torque"]["cmd_body_nm"] == [0.0, 0.0],
                          timeout_s=10, what="hold after letting go")
        seq = pad.send({"type": "mode", "mode": "idle"})
        assert pad.ack(seq)["ok"] is True
        assert pad.error is None
    emns.estop("client test")
    server.wait_state(lambda f: f["state"] == "estop", timeout_s=5, what="e-stop")
    emns.reset()
    server.wait_state(lambda f: f["state"] != "estop", timeout_s=5, what="reset")


def test_telemetry_with_credit_flow(emns: EmnsClient) -> None:
    t0 = time.monotonic()
    frames = list(emns.telemetry(credit=2, max_frames=20, timeout_s=30))
    assert len(frames) == 20
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == 20          # newest wins: increasing, no repeats
    assert time.monotonic() - t0 < 30


def test_batch_trial_submit_wait_and_outputs(emns: EmnsClient, tmp_path: Path) -> None:
    seen: list[tuple[float, str]] = []
    tid = emns.submit_trial({"name": "client_trial", "environment": "water", "duration_s": 3.0,
                             "reference": {"axis": "alpha", "amplitude_deg": 4.0, "frequency_hz": 0.5}})
    rec = emns.wait_trial(tid, timeout_s=300, progress=lambda p, s: seen.append((p, s)))
    assert rec["status"] == "done", rec
    assert "rmse_deg" in rec["metrics"]
    assert seen[-1] == (1.0, "done") or seen[-1][1] == "done"
    png = emns.download(tid, "figure", tmp_path / "fig.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    mcap = emns.download(tid, "recording", tmp_path / "rec.mcap")
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"
    with pytest.raises(EmnsError) as exc:
        emns.trial("no-such-trial")
    assert exc.value.status == 404


@pytest.mark.parametrize(("status", "content", "ctype", "detail"), [
    (404, b'{"detail": "no trial abc"}', "application/json", "no trial abc"),
    (502, b"<html>Bad Gateway</html>", "text/html", "<html>Bad Gateway</html>"),
    (422, b'[{"loc": ["body"]}]', "application/json", '[{"loc": ["body"]}]'),
    (503, b"", "text/plain", "Service Unavailable"),
])
def test_a_refusal_is_an_emns_error_whatever_its_body(status: int, content: bytes, ctype: str,
                                                     detail: str) -> None:
    """A refused download or call raises EmnsError with the server's detail, also when the body is not
    a JSON object (a proxy's HTML page, a list, nothing) -- not a JSON decoding error."""
    r = httpx.Response(status, content=content, headers={"content-type": ctype})
    with pytest.raises(EmnsError) as exc:
        _raise_for(r)
    assert exc.value.status == status and exc.value.detail == detail
