"""The loop process's trial-result packing: rows → columns → rows is the identity."""

from __future__ import annotations

import math

from server.loop_process import columns_to_rows, rows_to_columns


def test_rows_columns_round_trip() -> None:
    rows = [{"t_s": 0.01 * k, "alpha_deg": float("nan") if k == 2 else k * 0.5, "state": "running"} for k in range(5)]
    cols = rows_to_columns(rows)
    assert list(cols) == ["t_s", "alpha_deg", "state"] and len(cols["t_s"]) == 5
    back = columns_to_rows(cols)
    assert [r["state"] for r in back] == ["running"] * 5
    assert back[3] == rows[3] and math.isnan(back[2]["alpha_deg"])
    assert columns_to_rows(rows_to_columns([])) == []
