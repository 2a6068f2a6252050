"""The operator console in Chromium against a real ``emns serve`` on the twin (docs/architecture.md §6, §7.3–§7.5).

The oracle for the teleoperation tests is the contract itself: the radial deadzone and scaling of
§7.5 computed here in Python from the stick position, compared with the torque the server's
loop reports (``/api/state`` → ``torque.cmd_body_nm``); the timing of the zero on release is
read from the messages the page actually put on the ``/ws/operator`` socket.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from tests.web.conftest import Console, Server, open_console

pytestmark = pytest.mark.browser

DEADZONE = 0.12          # the console's default radial deadzone
COMMAND_PERIOD_MS = 20.0  # the console sends at 50 Hz while enabled
# a batch trial's worker start-up and run, not under test here (> 90 s at load 30 on 2 cores)
BATCH_TRIAL_MS = 300_000


def expected_torque(max_nm: float, lx: float, ly: float, dz: float = DEADZONE, sens: float = 1.0) -> list[float]:
    """§7.5: left stick → (τx, τy); the stick's y axis is down-positive, up = +τy; radial deadzone."""
    x, y = lx, -ly
    r = math.hypot(x, y)
    if r <= dz:
        return [0.0, 0.0]
    s = min(1.0, (r - dz) / (1 - dz)) * sens
    return [x / r * s * max_nm, y / r * s * max_nm]


def max_torque(server: Server) -> float:
    return float(server.get("/api/config")["controllers"]["manual"]["max_torque_nm"])


def close(a: list[float], b: list[float], tol: float = 2e-12) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def commands(log: list[dict]) -> list[dict]:
    return [e for e in log if e["msg"].get("type") == "command"]


def enter_manual(con: Console) -> None:
    con.claim()
    con.page.get_by_role("radio", name="Manual").check()
    con.server.wait_state(lambda f: f["mode"] == "manual", what="mode manual")


def hold(con: Console, lx: float, ly: float, ry: float = 0.0) -> None:
    con.page.evaluate(f"__pad.axes = [{lx}, {ly}, 0, {ry}]; __pad.buttons[5] = 1")


def test_gamepad_torque_release_zero(console: Console, server: Server) -> None:
    page = console.page
    tmax = max_torque(server)
    enter_manual(console)
    page.evaluate("__padConnect()")
    page.wait_for_function("document.getElementById('pad-status').textContent.includes('standard')")
    lx, ly = 0.6, -0.3   # right and up
    want = expected_torque(tmax, lx, ly)
    hold(console, lx, ly)
    f = server.wait_state(lambda f: f["state"] == "running" and close(f["torque"]["cmd_body_nm"], want),
                          what=f"torque {want}")
    assert f["operator"]["enable"] is True
    assert f["torque"]["cmd_body_nm"][0] > 0 and f["torque"]["cmd_body_nm"][1] > 0   # right → +τx, up → +τy
    page.wait_for_function("document.getElementById('deadman').textContent === 'enabled'")
    shown = float(page.locator("#tx-sent").text_content())
    assert abs(shown - want[0] * 1e6) < 0.006

    # command rate while held, beside a reference 20 ms timer of the same page: where the page's
    # event loop delivers ≥ 40 Hz the console must send ≥ 30 Hz; on a machine too loaded for that
    # it must still send on (nearly) every tick its timer gets
    console.probe_start()
    t0 = console.now_ms()
    time.sleep(1.0)
    ticks, log, _ = console.probe_stop_with_log(t0)
    held, ticks = commands(log), [t for t in ticks if t >= t0]
    rate_hz = len(held) / ((held[-1]["t"] - held[0]["t"]) / 1e3) if len(held) > 1 else 0.0
    ref_hz = len(ticks) / ((ticks[-1] - ticks[0]) / 1e3) if len(ticks) > 1 else 0.0
    print(f"\n[web] operator command rate while the deadman is held: {rate_hz:.1f} Hz"
          f" (the page's reference 20 ms timer: {ref_hz:.1f} Hz)")
    if ref_hz >= 40.0:
        assert rate_hz >= 30.0
    else:
        assert len(held) >= 0.8 * len(ticks) - 1, (len(held), len(ticks))
    assert all(e["msg"]["enable"] is True for e in held)

    # release → an explicit zero within two command periods (as long as the page's timer really
    # gets to run every 20 ms; else within two of its longest gaps), then silence
    console.probe_start()
    t_rel = page.evaluate("(() => { const t = performance.now(); __pad.buttons[5] = 0; return t; })()")
    server.wait_state(lambda f: f["torque"]["cmd_body_nm"] == [0.0, 0.0] and f["operator"]["enable"] is False,
                      what="zero torque after release")   # the page's timing is graded below
    time.sleep(0.3)
    ticks, log, t_end = console.probe_stop_with_log(t_rel)
    after = commands(log)
    assert len(after) == 1, f"expected exactly one (zero) command after release, got {after}"
    z = after[0]
    assert z["msg"]["enable"] is False and z["msg"]["torque_body_nm"] == [0, 0] and z["msg"]["advancer_mm_s"] == 0
    dt_ms = z["t"] - t_rel
    # the page's longest stall from the release to the zero: gaps between the release, the
    # reference ticks up to the zero and the first tick after it (or the end of the probe)
    later = [t for t in ticks if t > z["t"]]
    span = [t_rel, *[t for t in ticks if t_rel < t <= z["t"]], later[0] if later else t_end]
    period_ms = max(COMMAND_PERIOD_MS, float(np.diff(span).max()))
    print(f"[web] release → zero command sent after {dt_ms:.1f} ms (command period {COMMAND_PERIOD_MS:.0f} ms;"
          f" longest reference-timer gap {period_ms:.0f} ms)")
    assert dt_ms <= 2 * period_ms
    assert server.state()["state"] == "hold"   # manual, deadman released


def test_gamepad_disconnect_zeroes(console: Console, server: Server) -> None:
    page = console.page
    tmax = max_torque(server)
    enter_manual(console)
    page.evaluate("__padConnect()")
    want = expected_torque(tmax, -0.5, 0.5)   # left and down
    hold(console, -0.5, 0.5)
    server.wait_state(lambda f: close(f["torque"]["cmd_body_nm"], want), what=f"torque {want}")
    t_disc = page.evaluate("(() => { const t = performance.now(); __padDisconnect(); return t; })()")
    server.wait_state(lambda f: f["torque"]["cmd_body_nm"] == [0.0, 0.0] and f["operator"]["enable"] is False,
                      what="zero torque after pad disconnect")
    time.sleep(0.2)
    after = commands(console.op_log(t_disc))
    assert len(after) == 1 and after[0]["msg"]["enable"] is False, after
    assert after[0]["t"] - t_disc <= COMMAND_PERIOD_MS
    page.wait_for_function("document.getElementById('pad-status').textContent.includes('keyboard')")


def test_hidden_tab_sends_zero_once_then_nothing(console: Console, server: Server) -> None:
    page = console.page
    enter_manual(console)
    page.evaluate("__padConnect()")
    hold(console, 0.0, -0.8)
    server.wait_state(lambda f: f["torque"]["cmd_body_nm"][1] > 0, what="torque up")
    t_hide = page.evaluate("""(() => {
        const t = performance.now();
        Object.defineProperty(document, 'hidden', { value: true, configurable: true });
        Object.defineProperty(document, 'visibilityState', { value: 'hidden', configurable: true });
        document.dispatchEvent(new Event('visibilitychange'));
        return t;
    })()""")
    server.wait_state(lambda f: f["torque"]["cmd_body_nm"] == [0.0, 0.0], what="zero when hidden")
    time.sleep(0.5)   # the deadman button is still held on the pad
    after = console.op_log(t_hide)
    assert len(after) == 1 and after[0]["msg"]["type"] == "command" and after[0]["msg"]["enable"] is False, after
    # visible again: driving resumes while the button is held
    page.evaluate("""(() => {
        Object.defineProperty(document, 'hidden', { value: false, configurable: true });
        Object.defineProperty(document, 'visibilityState', { value: 'visible', configurable: true });
        document.dispatchEvent(new Event('visibilitychange'));
    })()""")
    server.wait_state(lambda f: f["torque"]["cmd_body_nm"][1] > 0, what="torque after visible again")


def test_keyboard_fallback(console: Console, server: Server) -> None:
    page = console.page
    tmax = max_torque(server)
    enter_manual(console)
    page.locator("body").click(position={"x": 5, "y": 900})   # focus the page, not a control
    page.keyboard.down("Shift")
    page.keyboard.down("KeyD")
    page.keyboard.down("KeyR")
    # D and R go down one after the other: a command may carry D alone; wait for the one with both
    server.wait_state(lambda f: close(f["torque"]["cmd_body_nm"], [tmax, 0.0]) and f["advancer"]["cmd_mm_s"] > 0,
                      what="keyboard τx = max and the advancer forward")
    page.keyboard.up("KeyD")
    page.keyboard.down("KeyW")
    server.wait_state(lambda f: close(f["torque"]["cmd_body_nm"], [0.0, tmax]), what="keyboard τy = max")
    page.keyboard.up("Shift")
    server.wait_state(lambda f: f["torque"]["cmd_body_nm"] == [0.0, 0.0] and f["advancer"]["cmd_mm_s"] == 0.0,
                      what="zero after Shift released")
    page.keyboard.up("KeyW")
    page.keyboard.up("KeyR")


def test_estop_button_space_and_pad(console: Console, server: Server) -> None:
    page = console.page
    enter_manual(console)
    page.evaluate("__padConnect()")
    hold(console, 0.7, 0.0)
    server.wait_state(lambda f: f["state"] == "running" and max(map(abs, f["currents"]["cmd"])) > 0,
                      what="running with currents")
    page.get_by_role("button", name="E-STOP").click()
    f = server.wait_state(lambda f: f["state"] == "estop", what="estop (button)")
    server.wait_state(lambda f: f["currents"]["cmd"] == [0.0, 0.0, 0.0], what="currents zero")
    assert any(x["code"] == "estop" for x in f["faults"])
    page.wait_for_function("document.getElementById('state').classList.contains('state-estop')")
    page.wait_for_function("document.getElementById('fault-list').textContent.includes('estop')")
    time.sleep(0.5)
    console.screenshot("console_estop")
    reset = page.get_by_role("button", name="Reset")
    assert reset.is_enabled()
    page.evaluate("__pad.buttons[5] = 0")
    reset.click()
    server.wait_state(lambda f: f["state"] == "idle" and f["mode"] == "idle", what="idle after reset")
    page.wait_for_function("document.getElementById('state').classList.contains('state-idle')")

    page.locator("body").click(position={"x": 5, "y": 900})
    page.keyboard.press("Space")
    server.wait_state(lambda f: f["state"] == "estop", what="estop (Space)")
    reset.click()
    server.wait_state(lambda f: f["state"] == "idle", what="idle after reset")

    page.evaluate("__pad.buttons[1] = 1")   # B
    server.wait_state(lambda f: f["state"] == "estop", what="estop (pad B)")
    page.evaluate("__pad.buttons[1] = 0")
    reset.click()
    server.wait_state(lambda f: f["state"] == "idle", what="idle after reset")


def test_modes_and_setpoint_reach_the_server(console: Console, server: Server) -> None:
    page = console.page
    # read-only until claimed
    assert page.get_by_role("radio", name="Attitude").is_disabled()
    console.claim()
    for name, mode in (("Manual", "manual"), ("Attitude", "attitude"), ("Field alignment", "field_alignment"),
                       ("Idle", "idle")):
        page.get_by_role("radio", name=name).check()
        server.wait_state(lambda f, m=mode: f["mode"] == m, what=f"mode {mode}")
        shown = json.dumps(mode.replace("_", " "))
        page.wait_for_function(f"document.getElementById('mode-now').textContent === {shown}")
        desc = page.locator("#mode-desc").text_content()
        assert desc.startswith(name.split()[0]), desc
    page.get_by_role("radio", name="Attitude").check()
    server.wait_state(lambda f: f["mode"] == "attitude", what="mode attitude")
    # the disturbance readout follows controller.disturbance_period_s (null: this loop learns over
    # the reference's period, docs/architecture.md §2)
    page.wait_for_function("document.getElementById('disturbance').textContent === 'disturbance period: not locked'")
    page.get_by_label("alpha setpoint (degrees)").fill("4")
    page.get_by_label("beta setpoint (degrees)").fill("-2.5")
    server.wait_state(lambda f: abs(f["ref"]["alpha_deg"] - 4.0) < 1e-6 and abs(f["ref"]["beta_deg"] + 2.5) < 1e-6,
                      what="setpoint (4, -2.5) from the sliders")
    # a click on the α–β pad with the deadman held (Shift; tests/web/test_aids.py has the drag and
    # the refusal without it): up-left quadrant → α > 0, β < 0
    box = page.locator("#att-pad").bounding_box()
    page.keyboard.down("Shift")
    page.locator("#att-pad").click(position={"x": box["width"] * 0.25, "y": box["height"] * 0.25})
    f = server.wait_state(lambda f: f["ref"]["alpha_deg"] > 5 and f["ref"]["beta_deg"] < -5, what="pad setpoint")
    page.keyboard.up("Shift")
    assert abs(f["ref"]["alpha_deg"] - float(page.locator("#alpha-out").text_content().rstrip("°"))) < 1e-6
    # the repetitive-controller toggle goes over /ws/operator and the loop logs it
    box = page.get_by_label("Repetitive control")
    want = "off" if box.is_checked() else "on"
    box.click()
    server.wait_state(lambda f: any(e["code"] == "repetitive" and e["message"] == want for e in f["events"]),
                      what=f"repetitive {want}")
    page.get_by_role("radio", name="Idle").check()
    server.wait_state(lambda f: f["mode"] == "idle", what="mode idle")
    # Release gives the seat back: the server has no owner, the page is read-only again
    page.get_by_role("button", name="Release").click()
    server.wait_state(lambda f: f["owner"] is None, what="no owner after Release")
    assert server.get("/api/health")["operator"]["claimed"] is False
    page.wait_for_function("document.getElementById('btn-claim').disabled === false")
    assert page.get_by_role("radio", name="Manual").is_disabled()
    assert console.token() is None


def test_mode_switch_in_flight_is_not_undone_by_older_frames(console: Console, server: Server) -> None:
    """Manual, then Attitude at once, with the Attitude request held back for 1 s: the frames that
    still say manual (the server has not seen the switch) must not move the radio back, and the
    radio ends where the server ends."""
    page = console.page
    console.claim()

    held = []

    def hold_attitude(route) -> None:
        if route.request.method == "PUT" and "attitude" in (route.request.post_data or ""):
            held.append(route)   # released below
        else:
            route.continue_()

    page.route("**/api/mode", hold_attitude)
    try:
        page.get_by_role("radio", name="Manual").check()
        server.wait_state(lambda f: f["mode"] == "manual", what="mode manual")
        page.get_by_role("radio", name="Attitude").check()
        t_end = time.monotonic() + 30.0
        while not held:   # sent once the page has the Manual request's answer (mode requests go in order)
            assert time.monotonic() < t_end, "the Attitude request was never sent"
            page.wait_for_timeout(20)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:   # frames of the manual mode keep arriving meanwhile
            assert page.get_by_role("radio", name="Attitude").is_checked()
            page.wait_for_timeout(50)
        assert len(held) == 1 and server.state()["mode"] == "manual"
        held[0].continue_()
        server.wait_state(lambda f: f["mode"] == "attitude", what="mode attitude")
        page.wait_for_function("document.getElementById('mode-now').textContent === 'attitude'")
        assert page.get_by_role("radio", name="Attitude").is_checked()
    finally:
        page.unroute("**/api/mode")
        page.get_by_role("radio", name="Idle").check()
        server.wait_state(lambda f: f["mode"] == "idle", what="mode idle")


class HeldRequests:
    """``page.route`` on one REST path: the first ``method`` request whose JSON body ``hold(body)``
    picks is held back until :meth:`release_and_settle`; every request the page sends there is
    counted, sent and done."""

    def __init__(self, page, pattern: str, hold, method: str = "PUT") -> None:
        self.page, self.pattern, self.hold, self.method = page, pattern, hold, method
        self.held: list = []
        self.bodies: list[dict] = []
        self.done = 0
        page.on("requestfinished", self._finished)
        page.on("requestfailed", self._finished)
        page.route(pattern, self._route)

    def _route(self, route) -> None:
        body = json.loads(route.request.post_data or "{}")
        self.bodies.append(body)
        if route.request.method == self.method and not self.held and self.hold(body):
            self.held.append(route)
        else:
            route.continue_()

    def _finished(self, req) -> None:
        if req.url.endswith(self.pattern.removeprefix("**")):
            self.done += 1

    def pump(self, seconds: float) -> None:
        """Let the page run (route handlers run only while Playwright waits)."""
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.page.wait_for_timeout(50)

    def wait_held(self) -> None:
        t_end = time.monotonic() + 30.0
        while not self.held:
            assert time.monotonic() < t_end, f"no request to hold came: {self.bodies}"
            self.page.wait_for_timeout(20)

    def release_and_settle(self, pending: str, server: Server) -> dict:
        """Let the held request go; once the page has no such request left to send or answer
        (``pending``: its flag, e.g. ``__emns.setpointPending``) and every one it sent here is
        done, a frame ten periods later (it shows what the last of them did); that frame."""
        self.held[0].continue_()
        self.page.wait_for_function(f"!{pending}", timeout=60_000)
        t_end = time.monotonic() + 30.0
        while self.done < len(self.bodies):
            assert time.monotonic() < t_end, f"{len(self.bodies) - self.done} requests never done: {self.bodies}"
            self.page.wait_for_timeout(20)
        seq0 = server.state()["seq"]
        return server.wait_state(lambda f: f["seq"] > seq0 + 10, what="ten periods after the last request")

    def close(self) -> None:
        self.page.unroute(self.pattern)
        self.page.remove_listener("requestfinished", self._finished)
        self.page.remove_listener("requestfailed", self._finished)


def test_mode_clicks_in_flight_reach_the_server_in_the_order_clicked(console: Console, server: Server) -> None:
    """Manual, then Attitude while the Manual request is held back for 1 s: the server ends in
    Attitude, the mode clicked last (a second PUT sent beside the held one would be answered
    first and then undone by the late Manual)."""
    page = console.page
    console.claim()
    reqs = HeldRequests(page, "**/api/mode", lambda b: b.get("mode") == "manual")
    try:
        page.get_by_role("radio", name="Manual").check()
        reqs.wait_held()
        page.get_by_role("radio", name="Attitude").check()
        reqs.pump(1.0)
        f = reqs.release_and_settle("__emns.modePending", server)
        assert [b["mode"] for b in reqs.bodies] == ["manual", "attitude"], reqs.bodies
        assert f["mode"] == "attitude", f"the server ended in {f['mode']}, not the mode clicked last"
        page.wait_for_function("document.getElementById('mode-now').textContent === 'attitude'")
        assert page.get_by_role("radio", name="Attitude").is_checked()
    finally:
        reqs.close()
        page.get_by_role("radio", name="Idle").check()
        server.wait_state(lambda f: f["mode"] == "idle", what="mode idle")


def test_setpoint_changed_while_one_is_in_flight_ends_at_the_newest(console: Console, server: Server) -> None:
    """α, then β while the α request is held back for 1 s: the server ends at the page's newest
    setpoint (both sliders), not at the held one that arrived last."""
    page = console.page
    console.claim()
    page.get_by_role("radio", name="Attitude").check()
    server.wait_state(lambda f: f["mode"] == "attitude", what="mode attitude")
    page.get_by_label("alpha setpoint (degrees)").fill("1")
    page.get_by_label("beta setpoint (degrees)").fill("1")
    server.wait_state(lambda f: abs(f["ref"]["alpha_deg"] - 1) < 1e-6 and abs(f["ref"]["beta_deg"] - 1) < 1e-6,
                      what="setpoint (1, 1)")
    reqs = HeldRequests(page, "**/api/setpoint", lambda b: b.get("alpha_deg") == 3.0)
    try:
        page.get_by_label("alpha setpoint (degrees)").fill("3")
        reqs.wait_held()
        page.get_by_label("beta setpoint (degrees)").fill("-2")
        reqs.pump(1.0)
        f = reqs.release_and_settle("__emns.setpointPending", server)
        assert page.evaluate("__emns.setpoint") == [3, -2]
        assert abs(f["ref"]["alpha_deg"] - 3) < 1e-6 and abs(f["ref"]["beta_deg"] + 2) < 1e-6, (f["ref"], reqs.bodies)
    finally:
        reqs.close()
        page.get_by_role("radio", name="Idle").check()
        server.wait_state(lambda f: f["mode"] == "idle", what="mode idle")


def test_release_in_flight_sends_nothing_more_with_the_token(console: Console, server: Server) -> None:
    """Release with the release request held back for 2.5 s (past the 2 s polls): the page sends
    no other request with the seat's token meanwhile (the server is about to end it: such a
    request, arriving after the release, is refused), and the seat ends released."""
    page = console.page
    token = console.claim()
    sent_with_token: list[str] = []
    released: list[bool] = []

    def on_request(req) -> None:   # in the order the page sent them: those after the release request
        if req.url.endswith("/api/operator/release"):
            released.append(True)
        elif released and req.headers.get("authorization") == f"Bearer {token}":
            sent_with_token.append(f"{req.method} {req.url}")

    reqs = HeldRequests(page, "**/api/operator/release", lambda b: True, method="POST")
    try:
        page.on("request", on_request)
        page.get_by_role("button", name="Release").click()
        reqs.wait_held()
        reqs.pump(2.5)
        reqs.held[0].continue_()
        server.wait_state(lambda f: f["owner"] is None, what="no owner after Release")
        assert console.token() is None
        assert sent_with_token == [], sent_with_token
    finally:
        page.remove_listener("request", on_request)
        reqs.close()


def test_plots_update_and_running_screenshots(console: Console, server: Server, browser) -> None:
    page = console.page
    console.screenshot("console_idle")
    enter_manual(console)
    page.evaluate("__padConnect()")
    page.evaluate("""(() => {   // sweep the stick in a slow circle with the deadman held
        const t0 = performance.now();
        window.__sweep = setInterval(() => {
            const t = (performance.now() - t0) / 1000;
            __pad.axes = [0.3 * Math.cos(2 * Math.PI * 0.5 * t), 0.3 * Math.sin(2 * Math.PI * 0.5 * t), 0, 0];
        }, 10);
        __pad.buttons[5] = 1;
    })()""")
    server.wait_state(lambda f: f["state"] == "running", what="running")
    n0 = page.evaluate("__emns.samples")
    img0 = page.locator("#plot-currents canvas").screenshot()
    r0 = page.evaluate("__emns.renders")
    # 30 more samples (every telemetry frame is one) and redraws since: 0.5 s at 60 Hz; a loaded
    # machine's page gets fewer frames a second, so the count, not a 1.5 s sleep, ends the wait
    page.wait_for_function(f"__emns.samples > {n0 + 30} && __emns.renders > {r0 + 2}", timeout=60_000)
    img1 = page.locator("#plot-currents canvas").screenshot()
    assert img0 != img1, "the currents plot did not change while driving"
    # uPlot holds the new data: the last x of the angle chart advanced
    console.screenshot("console_running_manual")
    ctx2, lap = open_console(browser, server, 1366, 768)
    try:
        time.sleep(1.5)
        lap.screenshot("console_running_laptop_1366x768")
        assert not lap.errors, lap.errors
    finally:
        ctx2.close()
    page.evaluate("clearInterval(window.__sweep); __pad.buttons[5] = 0")


def test_fault_shown_and_reset(console: Console, server: Server) -> None:
    page = console.page
    enter_manual(console)
    page.evaluate("__padConnect()")
    hold(console, 0.5, 0.0)
    server.wait_state(lambda f: f["state"] == "running", what="running")
    server.post("/api/debug/fault_knobs", {"set": {"amplifier_fault_coil": 1}})
    try:
        f = server.wait_state(lambda f: f["state"] == "fault", what="fault")
        codes = [x["code"] for x in f["faults"]]
        page.wait_for_function("document.getElementById('state').classList.contains('state-fault')")
        page.wait_for_function(f"document.getElementById('fault-list').textContent.includes({json.dumps(codes[0])})")
        assert page.locator("#faultbar").evaluate("e => e.classList.contains('active')")
        time.sleep(0.4)
        console.screenshot("console_fault")
    finally:
        server.post("/api/debug/fault_knobs", {"clear": True})
    page.evaluate("__pad.buttons[5] = 0")
    page.get_by_role("button", name="Reset").click()
    server.wait_state(lambda f: f["state"] == "idle" and not f["faults"], what="idle, no faults")
    page.wait_for_function("document.getElementById('fault-list').textContent === 'none'")


@pytest.mark.parametrize("size", [(1920, 1080), (1366, 768)])
def test_layout_and_accessible_names(browser, server: Server, size: tuple[int, int]) -> None:
    ctx, con = open_console(browser, server, *size)
    try:
        page = con.page
        w, h = size
        for role, name in (("button", "E-STOP"), ("button", "Claim"), ("button", "Release"), ("button", "Reset"),
                           ("radio", "Idle"), ("radio", "Manual"), ("radio", "Attitude"),
                           ("radio", "Field alignment")):
            loc = page.get_by_role(role, name=name, exact=True)
            assert loc.count() == 1, (role, name)
            box = loc.bounding_box()
            assert box is not None and box["x"] >= 0 and box["y"] >= 0, (name, box)
            assert box["x"] + box["width"] <= w and box["y"] + box["height"] <= h, (name, box, size)
        estop = page.get_by_role("button", name="E-STOP").bounding_box()
        assert estop["width"] >= 90 and estop["height"] >= 40, estop
        assert page.evaluate("document.documentElement.scrollWidth") <= w
        # every plot is on screen without scrolling the page
        for pid in ("plot-angles", "plot-currents", "plot-residual", "plot-field"):
            b = page.locator(f"#{pid}").bounding_box()
            assert b["y"] + b["height"] <= h + 1 and b["height"] >= 100, (pid, b)
        assert not con.errors, con.errors
    finally:
        ctx.close()


def test_viser_view_embedded(browser, server: Server) -> None:
    ctx, con = open_console(browser, server, storage={"emns.view3d": "on"})
    try:
        page = con.page
        url = server.get("/api/health")["viser_url"]
        assert url and url.endswith(f":{server.viser_port}")
        page.wait_for_function(f"document.getElementById('viser').src.startsWith({json.dumps(url)})")
        assert page.locator("#viser-link").get_attribute("href").startswith(url)
        frame = page.frame_locator("#viser")
        frame.locator("canvas").first.wait_for(timeout=90000)   # software GL on a loaded machine
        time.sleep(1.0)
        con.screenshot("console_3d_view")
        page.get_by_label("show").uncheck()   # hide it again: the iframe is unloaded
        page.wait_for_function("!document.getElementById('viser').getAttribute('src')")
        errors = [e for e in con.errors if "WebGL" not in e]   # software-rendering notices from viser
        assert not errors, errors
    finally:
        ctx.close()


def test_trial_from_spec_results_and_recording(console: Console, server: Server) -> None:
    page = console.page
    spec = (
        "# batch trial on a separate twin\nname: web_step_beta\nenvironment: water\ntip_distance_m: 0.30\n"
        "controller: manual\nallocation: constrained\ncurrent_limit_a: 45\npose_rate_hz: 100\n"
        "torque_profile: {shape: step, axis: beta, amplitude_nm: 5.0e-8, t0_s: 0.5}\nduration_s: 2\nseed: 5\n")
    page.locator("details", has_text="Start from a spec").locator("summary").click()
    page.get_by_label("trial spec (JSON or YAML)").fill(spec)
    page.get_by_role("button", name="Start from spec").click()
    row = page.locator("#trial-rows tr", has_text="web_step_beta")
    row.wait_for(timeout=10000)
    row.locator("td", has_text="done").wait_for(timeout=BATCH_TRIAL_MS)
    detail = page.locator("#trial-detail")
    detail.locator("table").wait_for(timeout=10000)
    text = detail.text_content()
    assert "max_abs_current_a" in text and "rmse_deg" in text, text[:500]
    img = detail.locator("img")
    img.wait_for()
    page.wait_for_function("document.querySelector('#trial-detail img').naturalWidth > 100")
    href = detail.get_by_role("link", name="download recording").get_attribute("href")
    r = page.request.get(server.url + href)
    assert r.status == 200 and len(r.body()) > 100
    console.screenshot("console_trial_results")
    # a preset from config/trials/ (listed by the server), started from the drop-down
    presets = server.get("/api/trials/presets")
    step = next(p for p in presets if p["name"] == "step_beta_manual")
    page.get_by_label("trial preset").select_option(step["name"])
    page.get_by_role("button", name="Start trial").click()
    rows = page.locator("#trial-rows tr", has_text="step_beta_manual")
    rows.first.wait_for(timeout=10000)
    rows.first.locator("td", has_text="done").wait_for(timeout=BATCH_TRIAL_MS)
    page.locator("#trial-detail h2", has_text="step_beta_manual").wait_for(timeout=10000)


def test_mapping_functions_match_the_contract(console: Console) -> None:
    """The page's own input mapping (web/js/mapping.js) against the Python oracle on a grid of
    stick positions, deadzones and sensitivities; the keyboard map on every key combination."""
    grid = [(x / 4, y / 4) for x in range(-4, 5) for y in range(-4, 5)]
    got = console.page.evaluate("""async (grid) => {
        const m = await import('/js/mapping.js');
        const out = [];
        for (const dz of [0, 0.12, 0.3]) for (const sens of [1, 0.5]) for (const [x, y] of grid) {
            const c = m.padToCommand([x, y, 0, -0.5], [0, 0, 0, 0, 0, { pressed: true, value: 1 }],
                                     { deadzone: dz, sensitivity: sens });
            out.push([dz, sens, x, y, c.torque_norm, c.enable, c.advancer_norm]);
        }
        return out;
    }""", grid)
    assert len(got) == 3 * 2 * len(grid)
    for dz, sens, x, y, tn, enable, adv in got:
        want = expected_torque(1.0, x, y, dz, sens)
        assert abs(tn[0] - want[0]) < 1e-12 and abs(tn[1] - want[1]) < 1e-12, (dz, sens, x, y, tn, want)
        assert math.hypot(*tn) <= sens + 1e-12
        assert enable is True
        assert abs(adv - max(0.0, (0.5 - dz) / (1 - dz))) < 1e-12   # right stick up 0.5 → advance
    keys = console.page.evaluate("""async () => {
        const m = await import('/js/mapping.js');
        const k = (...codes) => m.keysToCommand(new Set(codes));
        return [k(), k('ShiftLeft', 'KeyD'), k('ShiftRight', 'KeyW', 'KeyD'), k('ArrowLeft', 'ArrowDown'),
                k('ShiftLeft', 'KeyR'), k('KeyF'), k('KeyA', 'KeyD')];
    }""")
    r = 1 / math.sqrt(2)
    want_keys = [(False, [0, 0], 0), (True, [1, 0], 0), (True, [r, r], 0), (False, [-r, -r], 0),
                 (True, [0, 0], 1), (False, [0, 0], -1), (False, [0, 0], 0)]
    for k, (en, tn, adv) in zip(keys, want_keys, strict=True):
        assert k["enable"] is en and abs(k["torque_norm"][0] - tn[0]) < 1e-12
        assert abs(k["torque_norm"][1] - tn[1]) < 1e-12 and k["advancer_norm"] == adv
    # and toWire: released → an explicit zero whatever the stick says
    wire = console.page.evaluate("""async () => {
        const m = await import('/js/mapping.js');
        return [m.toWire({ enable: false, torque_norm: [1, 1], advancer_norm: 1 }, 1e-5, 10),
                m.toWire({ enable: true, torque_norm: [0.5, -0.25], advancer_norm: -1 }, 1e-5, 10)];
    }""")
    assert wire[0] == {"enable": False, "torque_body_nm": [0, 0], "advancer_mm_s": 0}
    assert wire[1]["enable"] is True and wire[1]["advancer_mm_s"] == -10
    assert abs(wire[1]["torque_body_nm"][0] - 5e-6) < 1e-18 and abs(wire[1]["torque_body_nm"][1] + 2.5e-6) < 1e-18
