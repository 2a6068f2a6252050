"""Fluoroscopy as a first-class pose source in the console (``web/js/fluoro.js``) in Chromium
against a real ``emns serve``: the switch is refused outside mode idle (the server's config read
back is the oracle), selecting fluoroscopy restarts the loop with it, and both X-ray views then
update exposure after exposure with the detected magnet drawn on them (the overlay's pixels read
back from the canvases at the tip the server reported).  The session's pose source is restored."""

from __future__ import annotations

import contextlib
import time

import pytest

from tests.harness import ROOT, auth, record_figure, wait_for
from tests.web.conftest import Console, Server

pytestmark = pytest.mark.browser

SWITCH_TIMEOUT_S = 120.0        # a loop restart with the fluoroscopy source on a loaded machine


def pose_source(server: Server) -> str:
    return server.get("/api/config")["loop"]["pose_source"]


def test_select_fluoroscopy_and_see_both_views_update_with_the_overlay(console: Console, server: Server) -> None:
    page = console.page
    original = pose_source(server)
    assert original != "fluoroscopy"
    token = console.claim()
    try:
        # not idle: the button stays disabled and the server refuses (nothing changes)
        page.get_by_role("radio", name="Manual").check()
        server.wait_state(lambda f: f["mode"] == "manual", what="mode manual")
        page.select_option("#pose-source", "fluoroscopy")
        page.wait_for_function("document.getElementById('pose-source-hint').textContent.includes('Idle')")
        assert page.locator("#btn-pose-source").is_disabled()
        r = server.http.post("/api/pose_source", json={"pose_source": "fluoroscopy"}, headers=auth(token))
        assert r.status_code == 409 and "idle" in r.json()["detail"], r.text
        assert pose_source(server) == original
        # idle: switch from the console
        page.get_by_role("radio", name="Idle").check()
        server.wait_state(lambda f: f["mode"] == "idle" and f["state"] == "idle", what="mode idle")
        page.wait_for_function("!document.getElementById('btn-pose-source').disabled", timeout=30_000)
        page.get_by_role("button", name="Switch").click()
        wait_for(lambda: pose_source(server) == "fluoroscopy", SWITCH_TIMEOUT_S, 0.2, "pose source fluoroscopy")
        page.locator("#fluoro-views").wait_for(state="visible", timeout=int(SWITCH_TIMEOUT_S * 1e3))

        # both views update: three new exposures on each canvas, each with the overlay drawn
        read = """() => ['fluoro-ap', 'fluoro-lat'].map((id) => {
            const c = document.getElementById(id);
            const tip = (c.dataset.tip || '').split(',').map(Number);
            let px = null;
            if (tip.length === 2 && tip.every(Number.isFinite)) {
              // the ring around the tip: sample its circle, keep the greenest pixel
              const ctx = c.getContext('2d');
              px = [0, 0, 0];
              for (let a = 0; a < 2 * Math.PI; a += Math.PI / 8) {
                const u = Math.round(tip[0] + 6 * Math.cos(a)), v = Math.round(tip[1] + 6 * Math.sin(a));
                const d = ctx.getImageData(u, v, 1, 1).data;
                if (d[1] - d[0] > px[1] - px[0]) px = [d[0], d[1], d[2]];
              }
            }
            return {index: Number(c.dataset.index || 0), tip: c.dataset.tip || '', px};
        })"""
        first = page.evaluate(read)
        t0 = time.monotonic()
        seen: list[list[dict]] = []
        deadline = t0 + 60.0
        while time.monotonic() < deadline:
            now = page.evaluate(read)
            if not seen or now[0]["index"] != seen[-1][0]["index"]:
                seen.append(now)
            if len({s[0]["index"] for s in seen} - {first[0]["index"]}) >= 3:
                break
            time.sleep(0.05)
        elapsed = time.monotonic() - t0
        fresh = [s for s in seen if s[0]["index"] != first[0]["index"]]
        assert len(fresh) >= 3, seen
        for views in fresh:
            for v in views:
                assert v["index"] == views[0]["index"]           # the two views of one exposure
                assert v["tip"], views                           # the tip was found and drawn
                red, green, _ = v["px"]
                assert green > 150 and red < 120, views           # the overlay's green at the tip
        assert page.locator("#fluoro-status").inner_text().startswith("exposure")
        record_figure("console_fluoroscopy", exposures_seen=len(fresh), seconds=round(elapsed, 2),
                      index_first=fresh[0][0]["index"], index_last=fresh[-1][0]["index"],
                      shown_rate=page.locator("#fluoro-rate").inner_text())
        shots = ROOT / "docs" / "screenshots"
        shots.mkdir(parents=True, exist_ok=True)
        page.locator("section.fluoro").screenshot(path=str(shots / "console_fluoroscopy.png"), timeout=120_000)

        # a latched e-stop or fault blocks the switch (the server restarts the loop only from state
        # idle): the button is disabled and says why, not a doomed request; the page's Reset frees it.
        # (A new loop's start-up stall on a loaded machine latches a fault the same way: the
        # e-stop's reset clears that too.)
        server.post("/api/estop", {"reason": "fluoroscopy browser test"})
        server.wait_state(lambda f: f["state"] == "estop", what="e-stop latched")
        page.select_option("#pose-source", original)
        page.wait_for_function("document.getElementById('pose-source-hint').textContent.includes('Reset')",
                               timeout=30_000)
        assert page.locator("#btn-pose-source").is_disabled()
        page.get_by_role("button", name="Reset").click()
        server.wait_state(lambda f: f["state"] == "idle" and not f["faults"], timeout_s=30.0, what="reset to idle")

        # and back from the console
        page.wait_for_function("!document.getElementById('btn-pose-source').disabled", timeout=30_000)
        page.get_by_role("button", name="Switch").click()
        wait_for(lambda: pose_source(server) == original, SWITCH_TIMEOUT_S, 0.2, f"pose source {original}")
        page.locator("#fluoro-views").wait_for(state="hidden", timeout=30_000)
    finally:
        with contextlib.suppress(Exception):
            if pose_source(server) != original:   # put the session's server back for the next tests
                if server.state()["state"] in ("fault", "estop"):
                    server.http.post("/api/reset", headers=auth(token))
                server.http.put("/api/mode", json={"mode": "idle"}, headers=auth(token))
                server.wait_state(lambda f: f["mode"] == "idle" and f["state"] == "idle", timeout_s=30.0, what="idle")
                server.http.post("/api/pose_source", json={"pose_source": original}, headers=auth(token))
        with contextlib.suppress(Exception):
            # the restarted loop's first second: a start-up stall on a loaded machine latches a fault
            # (a 0.9 s one did at load 30) that would refuse the next tests' commands
            f = server.wait_state(lambda f: f["seq"] > 100, timeout_s=60.0, what="the restarted loop running")
            if f["state"] in ("fault", "estop"):
                server.http.post("/api/reset", headers=auth(token))
