"""Pure helpers of the live-loop benchmark (``benchmarks/server.py``, ``benchmarks/floor.py``) and
``emns bench``'s discovery of the benchmarks folder.  Oracles: numpy percentiles of the synthetic
samples, and counts worked out by hand for the synthetic frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.floor import floor_stats
from benchmarks.server import TARGETS, period_verdict, summary, window_stats
from benchmarks.timing import pct
from server.commands.bench import find_repo


def test_pct_matches_numpy() -> None:
    x = np.random.default_rng(3).exponential(2.0, 501)
    got = pct(x, (50, 95, 100))
    assert got["n"] == 501
    assert got["p50"] == pytest.approx(np.percentile(x, 50), abs=5e-4)
    assert got["p95"] == pytest.approx(np.percentile(x, 95), abs=5e-4)
    assert got["max"] == pytest.approx(x.max(), abs=5e-4)
    assert math.isnan(pct([])["p99"]) and pct([])["n"] == 0


def synthetic_frames() -> list[tuple[float, dict]]:
    """seq 0..9 at 10 ms; seq 4 and 5 skipped by the runner; overruns at seq 6 and 8; a 60 ms
    gap 7 -> 8; seq 2 and 6 hit the current limit (constrained allocation)."""
    frames, overruns = [], 0
    for seq in (0, 1, 2, 3, 6, 7, 8, 9):
        overruns += seq in (6, 8)
        frames.append((100.0 + seq * 0.01, {
            "seq": seq, "t": seq * 0.01 + (0.05 if seq >= 8 else 0.0),
            "state": "running" if seq < 8 else "hold",
            "faults": [{"code": "overruns"}] if seq == 9 else [],
            "allocation": {"method": "pinv", "active_constraint": seq in (2, 6), "solve_us": 10.0 * (seq + 1)},
            "timing": {"period_error_ms": seq * 0.1, "compute_ms": 1.0 + seq, "overruns": overruns,
                       "sections_us": {"read": 100.0 + seq, "allocate": 200.0 + 10 * seq}}}))
    return frames


def test_window_stats_counts_skips_overruns_sections_and_allocation() -> None:
    frames = synthetic_frames()
    w = window_stats(frames, 100.0, 100.0 + 9 * 0.01 + 1e-9)
    seqs = [0, 1, 2, 3, 6, 7, 8, 9]
    assert w["periods"] == 8 and w["periods_skipped"] == 2 and w["overruns"] == 2 and w["expected_periods"] == 9
    assert w["states"] == {"running": 6, "hold": 2} and w["faults_seen"] == ["overruns"]
    assert w["default_threshold_stalls"] == 1 and w["max_gap_ms"] == pytest.approx(60.0)   # 7 -> 8: 60 ms
    assert w["period_error_ms"]["max"] == pytest.approx(0.9)
    assert w["period_error_ms"]["p50"] == pytest.approx(np.percentile([0.1 * s for s in seqs], 50), abs=1e-3)
    assert w["compute_ms"]["p99"] == pytest.approx(np.percentile([1.0 + s for s in seqs], 99), abs=1e-3)
    assert set(w["sections_us"]) == {"read", "allocate"}
    assert w["sections_us"]["allocate"]["p99"] == pytest.approx(np.percentile([200 + 10 * s for s in seqs], 99),
                                                                abs=1e-3)
    assert w["allocation_solve_us"]["n"] == 8
    assert w["constrained_solve_us"]["n"] == 2 and w["constrained_solve_us"]["max"] == pytest.approx(70.0)
    # the allocate section of the running periods that solved, by active limit (seq 2, 6 | 0, 1, 3, 7)
    assert w["allocate_constrained_us"]["n"] == 2 and w["allocate_constrained_us"]["max"] == pytest.approx(260.0)
    assert w["allocate_constrained_us"]["p50"] == pytest.approx(240.0)
    assert w["allocate_unconstrained_us"]["n"] == 4 and w["allocate_unconstrained_us"]["max"] == pytest.approx(270.0)
    assert window_stats(frames, 100.025, 100.065)["periods"] == 2          # seq 3 and 6 only
    empty = window_stats(frames, 200.0, 201.0)
    assert empty["periods"] == 0 and empty["overruns"] == 0 and math.isnan(empty["compute_ms"]["p99"])


def test_period_verdict_names_the_floor() -> None:
    assert period_verdict(0.4, floor_p99_ms=0.1, target_ms=0.5) == "PASS"
    assert period_verdict(0.8, floor_p99_ms=0.1, target_ms=0.5) == "FAIL"      # the machine allowed 0.5
    assert period_verdict(0.8, floor_p99_ms=0.7, target_ms=0.5) == "FLOOR"     # it did not


def test_floor_stats() -> None:
    late = [0.0, 0.1, 0.2, 0.6, 1.0]
    s = floor_stats(late)
    assert s["late_over_0p5ms_fraction"] == pytest.approx(0.4)
    assert s["period_error_ms"]["max"] == pytest.approx(1.0)
    assert s["period_error_ms"]["p99"] == pytest.approx(np.percentile(late, 99), abs=1e-3)


def test_summary_prints_each_target_with_its_verdict() -> None:
    frames = synthetic_frames()
    stats = window_stats(frames, 100.0, 100.1)
    clients = {"seconds": 1.0, "viewers": 8, "rest_hz": 10.0, "cpu_cores": {"server": 0.1},
               "fresh_frame_latency_ms": pct([1.0, 2.0], (50, 95, 99, 100)), "viser_messages_per_s": 5.0,
               "slow_client_frame_age_ms": pct([], (50, 100)), "operator_ack_rtt_ms": pct([], (50, 95, 100)),
               "operator_commands_refused": 0}
    run = {"pose_source": "twin_pose", "startup_s": 3.0, "loop_scheduling": "SCHED_FIFO 50",
           "budget": {**stats, **clients}, "web_load": {**stats, **clients}, "steering": {**stats, **clients},
           "camera_latency_ms": 4.0}
    lines = summary(run, {"period_error_ms": {"p50": 0.0, "p99": 0.05, "max": 0.1}})
    text = "\n".join(lines)
    compute = next(ln for ln in lines if "loop compute" in ln)
    assert f"≤ {TARGETS['compute_p99_ms']['twin_pose']} ms: FAIL" in compute     # p99 ≈ 9.9 ms
    assert "overruns 2 (target 0: FAIL)" in text
    assert "floor p99 0.050 ms (target p99 ≤ 0.5 ms: FAIL)" in text             # p99 0.89 ms, floor allowed it
    assert "allocate p99" in text and "constrained solves 2" in text
    assert "web load allocation (operator in attitude, states {'running': 6, 'hold': 2}): allocate p99 289 µs" in text
    assert "(target ≤ 150 µs: FAIL), solve p50/p99 55/99 µs" in text    # solve_us 10 (seq + 1)
    assert "the loop is idle in this phase" not in text
    steer = next(ln for ln in lines if "steering" in ln)
    assert "33 % of the solved periods with the current limit active" in steer          # 2 of 6
    assert "allocate p50/p99/max constrained 240.000/259.600/260.000 µs (target p99 ≤ 150 µs: FAIL)" in steer
    assert "unconstrained 220.000/" in steer and "floor p50/p99/max 0.000/0.050/0.100 ms" in steer
    assert "read 104/109" in text                                                # section p50/p99 in µs
    assert "configured camera latency 4 ms" in text
    assert "before -> after" not in text                                        # the before is the images run's
    images = "\n".join(summary({**run, "pose_source": "images"}, {"period_error_ms": {"p50": 0.0, "p99": 0.05,
                                                                                        "max": 0.1}}))
    # every section, the before beside this run's p50/p99 (a section the issue did not list: ?)
    assert "track 4497 -> ?" in images and "read 352 -> 104/109" in images and "allocate 428 -> " in images
    assert "compute p50/p99/max 5.5/8.6/12.8 -> " in images and "overruns per minute 15.0 -> 120.0" in images


def test_find_repo(tmp_path: Path) -> None:
    here = find_repo(None)
    assert here is not None and (here / "benchmarks" / "server.py").is_file()
    assert find_repo(tmp_path) is None                                           # no benchmarks/ there
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "__init__.py").write_text("SUITES = []\n")
    assert find_repo(tmp_path) == tmp_path.resolve()


def test_pose_age_is_taken_at_the_first_period_with_a_new_capture() -> None:
    # captures at 6, 16, 26 ms (4 ms latency): seen at ticks 10, 20, 30 ms; the one at 26 ms only at
    # 40 ms (a late frame: 14 ms); the first capture seen is not counted (no previous one to change from)
    caps = {10: (0.006, 4.0), 20: (0.016, 4.0), 30: (0.016, 14.0), 40: (0.026, 14.0), 50: (0.046, 4.0)}
    frames = [(100.0 + ms * 1e-3, {"seq": i, "t": ms * 1e-3, "state": "idle", "timing": {},
                                   "tip": {"meas_t": c, "age_ms": a}})
              for i, (ms, (c, a)) in enumerate(caps.items())]
    s = window_stats(frames, 100.0, 101.0)["pose_age_at_delivery_ms"]
    assert s["n"] == 3 and s["max"] == pytest.approx(14.0) and s["p50"] == pytest.approx(4.0)
