"""Browser-test fixtures: a real ``emns serve`` on the digital twin (``tests/harness.py``) and
Debian's Chromium driven by Playwright, with a scripted virtual gamepad.

Every page fails its test on a ``console.error`` or an uncaught page error.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from tests.harness import ROOT, Server

ARTIFACTS = ROOT / "tests" / "_artifacts"
CHROMIUM = "/usr/bin/chromium"
PAGE_WAIT_S = 30.0     # the session server's wait_state patience (see ``server``)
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
  // a reference 20 ms timer (the console's command period): what the page's event loop delivers
  // on this machine right now, for tests that check the console's own timer-driven rates
  window.__ticks = [];
  window.__probeStart = () => {
    window.__ticks = [];
    window.__probe = setInterval(() => window.__ticks.push(performance.now()), 20);
  };
  window.__probeStop = () => { clearInterval(window.__probe); return window.__ticks; };
  // the software-rendered 3D view costs CPU; the test that checks it turns it back on
  if (!localStorage.getItem("emns.view3d")) localStorage.setItem("emns.view3d", "off");
})();
"""


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``emns serve`` on the twin (``tests/harness.py``): ideal pose source and no estimator (no
    image pipeline or filtering: leaves the CPU to the browser), no live recording, fault
    injection allowed (test-only endpoint), viser on its own free port.  Its ``wait_state`` waits
    ``PAGE_WAIT_S`` by default: what the browser tests check there is the state a page's action
    reaches, not how fast (a page on a loaded machine has held a request for seconds; where the
    timing is the point, the tests measure it on the page's own clock)."""
    s = Server(tmp_path_factory.mktemp("emns_serve"), {"server": {"record_live": False},
                                                       "estimator": {"enabled": False}}, viser=True,
               claim_timeout_s=None, wait_timeout_s=PAGE_WAIT_S)
    try:
        yield s
    finally:
        s.stop()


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
    refused: list[str] = field(default_factory=list)    # the page's requests answered >= 400

    def token(self) -> str | None:
        return self.page.evaluate("sessionStorage.getItem('emns.token')")

    def claim(self) -> str:
        self.page.get_by_role("button", name="Claim").click()
        self.page.wait_for_function("sessionStorage.getItem('emns.token') !== null")
        self.page.wait_for_function("document.getElementById('btn-release').disabled === false")
        return self.token()

    def op_log(self, since_ms: float = 0.0) -> list[dict]:
        return self.page.evaluate(f"window.__opLog.filter((e) => e.t >= {since_ms})")

    def probe_start(self) -> None:
        """Start the page's reference 20 ms timer (``window.__ticks``)."""
        self.page.evaluate("__probeStart()")

    def probe_stop_with_log(self, since_ms: float) -> tuple[list[float], list[dict], float]:
        """Stop the reference timer and read the operator log since ``since_ms`` at one instant of
        the page (two reads would let the timer tick on between them: on a loaded machine one
        ``evaluate`` round trip takes ~1 s); (ticks, log entries, the page's time of the stop, ms)."""
        got = self.page.evaluate(
            f"(() => ({{ ticks: __probeStop(), log: window.__opLog.filter((e) => e.t >= {since_ms}),"
            " now: performance.now() }))()")
        return got["ticks"], got["log"], got["now"]

    def now_ms(self) -> float:
        return self.page.evaluate("performance.now()")

    def screenshot(self, name: str) -> Path:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        path = ARTIFACTS / f"{name}.png"
        # an artefact, not a timing check: a software-rendered 3D view on a loaded machine can take
        # longer than Playwright's default 30 s to capture
        self.page.screenshot(path=str(path), timeout=120_000)
        return path


def _cleanup(server: Server, token: str | None) -> None:
    """Leave the server as the next test expects it: no claim, no latched E-STOP/fault."""
    if token:
        with contextlib.suppress(httpx.HTTPError, OSError):
            f = server.state()
            if f.get("state") in ("estop", "fault"):
                server.post("/api/reset", token=token)
        with contextlib.suppress(httpx.HTTPError, OSError):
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
    # Chromium logs a refused request as "Failed to load resource" without its URL: keep the URLs
    page.on("response", lambda r: con.refused.append(f"{r.request.method} {r.url} -> {r.status}")
            if r.status >= 400 else None)
    page.on("console", lambda m: con.errors.append(f"console.error: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: con.errors.append(f"pageerror: {e}"))
    # the page's load is not under test: at load ~20 on 2 cores it has taken > 30 s (the default)
    page.goto(server.url + "/", timeout=120_000)
    page.wait_for_function("window.__emns !== undefined && window.__emns.frames > 5", timeout=60_000)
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
    assert not con.errors, "\n".join([*con.errors, "refused requests:", *con.refused])
