"""Operator aids in Chromium against a real ``emns serve`` (issue 18; docs/architecture.md §7.5):
the torque-headroom outline around the stick, the gamepad's haptic warning, and drag-to-steer
on the α–β pad with the reachability rule.

The server runs the vessel preset (the paper's clinical condition: stiff walls, so that the
437 mm workspace is current-limited and a setpoint of a few degrees can be beyond the
headroom); the stock test server's water plant reaches the whole pad.  The oracles are the
Python side: ``control.reachability`` on the very frame the page used (body-frame angles, the
polygon, the holding torque and its class) and the server's own state for what reached the loop.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import numpy as np
import pytest

from control.frames import body_rotation
from control.reachability import body_polar_angles_rad, headroom_fraction, polygon_radius_nm, setpoint_reach
from tests.harness import ROOT, Server, wait_for
from tests.web.conftest import INIT_SCRIPT, Console, _cleanup

pytestmark = pytest.mark.browser

SHOTS = ROOT / "docs" / "screenshots"
DEADZONE = 0.12
WAIT_S = 30.0
# A pad whose vibration actuator records every playEffect call (window.__rumble); with
# window.__padHasActuator = false the same pad has none.
ACTUATOR_SCRIPT = """
(() => {
  window.__rumble = [];
  window.__padHasActuator = true;
  const va = {
    type: "dual-rumble", effects: ["dual-rumble"],
    playEffect(type, p) {
      window.__rumble.push({ t: performance.now(), type, ...p });
      return Promise.resolve("complete");
    },
    reset() { return Promise.resolve("complete"); },
  };
  const base = navigator.getGamepads;
  navigator.getGamepads = () => base().map((g) => (g && window.__padHasActuator ? { ...g, vibrationActuator: va } : g));
})();
"""


@pytest.fixture(scope="module")
def vessel(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("emns_vessel"), {"server": {"record_live": False},
                                                       "estimator": {"enabled": False},
                                                       "twin": {"guidewire": {"preset": "vessel"}}},
               claim_timeout_s=None)
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture
def console(browser, vessel: Server) -> Iterator[Console]:
    ctx = browser.new_context(viewport={"width": 1920, "height": 1080})
    ctx.add_init_script(INIT_SCRIPT)
    ctx.add_init_script(ACTUATOR_SCRIPT)
    page = ctx.new_page()
    con = Console(page, vessel)
    page.on("console", lambda m: con.errors.append(f"console.error: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: con.errors.append(f"pageerror: {e}"))
    page.goto(vessel.url + "/", timeout=120_000)   # the load is not under test (conftest.open_console)
    page.wait_for_function("window.__emns !== undefined && window.__emns.frames > 5 && __emns.headroom !== null",
                           timeout=60_000)
    token = None
    try:
        yield con
    finally:
        with contextlib.suppress(Exception):
            token = con.token()
        ctx.close()
        _cleanup(vessel, token)
    assert not con.errors, "\n".join(con.errors)


def settle(server: Server, pred, what: str) -> dict:
    """``server.wait_state`` with a loaded machine's patience (what these tests check is the state
    reached, not how fast: a page stalled at load ~30 has held the setpoint PUT for seconds)."""
    return server.wait_state(pred, timeout_s=WAIT_S, what=what)


def r_wh(server: Server) -> np.ndarray:
    return np.array(server.get("/api/config")["holder"]["world_from_holder"]["rotation"], dtype=float)


def plant_k(server: Server) -> float:
    c = server.get("/api/config")["controllers"]
    return float(c["plants"][c["plant"] or "vessel"]["K_rad_per_nm"])


def page_headroom(con: Console) -> dict:
    """The frame the page's headroom was computed from, with that headroom (body frame)."""
    return con.page.evaluate("(() => ({ frame: __emns.headroomFrame, hb: __emns.headroom }))()")


def python_body(frame: dict, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """control.reachability's body angles of the frame's headroom, sorted in [0, 2π)."""
    tip = frame["tip"]
    rwb = body_rotation(math.radians(tip["alpha_deg"]), math.radians(tip["beta_deg"]), rot)
    ang = np.mod(body_polar_angles_rad(np.array(frame["headroom"]["directions_w"]), rwb), 2 * math.pi)
    o = np.argsort(ang)
    return ang[o], np.array(frame["headroom"]["torque_max_nm"])[o], np.array(frame["headroom"]["torque_max_pinv_nm"])[o]


def enter(con: Console, mode: str, label: str) -> None:
    con.claim()
    con.page.get_by_role("radio", name=label).check()
    settle(con.server, lambda f: f["mode"] == mode, what=f"mode {mode}")


def stick_for(torque_nm: float, tmax: float) -> float:
    """Stick deflection (along +x) that commands ``torque_nm`` through the radial deadzone."""
    return DEADZONE + (1 - DEADZONE) * torque_nm / tmax


def colour_pixels(png: bytes, rgb: tuple[int, int, int], tol: int = 40) -> int:
    from io import BytesIO

    from PIL import Image

    a = np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)
    return int((np.abs(a - np.array(rgb)).max(axis=2) <= tol).sum())


def test_page_rule_matches_control_reachability(console: Console) -> None:
    """web/js/headroom.js + steer.js against control/reachability.py on 300 random cases
    (holder rotation, pose, setpoint, jittered headroom directions and radii, τ_now, K):
    the same holding torque, fractions, class and clipped torque."""
    from control.reachability import clip_to_headroom_nm

    rng = np.random.default_rng(18)
    cases = []
    for _ in range(300):
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        rot = q * np.sign(np.linalg.det(q))
        a, b = rng.uniform(-0.5, 0.5, 2)
        rwb = body_rotation(a, b, rot)
        th = np.arange(36) * math.pi / 18 + rng.uniform(-0.03, 0.03, 36)
        dirs = np.cos(th)[:, None] * rwb[:, 0] + np.sin(th)[:, None] * rwb[:, 1]
        rc = rng.uniform(0.5e-6, 5e-6, 36)
        cases.append({"rot": rot.tolist(), "k": float(10 ** rng.uniform(4, 6)),
                      "sp": np.degrees(rng.uniform(-0.6, 0.6, 2)).tolist(), "tau": rng.uniform(-3e-6, 3e-6, 2).tolist(),
                      "frame": {"tip": {"alpha_deg": math.degrees(a), "beta_deg": math.degrees(b)},
                                "headroom": {"t": 0.0, "directions_w": dirs.tolist(), "torque_max_nm": rc.tolist(),
                                             "torque_max_pinv_nm": (rc * rng.uniform(0.7, 1.0, 36)).tolist()}}})
    got = console.page.evaluate("""async (cases) => {
        const h = await import('/js/headroom.js');
        const st = await import('/js/steer.js');
        return cases.map((c) => {
            const hb = h.headroomBody(c.frame, c.rot);
            return { r: st.setpointReach(c.frame, hb, c.rot, c.k, c.sp[0], c.sp[1], c.tau),
                     clip: h.clipToHeadroom(c.tau, hb.angles, hb.rc) };
        });
    }""", cases)
    classes = set()
    for c, g in zip(cases, got, strict=True):
        fr, hr = c["frame"], c["frame"]["headroom"]
        rot = np.array(c["rot"])
        py = setpoint_reach(fr["tip"]["alpha_deg"], fr["tip"]["beta_deg"], *c["sp"], rot, np.array(c["tau"]), c["k"],
                            np.array(hr["directions_w"]), np.array(hr["torque_max_nm"]),
                            np.array(hr["torque_max_pinv_nm"]))
        assert np.allclose(g["r"]["torque"], py.torque_body_nm, rtol=1e-9, atol=1e-20)
        assert g["r"]["fraction"] == pytest.approx(py.fraction, rel=1e-9)
        assert g["r"]["fractionPinv"] == pytest.approx(py.fraction_pinv, rel=1e-9)
        assert g["r"]["reach"] == py.reach
        ang, rc, _ = python_body(fr, rot)
        assert np.allclose(g["clip"], clip_to_headroom_nm(np.array(c["tau"]), ang, rc), rtol=1e-9, atol=1e-20)
        classes.add(py.reach)
    assert classes == {"pinv", "constrained", "unreachable"}


def test_headroom_outline_in_the_body_frame(console: Console, vessel: Server) -> None:
    """The page's body-frame headroom is control.reachability's on the same frame (angles and
    radii), at the loop's body polar angles 0°, 10°, …; both outlines are drawn on the stick;
    the 'headroom used' readout is the Python fraction of the commanded torque."""
    page, rot = console.page, r_wh(vessel)
    got = page_headroom(console)
    ang, rc, rp = python_body(got["frame"], rot)
    assert np.allclose(got["hb"]["angles"], ang, atol=1e-9)
    assert np.allclose(got["hb"]["rc"], rc, rtol=0, atol=1e-15) and np.allclose(got["hb"]["rp"], rp, rtol=0, atol=1e-15)
    # the loop computed them at its body frame's polar angles (the page's pose is the same frame's)
    tip = got["frame"]["tip"]
    raw = body_polar_angles_rad(np.array(got["frame"]["headroom"]["directions_w"]),
                                body_rotation(math.radians(tip["alpha_deg"]), math.radians(tip["beta_deg"]), rot))
    assert np.allclose(np.exp(1j * raw), np.exp(1j * np.arange(36) * math.pi / 18), atol=0.02)
    assert (rc >= rp - 1e-15).all() and rc.min() > 0
    stick = page.locator("#stick").screenshot(path=str(ROOT / "tests" / "_artifacts" / "aids_stick.png"))
    assert colour_pixels(stick, (0xFF, 0xD7, 0x40)) > 40, "constrained outline not drawn"
    assert colour_pixels(stick, (0xFF, 0x70, 0x43)) > 5, "pinv outline not drawn"

    tmax = float(vessel.get("/api/config")["controllers"]["manual"]["max_torque_nm"])
    enter(console, "manual", "Manual")
    page.evaluate("__padConnect()")
    want = 0.7 * polygon_radius_nm(ang, rc, 0.0)     # along +τx (body angle 0), 70 % of the headroom there
    page.evaluate(f"__pad.axes = [{stick_for(want, tmax)}, 0, 0, 0]; __pad.buttons[5] = 1")
    settle(vessel, lambda f: f["state"] == "running" and abs(f["torque"]["cmd_body_nm"][0] - want) < 1e-9,
                      what="torque at 70 % of the headroom")
    # a frame with the command and a readout drawn from one (taken together: the next may differ)
    res = page.wait_for_function(f"""(() => {{ const f = __emns.headroomFrame;
        const shown = document.getElementById('t-headroom').textContent;
        return f && f.torque.cmd_body_nm[0] > {0.99 * want} && parseFloat(shown) > 0 ? {{ f, shown }} : null; }})()""",
                                 timeout=30_000).json_value()
    ang, rc, _ = python_body(res["f"], rot)
    frac = headroom_fraction(np.array(res["f"]["torque"]["cmd_body_nm"]), ang, rc)
    assert 0.4 < frac < 1.0, frac
    assert abs(float(res["shown"].rstrip(" %")) - 100 * frac) <= 1.0 + 100 * 0.05, (res["shown"], frac)
    SHOTS.mkdir(parents=True, exist_ok=True)
    # the picture while the command is applied (on a loaded machine a late command can let the
    # server's deadman zero it for a moment)
    page.wait_for_function("__emns.headroomFrame.torque.cmd_body_nm[0] > 0"
                           " && parseFloat(document.getElementById('t-headroom').textContent) > 0", timeout=30_000)
    page.locator("#teleop").screenshot(path=str(SHOTS / "console_headroom_teleop.png"))
    page.screenshot(path=str(SHOTS / "console_headroom_1920x1080.png"), timeout=120_000)
    page.evaluate("__pad.buttons[5] = 0")


def frame_with_torque(page, above_nm: float) -> dict:
    """The page's newest headroom frame once it carries τx > ``above_nm`` (taken in one go: the
    next frame may already differ)."""
    h = page.wait_for_function(f"(() => {{ const f = __emns.headroomFrame;"
                               f" return f && f.torque.cmd_body_nm[0] > {above_nm} ? f : null; }})()", timeout=30_000)
    return h.json_value()


def rumble_since(con: Console, t0: float) -> list[dict]:
    return con.page.evaluate(f"window.__rumble.filter((e) => e.t >= {t0})")


def test_rumble_grows_with_the_command_and_pulses_on_estop(console: Console, vessel: Server) -> None:
    """At 30 %, 75 % and 200 % of the headroom along +τx: no rumble, a weak one in proportion
    (the documented ramp of the Python fraction), both motors at full; on the e-stop three
    strong pulses and no warning after them; the same pulses on a fault."""
    page, rot = console.page, r_wh(vessel)
    tmax = float(vessel.get("/api/config")["controllers"]["manual"]["max_torque_nm"])
    enter(console, "manual", "Manual")
    page.evaluate("__padConnect()")
    page.wait_for_function("document.getElementById('haptics-status').textContent.startsWith('dual-rumble')")
    seen = []
    for level in (0.3, 0.75, 2.0):
        # the tip turns as the torque grows and its headroom changes with it: set the torque from
        # the headroom at the pose it holds, twice (the second step corrects by a few per cent)
        hb = page_headroom(console)["frame"]
        for _ in range(2):
            ang, rc, _ = python_body(hb, rot)
            want = min(level * polygon_radius_nm(ang, rc, 0.0), tmax)
            page.evaluate(f"__pad.axes = [{stick_for(want, tmax)}, 0, 0, 0]; __pad.buttons[5] = 1")
            t_on = settle(vessel, lambda f, w=want: abs(f["torque"]["cmd_body_nm"][0] - w) < 1e-9,
                                     what=f"torque {level}")["t"]
            settle(vessel, lambda f, t=t_on: f["t"] > t + 0.3, what="the tip settled")   # 13 Hz, D 0.5
            hb = frame_with_torque(page, 0.99 * want)
        t0, u0 = console.now_ms(), page.evaluate("__emns.hapticUpdates")
        page.wait_for_function(f"__emns.hapticUpdates >= {u0 + 6}")   # the haptic update runs at 10 Hz
        plays = rumble_since(console, t0)
        # the fraction on a frame that carries the command (a stalled page can let the server's
        # deadman zero it for a moment on a loaded machine)
        f = frame_with_torque(page, 0.99 * want)
        ang, rc, _ = python_body(f, rot)
        frac = headroom_fraction(np.array(f["torque"]["cmd_body_nm"]), ang, rc)
        seen.append((level, frac, plays))
    (_, f0, p0), (_, f1, p1), (_, f2, p2) = seen
    print(f"\n[web] rumble: fraction {f0:.2f} -> {len(p0)} effects; {f1:.2f} -> weak"
          f" {np.median([p['weakMagnitude'] for p in p1]):.2f} (median); {f2:.2f} -> {p2[-1] if p2 else None}")
    assert f0 < 0.5 and p0 == []
    assert 0.5 < f1 < 1.0 and len(p1) >= 2 and all(p["type"] == "dual-rumble" for p in p1)
    weak = np.median([p["weakMagnitude"] for p in p1])
    assert weak == pytest.approx((f1 - 0.5) / 0.5, abs=0.1)
    assert f2 > 1.0 and len(p2) >= 2 and all(p["weakMagnitude"] == 1 and p["strongMagnitude"] == 1 for p in p2)

    t_stop = console.now_ms()
    page.get_by_role("button", name="E-STOP").click()
    settle(vessel, lambda f: f["state"] == "estop", what="estop")
    page.wait_for_function(f"window.__rumble.filter((e) => e.t >= {t_stop} && e.weakMagnitude === 0).length >= 3",
                           timeout=10_000)
    page.wait_for_function(f"performance.now() > {console.now_ms() + 500}")
    after = rumble_since(console, t_stop)
    pulses = [p for p in after if p["weakMagnitude"] == 0]
    assert len(pulses) == 3 and all(p["strongMagnitude"] == 1 and p["duration"] == 150 for p in pulses)
    last_pulse = max(p["t"] for p in pulses)
    assert not [p for p in after if p["t"] > last_pulse], "a warning after the e-stop pattern"

    # the same pattern on a fault (an amplifier fault injected on the twin while driving)
    page.evaluate("__pad.buttons[5] = 0")
    page.get_by_role("button", name="Reset").click()
    settle(vessel, lambda f: f["state"] in ("idle", "hold") and not f["faults"], what="reset")
    # a reset returns to idle: once the page shows it, Manual again (checking a radio the page
    # still shows checked would change nothing)
    page.wait_for_function("document.querySelector('input[name=mode][value=idle]').checked")
    page.get_by_role("radio", name="Manual").check()
    settle(vessel, lambda f: f["mode"] == "manual", what="mode manual")
    page.evaluate("__pad.buttons[5] = 1")
    settle(vessel, lambda f: f["state"] == "running", what="running again")
    t_fault = console.now_ms()
    vessel.post("/api/debug/fault_knobs", {"set": {"amplifier_fault_coil": 1}})
    try:
        settle(vessel, lambda f: f["state"] == "fault", what="fault")
        page.wait_for_function(f"window.__rumble.filter((e) => e.t >= {t_fault} && e.weakMagnitude === 0"
                               " && e.strongMagnitude === 1).length >= 3", timeout=10_000)
    finally:
        vessel.post("/api/debug/fault_knobs", {"clear": True})
    page.evaluate("__pad.buttons[5] = 0")


def test_no_rumble_without_an_actuator(console: Console, vessel: Server) -> None:
    """The same pad without a vibration actuator: the settings say so and the page plays
    nothing beyond the headroom, nor on an e-stop."""
    page = console.page
    tmax = float(vessel.get("/api/config")["controllers"]["manual"]["max_torque_nm"])
    enter(console, "manual", "Manual")
    page.evaluate("window.__padHasActuator = false; __padConnect()")
    page.wait_for_function("document.getElementById('haptics-status').textContent.includes('no vibration actuator')")
    page.evaluate(f"__pad.axes = [{stick_for(0.9 * tmax, tmax)}, 0, 0, 0]; __pad.buttons[5] = 1")
    settle(vessel, lambda f: f["torque"]["cmd_body_nm"][0] > 0.8 * tmax, what="torque beyond the headroom")
    page.get_by_role("button", name="E-STOP").click()
    settle(vessel, lambda f: f["state"] == "estop", what="estop")
    page.wait_for_function(f"performance.now() > {console.now_ms() + 1000}")
    assert page.evaluate("__emns.rumblePlays") == 0 and page.evaluate("window.__rumble.length") == 0
    page.evaluate("__pad.buttons[5] = 0")


def pad_geometry(con: Console) -> dict:
    return con.page.evaluate("""(() => { const cv = document.getElementById('att-pad');
        const r = cv.getBoundingClientRect();
        return { x: r.left + cv.clientLeft, y: r.top + cv.clientTop, w: cv.clientWidth, h: cv.clientHeight }; })()""")


def pad_point(g: dict, alpha_deg: float, beta_deg: float) -> tuple[float, float]:
    """Page coordinates of (α, β) on the pad (±30°; the inverse of canvases.js padToAngles)."""
    return (g["x"] + g["w"] / 2 + beta_deg / 30 * (g["w"] / 2 - 8),
            g["y"] + g["h"] / 2 - alpha_deg / 30 * (g["h"] / 2 - 8))


def drag(page, g: dict, path: list[tuple[float, float]]) -> None:
    x, y = pad_point(g, *path[0])
    page.mouse.move(x, y)
    page.mouse.down()
    for a, b in path[1:]:
        x, y = pad_point(g, a, b)
        page.mouse.move(x, y, steps=4)
        page.wait_for_timeout(120)     # the console sends the setpoint at most every 100 ms
    page.mouse.up()


def test_drag_to_steer_needs_the_deadman_and_shows_unreachable(console: Console, vessel: Server) -> None:
    """Without the deadman a drag changes nothing; with it (Shift) the server's setpoint follows
    the drag (more than one setpoint on the way, the last one the pointer's); a setpoint beyond
    the headroom reaches the server unclipped and the page calls it unreachable, as
    control.reachability does on the page's frame."""
    page, rot, k = console.page, r_wh(vessel), plant_k(vessel)
    enter(console, "attitude", "Attitude")
    page.get_by_label("alpha setpoint (degrees)").fill("0")
    page.get_by_label("beta setpoint (degrees)").fill("0")
    settle(vessel, lambda f: f["ref"]["alpha_deg"] == 0 and f["ref"]["beta_deg"] == 0, what="setpoint 0")
    g = pad_geometry(console)
    page.evaluate("document.activeElement?.blur()")   # the keyboard deadman goes to the page, not a control

    refused = page.evaluate("__emns.steer.refused")
    drag(page, g, [(1.0, 1.0), (2.0, -1.0), (3.0, -2.0)])
    page.wait_for_function(f"__emns.steer.refused > {refused}")
    page.wait_for_function("document.getElementById('msg').textContent.includes('deadman')")
    seq0 = vessel.state()["seq"]
    f = settle(vessel, lambda f: f["seq"] > seq0 + 30, what="30 more periods")
    assert f["ref"] == {"alpha_deg": 0.0, "beta_deg": 0.0}, f["ref"]

    page.keyboard.down("Shift")
    try:
        settle(vessel, lambda f: f["operator"]["enable"] is True, what="deadman held")
        refs: list[tuple[float, float]] = []
        x, y = pad_point(g, 0.5, 0.5)
        page.mouse.move(x, y)
        page.mouse.down()
        path = [(1.0, -0.5), (1.5, -1.0), (2.0, -1.5), (2.5, -2.0)]
        for a, b in path:      # the button stays down: each point of the drag reaches the loop
            x, y = pad_point(g, a, b)
            page.mouse.move(x, y, steps=3)
            r = settle(vessel, lambda f, a=a, b=b: abs(f["ref"]["alpha_deg"] - a) <= 0.15
                                  and abs(f["ref"]["beta_deg"] - b) <= 0.15, what=f"setpoint ({a}, {b}) mid-drag")
            refs.append((r["ref"]["alpha_deg"], r["ref"]["beta_deg"]))
        page.mouse.up()
        assert len(set(refs)) == len(path), refs
        sp = page.evaluate("__emns.setpointReach")
        assert sp["reach"] in ("pinv", "constrained"), sp

        # beyond the headroom: 20° needs ~8.7 µN m on this plant (K = 4.03e4 rad/N m)
        drag(page, g, [(2.5, -2.0), (10.0, 0.0), (20.0, 0.0)])
        f = settle(vessel, lambda f: abs(f["ref"]["alpha_deg"] - 20.0) <= 0.15, what="setpoint α 20 unclipped")
        page.wait_for_function("document.getElementById('sp-reach').dataset.reach === 'unreachable'")
        # the page's class and the Python rule's on the frame the page used (sp first: it takes the newest)
        res = page.evaluate("(() => ({ sp: __emns.setpointReach, f: __emns.headroomFrame, set: __emns.setpoint,"
                            " hold: __emns.tauHold }))()")
        fr, sp = res["f"], res["sp"]
        assert res["set"] == pytest.approx([f["ref"]["alpha_deg"], f["ref"]["beta_deg"]], abs=1e-9)
        py = setpoint_reach(fr["tip"]["alpha_deg"], fr["tip"]["beta_deg"], *res["set"], rot,
                            np.array(res["hold"]), k, np.array(fr["headroom"]["directions_w"]),
                            np.array(fr["headroom"]["torque_max_nm"]), np.array(fr["headroom"]["torque_max_pinv_nm"]))
        assert py.reach == sp["reach"] == "unreachable"
        # the holding torque the page used is the realised one: within the headroom
        ang, rc, _ = python_body(fr, rot)
        assert headroom_fraction(np.array(res["hold"]), ang, rc) <= 1.0 + 1e-9
        assert np.allclose(sp["torque"], py.torque_body_nm, rtol=1e-9, atol=0)
        assert sp["fraction"] == pytest.approx(py.fraction, rel=1e-9) and py.fraction > 1.0
        assert "UNREACHABLE" in page.locator("#sp-reach").text_content()
        ms = page.evaluate("__emns.padDrawMs")
        print(f"\n[web] α–β pad redraw with the reach shading: median {np.median(ms):.2f} ms, max {max(ms):.1f} ms"
              f" over {len(ms)} redraws at ≤ 20 Hz (loaded machine)")
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.wait_for_timeout(300)
        page.locator("#modes").screenshot(path=str(SHOTS / "console_steer_unreachable.png"))
        drag(page, g, [(20.0, 0.0), (0.0, 0.0)])
        settle(vessel, lambda f: abs(f["ref"]["alpha_deg"]) <= 0.15, what="setpoint back to 0")
    finally:
        page.keyboard.up("Shift")
    wait_for(lambda: vessel.state()["operator"]["enable"] is False, 5.0, what="deadman released")
