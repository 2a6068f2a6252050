"""Fluoroscopy with the C-arm in the exposure worker process (the live loop's path,
``WorkerFluoroscopyPoseSource``): the loop takes each exposure at the same tick, with the same
capture time, as the in-period batch path (``capture + latency_s``), the pose shows the twin's
truth at its capture time, the loop process never renders or reconstructs (both are made to fail
there), and the display reads the exposure the worker sent back.  Batch (simulated clock); the
test waits for the worker's answers at each tick (``settle``), the real-time loop never does."""

from __future__ import annotations

import os

import numpy as np
import pytest

import control.fluoroscopy.source as fluoro_source
from control.config import config_from_dict, deep_merge, load_config_dict
from control.fluoroscopy.display import display_frame
from control.fluoroscopy.source import FluoroscopyPoseSource, WorkerFluoroscopyPoseSource
from control.runtime import build_runtime
from control.trials import TrialDriver, TrialSpec

N_TICKS = 120


def _runtime(worker: bool):
    cfg = config_from_dict(deep_merge(load_config_dict(), {
        "loop": {"pose_source": "fluoroscopy"}, "safety": {"pose_loss_ms": 200.0}, "fluoroscopy": {"worker": worker}}))
    rt = build_runtime(cfg, seed=3, realtime=False, preset="water")
    rt.backend.twin.place_tip(np.array([0.0, 0.0, 0.44]))
    rt.start_trial(TrialDriver(TrialSpec(name="w", controller="attitude", duration_s=60.0, pose_source="fluoroscopy",
                                         reference={"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 2.0})))
    return rt


def _run(rt) -> list[tuple[float, float, float, float]]:
    """(tick, capture time, angle to the truth at capture, angle to the truth at the tick) (deg)
    of each new measurement the loop took."""
    src, twin = rt.backend.pose, rt.backend.twin
    out: list[tuple[float, float, float, float]] = []
    for k in range(N_TICKS):
        t = k * rt.period_s
        rt.clock.sleep_until(t)
        if isinstance(src, WorkerFluoroscopyPoseSource):
            src.settle()
        rt.step()
        m = rt.pose.last_meas
        if m is not None and m.valid and (not out or m.t_capture_s > out[-1][1]):
            def err_deg(t_s: float, n_w: np.ndarray = m.n_w) -> float:
                n_true = twin.world_from_holder.apply_vector(twin.true_tip_pose_holder(t_s)[1])
                return float(np.degrees(np.arccos(np.clip(n_w @ n_true, -1.0, 1.0))))
            out.append((round(t, 6), m.t_capture_s, err_deg(m.t_capture_s), err_deg(t)))
    return out


@pytest.fixture(scope="module")
def runs():
    mp = pytest.MonkeyPatch()
    rt_l = _runtime(False)
    try:
        assert isinstance(rt_l.backend.pose, FluoroscopyPoseSource)
        in_period = _run(rt_l)
    finally:
        rt_l.close()

    def not_in_the_loop(*_a, **_k):
        raise AssertionError("the loop process rendered or reconstructed an exposure")

    # from here on, the loop process cannot render nor reconstruct; the worker (its own process) can
    mp.setattr(fluoro_source, "render", not_in_the_loop)
    mp.setattr(fluoro_source, "reconstruct", not_in_the_loop)
    rt_w = _runtime(True)
    try:
        src = rt_w.backend.pose
        assert isinstance(src, WorkerFluoroscopyPoseSource)
        yield in_period, _run(rt_w), src, display_frame(src, 0)
    finally:
        rt_w.close()
        mp.undo()
    assert src.worker.proc.poll() is not None          # closed with the runtime


def test_worker_delivers_at_the_in_period_ticks_and_capture_times(runs) -> None:
    in_period, worker, src, _ = runs
    lat, period = src.cfg.latency_s, 0.01
    assert len(worker) >= 15, worker                    # 1.2 s at 15 frames/s, the first at 60 ms
    # the same (tick, capture time) pairs: same capture grid k / 15 Hz, same latency
    assert [(t, c) for t, c, *_ in worker] == [(t, c) for t, c, *_ in in_period]
    for tick, cap, *_ in worker:
        assert cap * src.rate_hz == pytest.approx(round(cap * src.rate_hz), abs=1e-9)
        assert lat - 1e-9 <= tick - cap < lat + period
    assert src.delivered == len(worker) and src.late == 0 and src.worker.dropped == 0
    st = src.stats()
    assert st["alive"] and st["worker_pid"] != os.getpid()


def test_worker_pose_is_the_truth_at_its_capture_time(runs) -> None:
    _, worker, _, _ = runs
    at_capture = np.array([e for *_, e, _ in worker])
    at_tick = np.array([e for *_, e in worker])
    print(f"worker pose vs truth: at capture median {np.median(at_capture):.3f} deg, "
          f"at the delivering tick {np.median(at_tick):.3f} deg")
    assert np.median(at_capture) < 0.3                 # the reconstruction's noise at 30 nGy (~0.1 deg)
    assert np.median(at_capture) < np.median(at_tick)  # it shows the capture time, not the tick


def test_display_reads_the_worker_exposure(runs) -> None:
    _, worker, src, rep = runs
    ex = src.last_exposure
    assert rep["ok"] and rep["views"] is not None and rep["index"] == ex.index
    assert ex.t_capture_s == worker[-1][1] and ex.compute_s > 0.0
    for view, roi in zip(rep["views"], ex.rois, strict=True):
        assert view["shape"] == [roi.size, roi.size] and view["overlay"] is not None


def test_real_time_loop_takes_worker_exposures_at_capture_plus_latency(monkeypatch: pytest.MonkeyPatch) -> None:
    """Real time (``emns serve``'s path): the worker is the default there, the loop process never
    renders, and each exposure is taken at a tick at least ``latency_s`` after its capture, with
    a capture time on the 15 Hz frame grid."""
    import threading

    from tests.control.test_camera_worker import run_real_time

    def not_in_the_loop(*_a, **_k):
        raise AssertionError("the loop process rendered or reconstructed an exposure")

    monkeypatch.setattr(fluoro_source, "render", not_in_the_loop)
    monkeypatch.setattr(fluoro_source, "reconstruct", not_in_the_loop)
    cfg = config_from_dict(deep_merge(load_config_dict(), {"loop": {"pose_source": "fluoroscopy"},
                                                           "safety": {"pose_loss_ms": 200.0}}))
    rt = build_runtime(cfg, seed=0, realtime=True, preset="water")
    taken: dict[float, float] = {}                      # capture time -> the first tick that had it
    stop = threading.Event()

    def on_frame(frame) -> None:
        m = rt.pose.last_valid
        if m is not None:
            taken.setdefault(m.t_capture_s, frame.t_s)
        if len(taken) >= 6:
            stop.set()

    try:
        src = rt.backend.pose
        assert isinstance(src, WorkerFluoroscopyPoseSource)
        runner = run_real_time(rt, on_frame, stop)
        assert len(taken) >= 6, (taken, src.stats())
        for cap, tick in taken.items():
            assert cap * src.rate_hz == pytest.approx(round(cap * src.rate_hz), abs=1e-6)
            assert tick - cap >= cfg.fluoroscopy.latency_s - 1e-9, (cap, tick)
        st = runner.stats()["pose_source"]
        assert st["pose_worker"] == "fluoroscopy"
        assert st["alive"] and st["worker_pid"] != os.getpid() and st["delivered"] == src.delivered
        print(f"real time: {st}")
        assert st["exposure_ms"] > 0.0
    finally:
        rt.close()
