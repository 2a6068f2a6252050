"""The runners: the real-time runner's deadlines and its garbage-collector handling, the cycle timer."""

from __future__ import annotations

import gc
import threading
import time

import numpy as np

from control.config import config_from_dict, deep_merge, load_config_dict
from control.cycle_timer import CycleTimer
from control.runners import RealTimeRunner
from control.runtime import SECTIONS, build_runtime


def test_cycle_timer_sections_and_summary() -> None:
    tm = CycleTimer(("a", "b"), window=4)
    sleeps = [(0.001, 0.002), (0.003, 0.001), (0.002, 0.002), (0.001, 0.001), (0.004, 0.003)]
    for sa, sb in sleeps:
        tm.start()
        with tm.section("a"):
            time.sleep(sa)
        with tm.section("b"):
            time.sleep(sb)
        total = tm.end()
        assert total == tm.marks_us["a"] + tm.marks_us["b"]
        assert tm.marks_us["a"] >= sa * 1e6 and tm.marks_us["b"] >= sb * 1e6
    s = tm.summary()
    # the window keeps the last 4 periods: the 1 ms "a" of the first is gone, the 4 ms of the last is the max
    assert set(s) == {"a", "b"} and s["a"]["max"] >= 4000.0 and s["b"]["max"] >= 3000.0
    assert s["a"]["p50"] <= s["a"]["p99"] <= s["a"]["max"]


def test_realtime_runner_keeps_gc_out_of_the_period() -> None:
    cfg = config_from_dict(deep_merge(load_config_dict(), {"loop": {"pose_source": "twin_pose"}}))
    rt = build_runtime(cfg, seed=0, realtime=True, preset="water")
    rt.backend.twin.place_tip(np.array([0.0, 0.0, 0.30]))
    seen: list[bool] = []
    runner = RealTimeRunner(rt, on_frame=lambda f: seen.append(gc.isenabled()), gc_every=10, gc_slack_s=0.002)
    assert gc.isenabled()
    try:
        runner.run(threading.Event(), max_periods=60)
    finally:
        rt.close()
    assert gc.isenabled() and gc.get_freeze_count() == 0       # restored afterwards
    assert len(seen) == 60 and not any(seen)                   # automatic collection off while running
    st = runner.stats()
    assert st["periods"] == 60 and st["gc"]["collections"] >= 1  # collected in slack time instead
    assert set(st["sections_us"]) == set(SECTIONS)
    assert st["pose_source"]["pose_worker"] is None            # the twin pose: no worker process
    assert runner.rt.last_frame is not None and runner.rt.last_frame.timing.period_error_ms is not None
