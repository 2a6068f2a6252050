"""Browser-test fixtures: a real ``emns serve`` on the digital twin (subprocess, free ports on
127.0.0.1) and Debian's Chromium driven by Playwright, with a scripted virtual gamepad.

Every page fails its test on a ``console.error`` or an uncaught page error.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "tests" / "_artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]

# The virtual gamepad: navigator.getGamepads() returns a "standard" pad whose axes and buttons the
# test sets through window.__pad; __padConnect()/__padDisconnect() dispatch the window events.
# Every message the page sends on /ws/operator is logged with its send time (window.__opLog).
INIT_SCRIPT = """
(() => {
  const pad = { connected: false, axes: [0, 0, 0, 0], buttons: new Array(17).fill(0), ts: 0 };
  window.__pad = pad;
  const snapshot = () => ({
    id: "Virtual test pad (STANDARD GAMEPAD Vendor: 0000 Product: 0000)", index: 0, connected: pad.connected,
    mapping: "standard", timestamp: performance.now(), axes: pad.axes.slice(),
    buttons: pad.buttons.map((v) => ({ pressed: v > 0.5, touched: v > 0, value: v })),
    vibrationActuator: null,
  });
  navigator.getGamepads = () => [pad.connected ? snapshot() : null, null, null, null];
  const fire = (type) => {
    const ev = new Event(type);
    Object.defineProperty(ev, "gamepad", { value: snapshot() });
    window.dispatchEvent(ev);
  };
  window.__padConnect = () => { pad.connected = true; fire("gamepadconnected"); };
  window.__padDisconnect = () => { pad.connected = false; fire("gamepaddisconnected"); };
  window.__opLog = [];
  window.__opLogOn = true;   // the heap test turns it off: its entries would count as growth
  const send = WebSocket.prototype.send;
  WebSocket.prototype.send = function (data) {
    if (window.__opLogOn && String(this.url).includes("/ws/operator")) {
      try { window.__opLog.push({ t: performance.now(), msg: JSON.parse(data) }); } catch (e) { /* not JSON */ }
      if (window.__opLog.length > 5000) window.__opLog.splice(0, 2500);
    }
    return send.call(this, data);
  };
  // the software-rendered 3D view costs CPU; the test that checks it turns it back on
  if (!localStorage.getItem("emns.view3d")) localStorage.setItem("emns.view3d", "off");
})();
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    url: str
    viser_port: int
    proc: subprocess.Popen
    log_path: Path

    def get(self, path: str) -> dict:
        with urllib.request.urlopen(self.url + path, timeout=5) as r:
            return json.loads(r.read())

    def post(self, path: str, body: dict | None = None, token: str | None = None) -> dict:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method="POST")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if token:
            req.add_header("Authorization", f"Bearer {token}")
        with urllib.request.urlopen(req, timeout=5) as r:
            return json.loads(r.read() or b"{}")

    def state(self) -> dict:
        return self.get("/api/state")

    def wait_state(self, pred, timeout_s: float = 5.0, what: str = "condition") -> dict:
        t_end = time.monotonic() + timeout_s
        last: dict = {}
        while time.monotonic() < t_end:
            try:
                last = self.state()
                if pred(last):
                    return last
            except (urllib.error.URLError, OSError, ValueError):
                pass
            time.sleep(0.02)
        keys = ("state", "mode", "owner", "faults", "hold_reason", "torque", "operator")
        raise AssertionError(f"server never reached {what}; last frame: "
                             f"{json.dumps({k: last.get(k) for k in keys})[:800]}")


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``emns serve`` on the twin: ideal pose source (no image pipeline: leaves the CPU to the
    browser), fault injection allowed (test-only endpoint), viser on its own free port."""
    tmp = tmp_path_factory.mktemp("emns_serve")
    port, viser_port = free_port(), free_port()
    overlay = tmp / "overlay.yaml"
    overlay.write_text(
        "loop:\n  pose_source: twin_pose\n"
        "server:\n  allow_fault_injection: true\n  record_live: false\n"
        # The browser tests share two cores with Chromium (and, in CI, other suites): loop timing
        # faults are not what they test (tests/control and tests/server do), so overruns, stalls
        # and the amplifier watchdog are made tolerant of a loaded machine here.
        "safety:\n  overrun_fault_count: 101\n  stall_fault_periods: 100.0\n"
        "twin:\n  amplifier:\n    watchdog_ms: 2000.0\n"
        # ideal poses need no filtering; it also leaves more of the CPU to the browser
        "estimator:\n  enabled: false\n"
    )
    log_path = tmp / "serve.log"
    exe = Path(sys.executable).with_name("emns")
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "server.cli"]),
           "serve", "--config", str(overlay), "--port", str(port), "--viser-port", str(viser_port),
           "--record-dir", str(tmp / "runs")]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, cwd=tmp, stdout=log, stderr=subprocess.STDOUT, env=env)
    srv = Server(f"http://127.0.0.1:{port}", viser_port, proc, log_path)
    try:
        t_end = time.monotonic() + 90
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"emns serve exited ({proc.returncode}):\n{log_path.read_text()[-3000:]}")
            try:
                h = srv.get("/api/health")
                if h.get("loop", {}).get("alive") and srv.get("/api/state").get("seq", 0) > 0:
                    break
            except (urllib.error.URLError, OSError, ValueError):
                pass
            if time.monotonic() > t_end:
                raise RuntimeError(f"emns serve did not come up:\n{log_path.read_text()[-3000:]}")
            time.sleep(0.25)
        yield srv
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.fixture(scope="session")
def browser() -> Iterator:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@dataclass
class Console:
    """A console page plus the errors it logged."""

    page: object
    server: Server
    errors: list[str] = field(default_factory=list)

    def token(self) -> str | None:
        return self.page.evaluate("sessionStorage.getItem('emns.token')")

    def claim(self) -> str:
        self.page.get_by_role("button", name="Claim").click()
        self.page.wait_for_function("sessionStorage.getItem('emns.token') !== null")
        self.page.wait_for_function("document.getElementById('btn-release').disabled === false")
        return self.token()

    def op_log(self, since_ms: float = 0.0) -> list[dict]:
        return self.page.evaluate(f"window.__opLog.filter((e) => e.t >= {since_ms})")

    def now_ms(self) -> float:
        return self.page.evaluate("performance.now()")

    def screenshot(self, name: str) -> Path:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        path = ARTIFACTS / f"{name}.png"
        self.page.screenshot(path=str(path))
        return path


def _cleanup(server: Server, token: str | None) -> None:
    """Leave the server as the next test expects it: no claim, no latched E-STOP/fault."""
    if token:
        with contextlib.suppress(urllib.error.URLError, OSError):
            f = server.state()
            if f.get("state") in ("estop", "fault"):
                server.post("/api/reset", token=token)
        with contextlib.suppress(urllib.error.URLError, OSError):
            server.post("/api/operator/release", token=token)


def open_console(browser, server: Server, width: int = 1920, height: int = 1080,
                 storage: dict[str, str] | None = None) -> tuple[object, Console]:
    ctx = browser.new_context(viewport={"width": width, "height": height})
    ctx.add_init_script(INIT_SCRIPT)
    if storage:
        ctx.add_init_script("".join(f"localStorage.setItem({json.dumps(k)}, {json.dumps(v)});"
                                    for k, v in storage.items()))
    page = ctx.new_page()
    con = Console(page, server)
    page.on("console", lambda m: con.errors.append(f"console.error: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: con.errors.append(f"pageerror: {e}"))
    page.goto(server.url + "/")
    page.wait_for_function("window.__emns !== undefined && window.__emns.frames > 5", timeout=20000)
    return ctx, con


@pytest.fixture
def console(browser, server: Server) -> Iterator[Console]:
    ctx, con = open_console(browser, server)
    try:
        yield con
    finally:
        token = None
        with contextlib.suppress(Exception):
            token = con.token()
        ctx.close()
        _cleanup(server, token)
    assert not con.errors, "\n".join(con.errors)
