"""`emns report --quick`: the whole reproduction pipeline on shortened runs; the table has one
row per claim, each computed (a value and a verdict by its rule) from the runs just made, plus
the rules themselves on hand-made metrics."""

from __future__ import annotations

import json

import pytest

from control.report_claims import rc_claim, tracking_claims, within
from server.cli import main

EXPECTED = [
    "α tracking RMSE at 437 mm",
    "α tracking at 437 mm, 15 Hz",
    "β tracking RMSE at 549 mm",
    "relative torque residual under active constraints, 437 mm",
    "relative torque residual under active constraints, 549 mm",
    "componentwise clipping",
    "field–dipole angle",
    "force-induced moment",
    "field alignment vs torque allocation in the vessel, 100 Hz",
    "field alignment vs torque allocation in the vessel, 15 Hz",
    "repetitive control",
    "identified β dynamics in air",
    "identified β dynamics in water",
    "bandwidth of the combined",
    "closed-loop −3 dB bandwidth",
]


@pytest.mark.slow
@pytest.mark.timeout(2400)   # ~5 min on an idle 2-core machine, 10+ under load: its speed is not under test
def test_quick_report(tmp_path) -> None:
    out = tmp_path / "rep"
    pub = tmp_path / "pub"
    assert main(["report", "--quick", "--out", str(out), "--publish", str(pub)]) == 0
    text = (out / "REPORT.md").read_text()
    rows = json.loads((out / "claims.json").read_text())
    for key in EXPECTED:
        assert sum(key in r["claim"] for r in rows) == 1, key
    lines = text.splitlines()
    start = lines.index("| claim | paper's words | paper | ours | verdict | rule | note |") + 2
    table = lines[start:start + lines[start:].index("")]
    assert len(table) == len(rows)
    for ln in table:
        assert ln.replace("\\|", "").count("|") == 8
    for r in rows:
        assert (r["ours"] and not r["ours"].startswith("n/a")) or r["verdict"] == "differs", r
        assert r["verdict"] in ("holds", "differs", "reported"), r
        assert r["quote"] and r["rule"], r
    counted = [r for r in rows if r["verdict"] != "reported"]
    held = sum(r["verdict"] == "holds" for r in counted)
    assert f"**{held} of {len(counted)} of the paper's claims hold**" in text
    # each figure once, the trial's own figure beside (not over) the per-cycle convergence plot
    figs = [ln for ln in lines if ln.startswith("![")]
    assert len(figs) == len(set(figs))
    assert "## Beyond the paper" in lines and "### Physiological disturbance rejection" in lines
    assert any(ln.startswith("| constant heart rate | cardiac ×1 |") for ln in lines)
    for fig in ("trial_alpha_437mm", "trial_beta_549mm", "trial_repetitive_convergence", "repetitive_cycles",
                "fa_vs_torque", "sysid_beta", "closed_loop_water", "physio_rejection", "trial_fluoro_alpha_437mm"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 10_000, fig
        assert (pub / "figures" / f"{fig}.png").exists()
    assert (out / "figures" / "trial_repetitive_convergence.png").read_bytes() != \
        (out / "figures" / "repetitive_cycles.png").read_bytes()
    assert (pub / "REPORT.md").read_text() == text
    rob = (pub / "ROBUSTNESS.md").read_text()
    assert "| quantity | paper | ideal twin | realistic twin (default) |" in rob
    assert "## Robustness: paper, ideal twin, realistic twin" in text


def _metrics(rmse_true: float, rmse_est: float, active: float, residual: float | None = 5e-6,
             clip: float | None = 0.07, fd_min: float | None = 77.0) -> dict:
    return {"rmse_true_deg": {"alpha": rmse_true, "beta": rmse_true}, "rmse_deg": {"alpha": rmse_est, "beta": rmse_est},
            "constraint_active_fraction": active, "torque_residual_rel_median_active": residual,
            "torque_residual_rel_max_active": residual, "clip_residual_rel_median_active": clip,
            "field_dipole_deg_min_active": fd_min, "field_dipole_deg_median_inactive": 89.0,
            "force_moment_ratio_max": 0.01}


def test_rules_grade_the_true_angle_against_the_paper() -> None:
    assert within(0.24, 0.24) and within(0.13, 0.24) and not within(0.11, 0.24) and not within(0.37, 0.24)
    m = {"alpha_437mm": _metrics(0.2, 0.1, 0.05), "alpha_437mm_15hz": _metrics(0.25, 0.1, 0.0),
         "beta_549mm": _metrics(0.10, 0.24, 0.05, fd_min=86.0)}
    by = {r.claim: r for r in tracking_claims(m)}
    b549 = by["β tracking RMSE at 549 mm, 5.5° amplitude"]
    assert b549.verdict == "differs" and "0.100° true (estimate 0.240°)" in b549.ours   # true angle graded
    r15 = by["α tracking at 437 mm, 15 Hz pose feedback, under active constraints"]
    assert r15.verdict == "differs" and "no active constraint" in r15.note
    assert by["field–dipole angle under active constraints, 549 mm"].verdict == "differs"   # 4° drop vs 13°
    assert by["componentwise clipping of pinv under active constraints, 437 mm"].verdict == "holds"
    m["alpha_437mm_15hz"] = _metrics(0.25, 0.1, 0.04)
    assert {r.claim: r for r in tracking_claims(m)}[r15.claim].verdict == "holds"
    m["alpha_437mm"] = _metrics(0.2, 0.1, 0.05, residual=2e-4)
    assert {r.claim: r for r in tracking_claims(m)}[
        "relative torque residual under active constraints, 437 mm"].verdict == "differs"
    assert rc_claim([1.0] * 5 + [0.4] * 7, quick=False).verdict == "holds"
    assert rc_claim([1.0] * 12, quick=False).verdict == "differs"
