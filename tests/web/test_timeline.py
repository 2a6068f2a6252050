"""The session timeline strip (``web/js/timeline.js``) in Chromium against a real ``emns serve``:
real actions (claim in the page, a mode change, an e-stop over REST) appear on the strip as
markers, pushed over ``/ws/events``; clicking one shows that event's details.  The oracle is the
server's own timeline (``GET /api/events``)."""

from __future__ import annotations

import json

import pytest

from tests.harness import ROOT
from tests.web.conftest import Console, Server

pytestmark = pytest.mark.browser


def test_events_appear_on_the_strip_and_a_click_shows_details(console: Console, server: Server) -> None:
    page = console.page
    page.select_option("#tl-window", "60")          # 1 min: markers a second apart stand apart
    since = server.get("/api/events?limit=1")["newest_id"]
    console.claim()
    page.get_by_role("radio", name="Manual").check()
    server.wait_state(lambda f: f["mode"] == "manual", what="mode manual")
    assert server.http.post("/api/estop", json={"reason": "timeline browser test"}).status_code == 200
    server.wait_state(lambda f: f["state"] == "estop", what="e-stop latched")
    evs = server.get(f"/api/events?since={since}")["events"]
    estop = next(e for e in evs if e["kind"] == "estop")
    mode = next(e for e in evs if e["kind"] == "mode" and e["message"] == "idle -> manual")
    claim = next(e for e in evs if e["kind"] == "claim")

    # each of them is on the strip (pushed: the page loaded before they happened)
    for ev in (claim, mode, estop):
        page.wait_for_selector(f'#tl-strip .tl-ev[data-id="{ev["id"]}"]', state="attached", timeout=30_000)
    assert page.locator('#tl-detail').is_hidden()
    # the strip holds still under the pointer (else a marker slides ~30 px/s in a 1 min window and
    # a click at its position a moment ago misses it: seen on a loaded machine)
    marker = page.locator(f'#tl-strip .tl-ev[data-id="{estop["id"]}"]')
    page.locator("#tl-strip").hover(position={"x": 2, "y": 2})
    held = marker.evaluate("(m) => m.style.left")
    page.wait_for_function("(t0) => Date.now() - t0 > 2500", arg=page.evaluate("Date.now()"))
    assert marker.evaluate("(m) => m.style.left") == held
    marker.click()
    detail = page.locator("#tl-detail")
    detail.wait_for(state="visible")
    text = detail.inner_text()
    assert "estop" in text and "timeline browser test" in text and "server" in text, text
    assert page.locator(f'#tl-strip .tl-ev[data-id="{estop["id"]}"]').get_attribute("class").count("sel") == 1
    shots = ROOT / "docs" / "screenshots"
    shots.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(shots / "console_timeline.png"), clip={"x": 0, "y": 0, "width": 1920, "height": 260},
                    timeout=120_000)
    # markers stand in time order along the strip (read in one go: the strip scrolls with time)
    ids = [e["id"] for e in sorted((claim, mode, estop), key=lambda e: e["t"])]
    lefts = page.evaluate("(ids) => ids.map((i) => document.querySelector(`#tl-strip .tl-ev[data-id='${i}']`)"
                          ".getBoundingClientRect().x)", ids)
    assert lefts == sorted(lefts), lefts
    page.locator(f'#tl-strip .tl-ev[data-id="{mode["id"]}"]').click()
    page.wait_for_function("document.getElementById('tl-detail').innerText.includes('idle -> manual')")
    assert "loop" in detail.inner_text()
    page.locator("#tl-detail [data-close]").click()
    detail.wait_for(state="hidden")
    # the pointer left the strip: it scrolls with time again
    page.wait_for_function(f"document.querySelector('#tl-strip .tl-ev[data-id=\"{estop['id']}\"]').style.left"
                           f" !== {json.dumps(held)}")
