"""The cameras and the tracker in a worker process: the same measurements as the in-loop image
path, each delivered exactly the configured camera latency after its capture, and the loop's
faults reach the worker.  Batch (simulated clock); the test waits for the worker's answers at
each tick (``settle``), the real-time loop never does."""

from __future__ import annotations

import numpy as np
import pytest

from control.camera_worker import WorkerImagePoseSource
from control.config import config_from_dict, deep_merge, load_config_dict
from control.frames import angles_from_n
from control.runtime import build_runtime
from control.trials import TrialDriver, TrialSpec


def _runtime(worker: bool, latency_s: float):
    cfg = config_from_dict(deep_merge(load_config_dict(), {
        "loop": {"pose_source": "images"}, "cameras": {"latency_s": latency_s},
        "twin": {"cameras": {"worker": worker}}}))
    rt = build_runtime(cfg, seed=2, realtime=False, preset="water")
    rt.backend.twin.place_tip(np.array([0.0, 0.0, 0.30]))
    rt.start_trial(TrialDriver(TrialSpec(name="w", controller="attitude", duration_s=60.0, pose_source="images",
                                         reference={"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 2.0})))
    return rt


def _run(rt, n: int) -> list[tuple[float, float, float, float, float]]:
    """(tick, capture time, measured − true α, measured − true β, measured α) (rad) of every
    measurement the loop took over n periods; the truth is the twin's pose at the capture time."""
    src, twin = rt.backend.pose, rt.backend.twin
    out = []
    for k in range(n):
        rt.clock.sleep_until(k * rt.period_s)
        if isinstance(src, WorkerImagePoseSource):
            src.settle()
        rt.step()
        m = rt.pose.last_meas
        if m is not None and m.valid and (not out or m.t_capture_s > out[-1][1]):
            a, b = angles_from_n(m.n_w, rt.pose.r_wh)
            n_true = twin.world_from_holder.apply_vector(twin.true_tip_pose_holder(max(m.t_capture_s, 0.0))[1])
            a0, b0 = angles_from_n(n_true, rt.pose.r_wh)
            out.append((k * rt.period_s, m.t_capture_s, a - a0, b - b0, a))
    return out


def _rms_deg(rows: list) -> float:
    return float(np.degrees(np.sqrt(np.mean([e_a**2 + e_b**2 for _, _, e_a, e_b, _ in rows]))))


@pytest.mark.parametrize("latency_s", [0.004, 0.012])
def test_worker_frames_match_the_in_loop_path_at_the_configured_latency(latency_s: float) -> None:
    rt_w, rt_l = _runtime(True, latency_s), _runtime(False, latency_s)
    try:
        assert isinstance(rt_w.backend.pose, WorkerImagePoseSource)
        assert not isinstance(rt_l.backend.pose, WorkerImagePoseSource)
        w, loop = _run(rt_w, 80), _run(rt_l, 80)
    finally:
        rt_w.close()
        rt_l.close()
    # the worker's first answer comes one period later (it is exposed after the first write)
    assert len(w) >= 75 and len(loop) >= 78
    for tick, cap, *_ in w:
        assert tick - cap == pytest.approx(latency_s, abs=1e-9)      # frame age at the tick = configured
    # against the truth at the capture time, the worker tracks as the in-loop path does
    assert _rms_deg(w) == pytest.approx(_rms_deg(loop), rel=0.1), (_rms_deg(w), _rms_deg(loop))
    swing_deg = float(np.degrees(np.ptp([a for *_, a in w])))
    assert swing_deg > 1.0, swing_deg                 # the tip moved (a 3 deg sine; the last frame may be near 0)


def test_camera_dropout_reaches_the_worker() -> None:
    rt = _runtime(True, 0.004)
    try:
        src = rt.backend.pose
        assert len(_run(rt, 20)) >= 15
        rt.backend.twin.faults.set(camera_dropout=True)
        n_before = src.delivered
        for k in range(20, 40):
            rt.clock.sleep_until(k * rt.period_s)
            src.settle()
            rt.step()
        # at most the exposure already in flight when the camera dropped out is delivered
        assert src.delivered - n_before <= 1
        rt.backend.twin.faults.clear()
        for k in range(40, 50):
            rt.clock.sleep_until(k * rt.period_s)
            src.settle()
            rt.step()
        assert src.delivered - n_before >= 8
    finally:
        rt.close()
    assert src.worker.proc.poll() is not None      # closed with the runtime


def run_real_time(rt, on_frame, stop, timeout_s: float = 120.0):
    """Run ``rt``'s real-time runner in a thread until ``on_frame`` sets ``stop`` (or ``timeout_s``
    passes); the runner, stopped."""
    import threading
    import time

    from control.runners import RealTimeRunner

    runner = RealTimeRunner(rt, on_frame=on_frame)
    th = threading.Thread(target=runner.run, args=(stop,), daemon=True)
    th.start()
    deadline = time.monotonic() + timeout_s
    while not stop.is_set() and time.monotonic() < deadline:
        stop.wait(0.5)
    stop.set()
    th.join(30.0)
    return runner


def test_real_time_loop_takes_worker_frames_never_early() -> None:
    """Real time (the live loop's path): the worker is the default there, the loop never waits
    for it, and a frame is taken at a tick at least the configured latency after its capture."""
    import threading


    cfg = config_from_dict(deep_merge(load_config_dict(), {"loop": {"pose_source": "images"}}))
    rt = build_runtime(cfg, seed=0, realtime=True, preset="water")
    latency = cfg.cameras.latency_s
    ages: list[float] = []
    stop = threading.Event()

    def on_frame(frame) -> None:
        m = rt.pose.last_valid
        if m is not None:
            ages.append(frame.t_s - m.t_capture_s)      # the pose's age at this tick
        if len(ages) >= 300:
            stop.set()

    try:
        assert isinstance(rt.backend.pose, WorkerImagePoseSource)
        runner = run_real_time(rt, on_frame, stop)
        src = rt.backend.pose
        assert src.delivered >= 20, (src.delivered, src.worker.dropped)
        assert min(ages) >= latency - 1e-9
        st = runner.stats()["pose_source"]
        assert st["pose_worker"] == "cameras" and st["delivered"] == src.delivered and st["alive"]
    finally:
        rt.close()
