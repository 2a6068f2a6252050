"""A real ``emns serve`` in a subprocess on random free ports, and small client helpers."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import yaml
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProc:
    """``python -m server.cli serve`` with an overlay; ``url``, ``ws``, ``http``; kill/stop."""

    def __init__(self, tmp: Path, server_overlay: dict | None = None, extra_overlay: dict | None = None,
                 viser: bool = False, record_dir: Path | None = None) -> None:
        self.tmp = tmp
        tmp.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.viser_port = free_port()
        self.record_dir = record_dir or tmp / "rec"
        ov = {"server": {"allow_fault_injection": True, "claim_timeout_s": 5.0, "viser_enabled": viser,
                         **(server_overlay or {})}}
        # the twin's pose sensor (no image rendering/tracking) keeps the loop light on small CI machines
        ov["loop"] = {"pose_source": "twin_pose"}
        # these tests check the server's paths, not loop timing (that is the load benchmark's job): on a
        # loaded 2-core machine a few overruns must not latch a fault in the middle of a test
        # (a 100+ ms scheduling gap of this VM also ages the pose past the 100 ms pose-loss limit; the
        # pose-loss path itself is asserted with a dropped camera, here and in tests/control)
        ov["safety"] = {"overrun_fault_count": 100, "stall_fault_periods": 50.0, "pose_loss_ms": 400.0}
        ov["twin"] = {"amplifier": {"watchdog_ms": 500.0}}
        ov.update(extra_overlay or {})
        self.overlay = tmp / "overlay.yaml"
        self.overlay.write_text(yaml.safe_dump(ov))
        self.log = open(tmp / "server.log", "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--config", str(self.overlay), "--port", str(self.port),
             "--viser-port", str(self.viser_port), "--record-dir", str(self.record_dir)],
            cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws = f"ws://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.url, timeout=10.0)
        self._wait_up()

    def _wait_up(self, timeout_s: float = 120.0) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited ({self.proc.returncode}):\n{self.read_log()}")
            try:
                r = self.http.get("/api/health")
                up = r.status_code == 200 and r.json()["loop"]["alive"]
                if up and self.http.get("/api/state").status_code == 200:
                    time.sleep(1.0)          # let the loop's start-up transient pass, then start clean
                    self.release(self.claim("fixture"))
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server did not come up:\n{self.read_log()}")

    def read_log(self) -> str:
        return (self.tmp / "server.log").read_text(errors="replace")[-4000:]

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self.http.close()
        self.log.close()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.http.close()
        self.log.close()

    # helpers
    def claim(self, name: str = "tester", clear_faults: bool = True) -> str:
        r = self.http.post("/api/operator/claim", json={"name": name})
        assert r.status_code == 200, r.text
        token = r.json()["token"]
        if clear_faults and self.state()["state"] in ("fault", "estop"):
            # e.g. the start-up transient of a loaded machine; reset needs the token
            assert self.http.post("/api/reset", headers=auth(token)).status_code == 200
            self.wait_state(lambda f: f["state"] not in ("fault", "estop"))
        return token

    def release(self, token: str) -> None:
        self.http.post("/api/operator/release", headers=auth(token))

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def wait_state(self, pred, timeout_s: float = 5.0) -> dict:
        t_end = time.monotonic() + timeout_s
        f = self.state()
        while time.monotonic() < t_end:
            if pred(f):
                return f
            time.sleep(0.02)
            f = self.state()
        raise AssertionError(f"condition not met within {timeout_s} s; last frame: {json.dumps(f)[:1500]}")


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProc]:
    s = ServerProc(tmp_path_factory.mktemp("srv"))
    try:
        yield s
    finally:
        s.stop()


class Telemetry:
    """A /ws/telemetry client that acks every frame and keeps them all (its own thread)."""

    def __init__(self, server: ServerProc, credit: int = 4) -> None:
        self.ws = connect(f"{server.ws}/ws/telemetry?credit={credit}")
        self.frames: list[dict] = []
        self.recv_t: list[float] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:
                return
            f = json.loads(raw)
            if f.get("type") == "telemetry":
                self.frames.append(f)
                self.recv_t.append(time.time())
                self.ws.send(json.dumps({"type": "ack", "seq": f["seq"]}))

    def since(self, t_wall: float) -> list[dict]:
        return [f for f in self.frames if f["loop_wall_t"] >= t_wall]

    def close(self) -> None:
        self._stop.set()
        self.ws.close()
        self._t.join(2)
