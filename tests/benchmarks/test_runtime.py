"""benchmarks/runtime.py: the printed summary puts each figure beside its target and verdict."""

from __future__ import annotations

from benchmarks.runtime import TARGETS, summary


def _rt(compute_p99: float, period_p99: float, overruns: int) -> dict:
    return {"periods": 500, "overruns": overruns, "compute_ms": {"p50": 0.5, "p99": compute_p99, "max": 3.0},
            "period_error_ms": {"p50": 0.01, "p99": period_p99, "max": 1.0},
            "sections_us": {"read": {"p50": 101.0, "p99": 202.0}},
            "pose_age_when_first_used_ms": {"p50": 4.0, "p99": 4.1, "max": 14.0, "n": 400},
            "camera_latency_ms": 4.0, "pose_source": {"pose_worker": "cameras", "delivered": 400, "late": 1,
                                                                "dropped": 0}}


def _where(start_up_s: float, loop_us: float) -> dict:
    return {"phases_s": {"interpreter_and_imports": 0.6, "start_up": start_up_s, "loop": 1.0, "outputs": 0.3},
            "per_period_us": {"loop_wall": loop_us, "read": 95.0}}


def test_summary_prints_each_target_with_its_verdict() -> None:
    comp = {"step_ms": {"p50": 0.5, "p99": 0.9}, "sections_us": {"read": {"p50": 88.0, "p99": 240.0}}}
    out = {"load_average_before": [0.5], "load_average_after": [0.6], "cpu_count": 2, "targets": TARGETS,
           "machine_floor": {"scheduling": "SCHED_FIFO 10", "period_error_ms": {"p50": 0.0, "p99": 0.7, "max": 1.0}},
           "compute_twin_pose": comp, "compute_images": comp,
           "realtime_twin_pose": _rt(0.8, 0.9, 0), "realtime_images": _rt(2.5, 0.3, 3),
           "trial_speed_twin_pose": {"duration_s": 20.0, "wall_s": 2.0, "x_realtime": 10.0, "cpu_s": 1.6,
                                     "x_realtime_cpu": 12.5, **_where(0.4, 610.0)},
           "trial_speed_images": {"duration_s": 20.0, "wall_s": 3.0, "x_realtime": 6.7, "cpu_s": 2.9,
                                  "x_realtime_cpu": 6.9, **_where(1.2, 2400.0)}}
    text = "\n".join(summary(out))
    assert "[twin_pose] real time 500 periods: compute p50/p99/max 0.500/0.800/3.000 ms" in text
    assert "0.800/3.000 ms (target p99 ≤ 1.0 ms: PASS)" in text
    assert "(target p99 ≤ 2.0 ms: FAIL), overruns 3 (target 0: FAIL)" in text
    assert "floor p99 0.700 (target ≤ 0.5 ms: FLOOR)" in text        # the empty loop misses 0.5 ms itself
    assert "period error p99 0.300 ms, floor p99 0.700 (target ≤ 0.5 ms: PASS)" in text
    assert "pose worker {'pose_worker': 'cameras', 'delivered': 400" in text
    assert "configured camera latency 4 ms" in text and "read 101/202" in text and "read 88/240" in text
    assert "10.0x real time (target ≥ 100x: FAIL)" in text and "6.7x real time (target ≥ 5x: PASS)" in text
    assert "1.60 s of CPU = 12.5x" in text and "2.90 s of CPU = 6.9x" in text
    assert ("[twin_pose] where it goes (s): interpreter_and_imports 0.60, start_up 0.40, loop 1.00, outputs 0.30;"
            " per period (µs, p50 of the sections): loop_wall 610, read 95") in text
    assert "[images] where it goes (s): interpreter_and_imports 0.60, start_up 1.20" in text
