"""Stereo tracking benchmark: ms per stereo pair of 1440×1080 frames for full-frame search and
ROI tracking (window around the last blob, full frame when lost), the twin's rendering time
per stereo pair, and the accuracy over random poses (position / direction / tip-angle RMS).
Targets: tracking p99 ≤ 3 ms per pair with ROI tracking on one core; rendering ≤ 2 ms per pair."""

from __future__ import annotations

import time

import cv2
import numpy as np

from control.config import load_config
from control.devices import StereoFrame
from control.frames import angles_from_n, n_from_angles, rotation_angle_deg
from control.tracking.camera_model import StereoCalibration
from control.tracking.tracker import StereoTracker
from control.twin.cameras import StereoRenderer


def _ms(samples_s: list[float], target_ms: float | None = None) -> dict:
    s = np.asarray(samples_s) * 1e3
    out = {"n": int(s.size), "p50_ms": round(float(np.median(s)), 3), "p99_ms": round(float(np.percentile(s, 99)), 3),
           "max_ms": round(float(s.max()), 3)}
    if target_ms is not None:
        out["target_p99_ms"] = target_ms
        out["meets_target"] = bool(out["p99_ms"] <= target_ms)
    return out


def _trajectory(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth tip motion periodic over ``n`` frames (α ±30° once, β ±25° twice per period),
    lever 10 mm about the origin, so the frames can be replayed cyclically."""
    ph = 2 * np.pi * np.arange(n) / n
    a = np.radians(30.0) * np.sin(ph)
    b = np.radians(25.0) * np.sin(2 * ph + 0.7)
    ns = np.array([n_from_angles(ai, bi, np.eye(3)) for ai, bi in zip(a, b, strict=True)])
    return 0.010 * ns + np.array([0.002, -0.001, 0.0]), ns


def accuracy(renderer: StereoRenderer, tracker: StereoTracker, n: int, seed: int = 0,
             max_angle_deg: float = 45.0) -> dict:
    """Errors over ``n`` random poses (magnet fully visible), each tracked from scratch."""
    rng = np.random.default_rng(seed)
    e_p, e_n, e_a, e_b, wrong, invalid = [], [], [], [], 0, 0
    for k in range(n):
        a, b = np.radians(rng.uniform(-max_angle_deg, max_angle_deg, 2))
        nn = n_from_angles(a, b, np.eye(3))
        p = 0.010 * nn + rng.uniform(-0.01, 0.01, 3)
        left, right = renderer.render(k, p, nn)
        tracker.reset()
        m = tracker.track(StereoFrame(left, right, 0.01 * k, k))
        if not m.valid:
            invalid += 1
            continue
        wrong += int(m.n_h @ nn < 0)
        e_p.append(np.linalg.norm(m.p_h_m - p))
        e_n.append(rotation_angle_deg(m.n_h, nn))
        am, bm = angles_from_n(m.n_h, np.eye(3))
        e_a.append(np.degrees(am - a))
        e_b.append(np.degrees(bm - b))

    def rms(x: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(x)))) if x else float("nan")

    return {"poses": n, "invalid": invalid, "wrong_sign": wrong,
            "position_rms_mm": round(rms(e_p) * 1e3, 5), "position_max_mm": round(float(np.max(e_p)) * 1e3, 5),
            "direction_rms_deg": round(rms(e_n), 5), "direction_max_deg": round(float(np.max(e_n)), 5),
            "alpha_rms_deg": round(rms(e_a), 5), "beta_rms_deg": round(rms(e_b), 5),
            "targets": "position ≤ 0.1 mm, direction ≤ 0.1°, α/β ≤ 0.1° RMS"}


def area_of_interest(renderer: StereoRenderer, calib: StereoCalibration, cfg, p: np.ndarray, ns: np.ndarray,  # type: ignore[no-untyped-def]
                     n: int) -> dict:
    """The loop's image path: the twin renders the windows the tracker asks for, the tracker
    works on them (``StereoTracker.next_windows``), wall and CPU (thread) time per pair.
    Target: tracking ≤ 1.5 ms per pair (p99, one core)."""
    from control.twin.cameras import clip_window

    tracker = StereoTracker(calib, cfg.tracking)
    tracker.set_background(*renderer.background())
    t_r, t_t, c_r, c_t, valid = [], [], [], [], 0
    for k in range(n):
        wins = tracker.next_windows()
        w0, c0 = time.perf_counter(), time.thread_time()
        left, right = renderer.render(k, p[k % len(p)], ns[k % len(p)], windows=wins)
        w1, c1 = time.perf_counter(), time.thread_time()
        org = [clip_window(None if wins is None else wins[c], calib.left.width, calib.left.height)[:2]
               for c in range(2)]
        m = tracker.track(StereoFrame(left, right, k / cfg.cameras.rate_hz, k, org[0], org[1]))
        t_r.append(w1 - w0)
        c_r.append(c1 - c0)
        t_t.append(time.perf_counter() - w1)
        c_t.append(time.thread_time() - c1)
        valid += int(m.valid)
    return {"render_area_of_interest": {**_ms(t_r), "cpu": _ms(c_r)},
            "track_area_of_interest": {**_ms(t_t, 1.5), "cpu": _ms(c_t, 1.5), "valid_fraction": round(valid / n, 4)}}


def worker_thread_cost(cfg, seconds: float) -> dict:  # type: ignore[no-untyped-def]
    """Why the image path is not a thread of the loop process: the live loop's step (twin_pose,
    100 Hz on the monotonic clock) with and without a thread rendering and tracking an area of
    interest pair every 10 ms beside it (the GIL is shared; switch interval 1 ms as in the loop
    process)."""
    import sys
    import threading

    from control.config import config_from_dict, deep_merge
    from control.runtime import build_runtime
    from control.twin.cameras import TwinStereoCamera

    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.001)
    lcfg = config_from_dict(deep_merge(cfg.model_dump(mode="json"), {"loop": {"pose_source": "twin_pose"}}))
    rt = build_runtime(lcfg, seed=0, realtime=True)
    n = np.array([0.1, 0.05, 1.0]) / np.linalg.norm([0.1, 0.05, 1.0])
    cam = TwinStereoCamera(cfg.cameras, cfg.cameras.render, lambda _t: (0.01 * n, n), seed=1, latency_s=0.0)
    cam.connect()
    tracker = StereoTracker(StereoCalibration.from_config(cfg.cameras), cfg.tracking)
    tracker.set_background(*cam.background())
    stop, pairs = threading.Event(), [0]

    def worker() -> None:
        k = 0
        while not stop.is_set():
            frame = cam.grab(0.01 * k)
            k += 1
            if frame is not None:
                tracker.track(frame)
                cam.set_windows(tracker.next_windows())
                pairs[0] += 1
            time.sleep(0.01)

    def loop(duration_s: float) -> list[float]:
        clock, period, out = rt.clock, rt.period_s, []
        t0 = clock.now()
        for k in range(int(duration_s / period)):
            clock.sleep_until(t0 + k * period)
            w = time.perf_counter()
            rt.step()
            out.append(time.perf_counter() - w)
        return out

    try:
        loop(1.0)
        alone = loop(seconds)
        th = threading.Thread(target=worker, daemon=True)
        th.start()
        beside = loop(seconds)
        stop.set()
        th.join()
    finally:
        rt.close()
        sys.setswitchinterval(switch)
    return {"loop_step_alone": _ms(alone), "loop_step_with_camera_thread": _ms(beside),
            "camera_thread_pairs_per_s": round(pairs[0] / seconds, 1)}


def run(quick: bool = False, config_overlays: list | None = None) -> dict:
    cv2.setNumThreads(1)       # one core, as in the target
    cfg = load_config(config_overlays or [])
    calib = StereoCalibration.from_config(cfg.cameras)
    renderer = StereoRenderer(calib, cfg.cameras.render, seed=1)
    n_frames, n = 60, (200 if quick else 1500)    # 60 distinct pairs (≈ 190 MB), replayed cyclically
    p, ns = _trajectory(n_frames)
    images = []
    t_render = []
    for k in range(n):
        t0 = time.perf_counter()
        left, right = renderer.render(k, p[k % n_frames], ns[k % n_frames])
        t_render.append(time.perf_counter() - t0)
        if k < n_frames:
            images.append((left, right))
    out: dict = {"frame": f"{calib.left.width}x{calib.left.height} x2", "render_per_pair": _ms(t_render, 2.0)}
    for name, use_roi in (("track_full_frame", False), ("track_roi", True)):
        tracker = StereoTracker(calib, cfg.tracking.model_copy(update={"use_roi": use_roi}))
        tracker.set_background(*renderer.background())
        times, valid = [], 0
        for k in range(n):
            frame = StereoFrame(*images[k % n_frames], k / cfg.cameras.rate_hz, k)
            t0 = time.perf_counter()
            m = tracker.track(frame)
            times.append(time.perf_counter() - t0)
            valid += int(m.valid)
        out[name] = {**_ms(times, 3.0 if use_roi else None), "valid_fraction": round(valid / n, 4)}
    out.update(area_of_interest(renderer, calib, cfg, p, ns, n))
    out["camera_thread_in_the_loop_process"] = worker_thread_cost(cfg, 2.0 if quick else 8.0)
    tracker = StereoTracker(calib, cfg.tracking)
    tracker.set_background(*renderer.background())
    out["accuracy"] = accuracy(renderer, tracker, 60 if quick else 300)
    cv2.setNumThreads(-1)
    return out
