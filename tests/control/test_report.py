"""`emns report --quick`: the whole reproduction pipeline on shortened runs; the table has one
row per claim, each computed (a value and a verdict) from the runs just made."""

from __future__ import annotations

import json

from server.cli import main

EXPECTED = [
    "α tracking RMSE at 437 mm",
    "α tracking RMSE at 437 mm, 15 Hz",
    "β tracking RMSE at 549 mm",
    "relative torque residual under active constraints, 437 mm",
    "relative torque residual under active constraints, 549 mm",
    "componentwise clipping",
    "field–dipole angle",
    "force-induced moment",
    "field alignment vs torque allocation, mean ‖i‖ ratio, 100 Hz",
    "field alignment vs torque allocation, mean ‖i‖ ratio, 15 Hz",
    "repetitive control",
    "identified β dynamics in air",
    "identified β dynamics in water",
    "bandwidth of the combined",
    "closed-loop −3 dB bandwidth",
    "under model mismatch",
]


def test_quick_report(tmp_path) -> None:
    out = tmp_path / "rep"
    pub = tmp_path / "pub"
    assert main(["report", "--quick", "--out", str(out), "--publish", str(pub)]) == 0
    text = (out / "REPORT.md").read_text()
    rows = json.loads((out / "claims.json").read_text())
    for key in EXPECTED:
        assert any(key in r["claim"] for r in rows), key
    lines = text.splitlines()
    start = lines.index("| claim | paper | source | ours | holds | note |") + 2
    table = lines[start:start + lines[start:].index("")]
    assert len(table) == len(rows)
    for ln in table:
        assert ln.replace("\\|", "").count("|") == 7  # claim, paper, source, ours, holds, note
    for r in rows:
        assert r["ours"] and not r["ours"].startswith("n/a"), r
        # every claim gets a verdict; only rows marked "reported" are figures without one
        assert r["holds"] in (True, False) or "reported" in r["claim"], r
    for fig in ("alpha_437mm", "beta_549mm", "fa_vs_torque", "repetitive_convergence", "sysid_beta",
                "closed_loop_water"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 10_000
        assert (pub / "figures" / f"{fig}.png").exists()
    assert (pub / "REPORT.md").read_text() == text
