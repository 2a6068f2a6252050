"""The console's "Identify & tune" panel against the real ``emns serve`` (docs/architecture.md §7.3):
claim, identify at the present pose (short run), the Bode plot and the fit table, the proposal;
Apply opens a confirm dialog and Cancel changes nothing; Apply now puts the proposal's gains in
effect in the loop (its state and telemetry); Revert brings back the configured ones."""

from __future__ import annotations

import pytest

from tests.harness import ROOT, Server
from tests.web.conftest import Console

SHOTS = ROOT / "docs" / "screenshots"


def _gains(server: Server) -> dict:
    return server.get("/api/tune/gains")["in_effect"]


def test_identify_and_tune_from_the_console(console: Console, server: Server) -> None:
    page = console.page
    console.claim()
    before = _gains(server)
    page.locator("#tune-period").fill("1")
    page.locator("#tune-real").fill("3")
    page.locator("#tune-periods").fill("3")
    page.get_by_role("button", name="Identify").click()
    page.wait_for_function("document.getElementById('tune-status').dataset.state === 'done'", timeout=240_000)
    page.wait_for_function("document.querySelector('#tune-prop thead') !== null", timeout=60_000)
    fit_rows = page.locator("#tune-fit tbody tr[data-key]")
    assert fit_rows.count() == 4
    k_text = page.locator("#tune-fit tr[data-key=K_rad_per_nm] td").nth(1).inner_text()
    assert 1e4 < float(k_text.replace("e+", "e")) < 1e5, k_text
    # the Bode canvas was drawn (not blank)
    drawn = page.evaluate("""(() => { const c = document.getElementById('tune-bode');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n; })()""")
    assert drawn > 2000, drawn
    job = server.get(f"/api/tune/identify/{page.locator('#tune-status').get_attribute('data-job')}")
    assert job["proposal_id"] == page.locator("#tune-prop").get_attribute("data-proposal")
    pr = server.get(f"/api/tune/proposals/{job['proposal_id']}")
    assert pr["acceptable"], pr["problems"]
    apply_btn = page.get_by_role("button", name="Apply gains…")
    page.wait_for_function("document.getElementById('btn-tune-apply').disabled === false", timeout=10_000)
    # nothing applied yet: the proposal exists, the loop still runs the configured gains
    assert _gains(server) == before
    apply_btn.click()
    dialog = page.locator("#tune-confirm")
    assert dialog.is_visible()
    # the dialog names every gain that "Apply now" puts into effect, the integral gain included
    shown = dict(zip(dialog.locator("dt").all_inner_texts(), dialog.locator("dd").all_inner_texts(), strict=True))
    ki = (pr["integral"] or {}).get("ki_nm_per_rad_s", 0.0)
    assert set(shown) >= {"k_p", "k_d", "k_i", "estimator", "repetitive"}, shown
    if ki:
        assert float(shown["k_i"].split()[0].rstrip(",")) == pytest.approx(ki, rel=2e-3), shown["k_i"]
    else:
        assert shown["k_i"] == "off", shown["k_i"]
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "console_tune_1920x1080.png"), timeout=120_000)
    page.get_by_role("button", name="Cancel").click()
    assert not dialog.is_visible()
    assert _gains(server) == before                          # cancelled: unconfirmed, never applied
    apply_btn.click()
    page.get_by_role("button", name="Apply now").click()
    page.wait_for_function(f"document.getElementById('tune-gains').dataset.source === {pr['id']!r}", timeout=20_000)
    after = _gains(server)
    assert after["source"] == pr["id"] and after["kp_nm_per_rad"] == pytest.approx(pr["kp_nm_per_rad"])
    assert after["ki_nm_per_rad_s"] == pytest.approx(ki)
    server.wait_state(lambda f: f["controller"]["kp_nm_per_rad"] == pytest.approx(pr["kp_nm_per_rad"]), 10.0,
                      "telemetry shows the applied k_p")
    page.locator("#tune").screenshot(path=str(SHOTS / "console_tune_panel.png"))
    page.get_by_role("button", name="Revert gains").click()
    page.wait_for_function("document.getElementById('tune-gains').dataset.source === 'config'", timeout=20_000)
    assert _gains(server) == before

