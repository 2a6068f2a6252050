"""Runtime benchmark: compute time per control period (with and without image tracking) on the
batch twin, and the real-time runner's period error on the monotonic clock.

Targets (issue: runtime): compute p99 ≤ 1 ms without image tracking, ≤ 4 ms with it; real-time
period error p99 ≤ 0.5 ms.  The compute figure includes the twin's own physics (and rendering
with images), which a hardware backend would not spend in the loop; both are reported.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from control.config import config_from_dict, deep_merge, load_config_dict


def _runtime(overlays: list | None, pose_source: str, realtime: bool):
    from control.runtime import build_runtime
    from control.trials import TrialDriver, TrialSpec

    cfg = config_from_dict(deep_merge(load_config_dict(overlays), {"loop": {"pose_source": pose_source}}))
    rt = build_runtime(cfg, seed=0, realtime=realtime, preset="water")
    rt.backend.twin.place_tip(np.array([0.0, 0.0, 0.30]))
    # a ±3° α sine at 0.75 Hz on the attitude controller, run as a trial (rows kept, as live trials do)
    rt.start_trial(TrialDriver(TrialSpec(name="bench", controller="attitude", duration_s=3600.0,
                                         reference={"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 0.75})))
    return rt


def _pct(a: list[float]) -> dict:
    x = np.asarray(a, dtype=float)
    return {"p50": round(float(np.percentile(x, 50)), 4), "p99": round(float(np.percentile(x, 99)), 4),
            "max": round(float(x.max()), 4), "n": int(x.size)}


def _compute(overlays, pose_source: str, n: int) -> dict:
    rt = _runtime(overlays, pose_source, realtime=False)
    total, loop_only = [], []
    for k in range(n):
        rt.clock.sleep_until(k * rt.period_s)
        t0 = time.perf_counter()
        frame = rt.step()
        total.append((time.perf_counter() - t0) * 1e3)
        # the loop's own sections, without the twin's physics/rendering inside the device calls
        loop_only.append(sum(v for s, v in frame.timing.sections_us.items() if s not in ("read", "write")) * 1e-3)
    rt.close()
    return {"step_ms": _pct(total[20:]), "sections_without_device_io_ms": _pct(loop_only[20:]),
            "sections_us": rt.timer.summary()}


def _realtime(overlays, seconds: float) -> dict:
    from control.runners import RealTimeRunner

    rt = _runtime(overlays, "twin_pose", realtime=True)
    runner = RealTimeRunner(rt)
    stop = threading.Event()
    timer = threading.Timer(seconds, stop.set)
    timer.start()
    runner.run(stop)
    rt.close()
    return runner.stats()


def run(quick: bool = False, config_overlays: list | None = None) -> dict:
    n = 300 if quick else 3000
    out = {
        "compute_without_images": _compute(config_overlays, "twin_pose", n),
        "compute_with_images": _compute(config_overlays, "images", n // 3 if quick else n),
        "realtime_period_error": _realtime(config_overlays, 5.0 if quick else 60.0),
        "targets": {"compute_p99_without_images_ms": 1.0, "compute_p99_with_images_ms": 4.0,
                    "period_error_p99_ms": 0.5},
    }
    return out
