"""Twin benchmark: wall-clock µs per simulated 10 ms loop period (one coil write, one coil read,
one pose) in batch mode, without rendering (target ≤ 50 µs: ≥ 200× real time) and with both
cameras rendered at 100 Hz, full frame and in the tracker's areas of interest (target ≤ 2000 µs:
≥ 5× real time)."""

from __future__ import annotations

import numpy as np

from benchmarks.timing import summary_us
from control.config import load_config
from control.twin.system import TwinSystem


def _period_times_us(system: TwinSystem, n: int, render: bool, roi: bool = False) -> np.ndarray:
    import time

    rng = np.random.default_rng(0)
    currents = rng.uniform(-5.0, 5.0, (n, system.n_coils))
    period = system.loop_period_s
    out = np.empty(n)
    t = system.t_s
    cams = system.device("cameras") if render else None
    tracker = None
    if cams is not None:
        cams.connect()
        if roi:
            from control.tracking.camera_model import StereoCalibration
            from control.tracking.tracker import StereoTracker

            tracker = StereoTracker(StereoCalibration.from_config(system.cfg.cameras), system.cfg.tracking)
            tracker.set_background(*cams.background())
    for k in range(n):
        t = round(t + period, 9)
        t0 = time.perf_counter_ns()
        if cams is not None:
            frame = cams.grab(t)
            if tracker is not None and frame is not None:   # the tracker picks the next windows
                tracker.track(frame)
                cams.set_windows(tracker.next_windows())
        else:
            system.pose_frame(t)
        system.coils.read(t)
        system.coils.write(currents[k], t)
        out[k] = (time.perf_counter_ns() - t0) * 1e-3
    return out


def run(quick: bool = False, config_overlays: list | None = None) -> dict:
    cfg = load_config(config_overlays)
    n = 300 if quick else 3000
    out: dict = {}
    s = TwinSystem(cfg, seed=0)
    _period_times_us(s, 50, render=False)
    no_render = _period_times_us(s, n, render=False)
    out["step_10ms_no_render"] = summary_us(no_render)
    out["step_10ms_no_render"]["target_median_us"] = 50.0
    out["step_10ms_no_render"]["realtime_factor"] = round(1e4 / float(np.median(no_render)), 1)
    s.coils.write(np.zeros(s.n_coils), s.t_s)
    sync_only = []
    import time
    for _ in range(n):
        t0 = time.perf_counter_ns()
        s.sync(s.t_s + 0.01)
        sync_only.append((time.perf_counter_ns() - t0) * 1e-3)
    out["sync_10ms_physics_only"] = summary_us(np.array(sync_only))
    m = 30 if quick else 300
    for name, roi in (("step_10ms_two_cameras_100hz", False), ("step_10ms_two_cameras_roi_tracked_100hz", True)):
        sc = TwinSystem(cfg, seed=0)
        _period_times_us(sc, 5, render=True, roi=roi)
        rendered = _period_times_us(sc, m, render=True, roi=roi)
        out[name] = summary_us(rendered)
        out[name]["target_median_us"] = 2000.0
        out[name]["realtime_factor"] = round(1e4 / float(np.median(rendered)), 1)
    return out
