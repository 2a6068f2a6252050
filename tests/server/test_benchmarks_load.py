"""Pure helpers of the load benchmark and of the loop process's trial-result packing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.benchmarks_load import _window_stats, pct
from server.loop_process import columns_to_rows, rows_to_columns


def test_pct_matches_numpy() -> None:
    x = np.random.default_rng(3).exponential(2.0, 501)
    got = pct(x, (50, 95, 100))
    assert got["n"] == 501
    assert got["p50"] == pytest.approx(np.percentile(x, 50), abs=5e-4)
    assert got["p95"] == pytest.approx(np.percentile(x, 95), abs=5e-4)
    assert got["max"] == pytest.approx(x.max(), abs=5e-4)
    assert math.isnan(pct([])["p99"]) and pct([])["n"] == 0


def test_window_stats_counts_skips_overruns_and_states() -> None:
    # seq 0..9 at 10 ms; seq 4 and 5 were skipped by the runner; two overruns in the window
    frames = []
    overruns = 0
    for seq in (0, 1, 2, 3, 6, 7, 8, 9):
        overruns += seq == 6
        overruns += seq == 8
        frames.append((100.0 + seq * 0.01, {"seq": seq, "t": seq * 0.01 + (0.05 if seq >= 8 else 0.0),
                                            "state": "running" if seq < 8 else "hold",
                                            "timing": {"period_error_ms": seq * 0.1, "compute_ms": 1.0,
                                                       "overruns": overruns}}))
    w = _window_stats(frames, 100.0, 100.0 + 9 * 0.01 + 1e-9)
    assert w["periods"] == 8 and w["periods_skipped"] == 2 and w["overruns"] == 2
    assert w["states"] == {"running": 6, "hold": 2}
    assert w["default_threshold_stalls"] == 1 and w["max_gap_ms"] == pytest.approx(60.0)   # 7 -> 8: 60 ms
    assert w["period_error_ms"]["max"] == pytest.approx(0.9)
    assert w["period_error_ms"]["p50"] == pytest.approx(np.percentile([0, .1, .2, .3, .6, .7, .8, .9], 50), abs=1e-3)
    assert _window_stats(frames, 100.025, 100.065)["periods"] == 2          # seq 3 and 6 only


def test_rows_columns_round_trip() -> None:
    rows = [{"t_s": 0.01 * k, "alpha_deg": float("nan") if k == 2 else k * 0.5, "state": "running"} for k in range(5)]
    cols = rows_to_columns(rows)
    assert list(cols) == ["t_s", "alpha_deg", "state"] and len(cols["t_s"]) == 5
    back = columns_to_rows(cols)
    assert [r["state"] for r in back] == ["running"] * 5
    assert back[3] == rows[3] and math.isnan(back[2]["alpha_deg"])
    assert columns_to_rows(rows_to_columns([])) == []
