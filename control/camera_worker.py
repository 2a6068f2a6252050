"""The twin's cameras and the tracker in their own process, shaped like hardware
(docs/architecture.md §5).

A real camera exposes at its trigger and delivers the frame some milliseconds later; the
control loop never waits for it.  Here the loop process keeps the physics and, after each
period's write, sends the worker the TRUE pose at the next exposure time (the physics up to the
next tick depends only on commands already written; the trigger leads the tick by the camera
latency, ``control.twin.delays.trigger_phase_s``).  The worker renders the stereo pair in the
area of interest, tracks it (``StereoTracker``, whose next windows go back to its cameras) and
returns a time-stamped holder-frame measurement.  The loop takes it once it is delivered,
``capture + latency_s`` (at 100 Hz: at the next tick, exactly the configured latency old); a
result that comes later than that is delivered late, never early.

Why a process: a render/track thread in the loop process takes the GIL from the loop (step p50
0.75 → 4.9 ms measured); a process costs one small message each way per frame.  The worker is
started with ``subprocess`` (the loop process is itself a daemonic child, which may not have
``multiprocessing`` children); it exits when its pipe closes.  Under SCHED_FIFO it runs one
priority below the loop, so it preempts the web server but never the loop.

Frames are rendered and tracked by the same code as the in-loop path (``ImagePoseSource``: the
deterministic batch path), frame for frame: same renderer, seed and frame index.

The mechanism is generic: a *setup* (picklable, sent first) builds the worker's *job*, whose
``answer`` turns one exposure request into one answer.  Here the job is the stereo cameras and
the tracker; ``control.fluoroscopy.source`` hosts the biplane C-arm the same way (render both
X-ray views and reconstruct).  ``WorkerPoseSource`` is the loop side both share: the exposure
schedule, the delivery at ``capture + latency`` and the counters.
"""

from __future__ import annotations

import contextlib
import math
import os
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, ClassVar

import numpy as np

from control.pose_source import PoseMeasurement, PoseSource, RegisteredPoseSource

#: exposures in flight at most; more are dropped (as a camera drops frames the host cannot take)
MAX_IN_FLIGHT = 3
_E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class WorkerSetup:
    """What the worker builds its cameras and tracker from (picklable)."""

    cameras_cfg: Any            # control.tracking.config.CamerasConfig
    render_cfg: Any             # TwinRenderConfig, refraction resolved
    tracking_cfg: Any           # TrackingConfig
    seed: int
    rate_hz: float
    latency_s: float
    phase_s: float
    rt_priority: int | None     # SCHED_FIFO priority for the worker; None: normal scheduling

    def build(self) -> _StereoJob:
        """In the worker: the cameras and the tracker."""
        return _StereoJob(self)


@dataclass(frozen=True)
class Exposure:
    """One exposure request: frame index, capture time (s), TRUE pose in H, camera faults."""

    k: int
    t_capture_s: float
    p_h_m: tuple[float, float, float]
    n_h: tuple[float, float, float]
    freeze: bool
    outlier_prob: float
    outlier_offset_m: float


@dataclass(frozen=True)
class TrackedFrame:
    """The worker's answer: the tracker's measurement in H and what it took (s of wall time)."""

    k: int
    t_capture_s: float
    p_h_m: tuple[float, float, float]
    n_h: tuple[float, float, float]
    valid: bool
    reason: str
    reprojection_px: float
    processing_s: float


def _own_scheduling(rt_priority: int | None) -> None:
    """Leave the loop's SCHED_FIFO (inherited) for ``rt_priority`` or normal scheduling, and the
    loop's pinned CPU (inherited) for the others."""
    if not hasattr(os, "sched_setscheduler"):
        return
    n_cpu = os.cpu_count() or 1
    mine = os.sched_getaffinity(0)
    if len(mine) == 1 and n_cpu >= 3:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, set(range(n_cpu)) - mine)
    try:
        if rt_priority is not None and rt_priority >= 1:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        elif os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, PermissionError):
        pass


class _StereoJob:
    """The worker's stereo cameras and tracker (built in the worker process)."""

    def __init__(self, setup: WorkerSetup) -> None:
        import cv2

        from control.tracking.camera_model import StereoCalibration
        from control.tracking.tracker import StereoTracker
        from control.twin.cameras import TwinStereoCamera
        from control.twin.faults import FaultKnobs

        cv2.setNumThreads(1)
        self.faults = FaultKnobs()
        self.cams = TwinStereoCamera(setup.cameras_cfg, setup.render_cfg, lambda t: (np.zeros(3), _E_Z), self.faults,
                                     setup.seed, setup.rate_hz, setup.latency_s, setup.phase_s)
        self.cams.connect()
        self.tracker = StereoTracker(StereoCalibration.from_config(setup.cameras_cfg), setup.tracking_cfg)
        self.tracker.set_background(*self.cams.background())

    def info(self) -> None:
        return None

    def answer(self, ex: Exposure) -> TrackedFrame:
        w0 = time.perf_counter()
        f = self.faults
        f.camera_freeze = ex.freeze
        f.pose_outlier_prob, f.pose_outlier_offset_m = ex.outlier_prob, ex.outlier_offset_m
        frame = self.cams.capture(ex.k, np.asarray(ex.p_h_m), np.asarray(ex.n_h))
        m = self.tracker.track(frame)
        self.cams.set_windows(self.tracker.next_windows())
        return TrackedFrame(ex.k, ex.t_capture_s, tuple(float(x) for x in m.p_h_m), tuple(float(x) for x in m.n_h),
                            bool(m.valid), m.reason, float(m.reprojection_px), time.perf_counter() - w0)


def serve(req: Connection, res: Connection) -> None:
    """The worker's main loop: build the job from the first message (its ``build()``), answer
    ``("ready", job.info())``, then answer exposures as ``(consumed, answer)`` until the pipe
    closes (or a None arrives).  Only the newest pending exposure is answered; ``consumed``
    counts the requests the answer retires (itself and the stale ones skipped)."""
    setup = req.recv()
    _own_scheduling(setup.rt_priority)
    job = setup.build()
    res.send(("ready", job.info()))
    while True:
        try:
            ex = req.recv()
            consumed = 1
            while ex is not None and req.poll():
                ex, consumed = req.recv(), consumed + 1
        except (EOFError, OSError):
            return
        if ex is None:
            return
        out = job.answer(ex)
        try:
            res.send((consumed, out))
        except (BrokenPipeError, OSError):
            return


class ExposureWorker:
    """The loop side of the worker process: ``expose`` and ``results`` never block.  ``info`` is
    what the job told at start-up (e.g. the C-arm's registration)."""

    def __init__(self, setup: Any, ready_timeout_s: float = 45.0) -> None:
        # (below the loop process's 60 s start timeout, server/loop_process.py: a clear error first)
        req_r, req_w = os.pipe()
        res_r, res_w = os.pipe()
        code = ("from multiprocessing.connection import Connection; from control.camera_worker import serve; "
                f"serve(Connection({req_r}, writable=False), Connection({res_w}, readable=False))")
        self.proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=(req_r, res_w), close_fds=True)
        os.close(req_r)
        os.close(res_w)
        self._req = Connection(req_w, readable=False)
        self._res = Connection(res_r, writable=False)
        self.in_flight = 0
        self.dropped = 0
        self._req.send(setup)
        hello = self._res.recv() if self._res.poll(ready_timeout_s) else None
        if not isinstance(hello, tuple) or hello[0] != "ready":
            self.close()
            raise RuntimeError(f"exposure worker did not start within {ready_timeout_s:.0f} s")
        self.info: Any = hello[1]

    def expose(self, ex: Exposure) -> bool:
        """Send an exposure unless too many are in flight (then it is dropped: False)."""
        if self.in_flight >= MAX_IN_FLIGHT or self.proc.poll() is not None:
            self.dropped += 1
            return False
        self._req.send(ex)
        self.in_flight += 1
        return True

    def results(self) -> list[Any]:
        """Every answer that has arrived (non-blocking)."""
        out = []
        try:
            while self._res.poll():
                consumed, r = self._res.recv()
                self.in_flight -= consumed
                self.dropped += consumed - 1
                out.append(r)
        except (EOFError, OSError):
            pass
        return out

    def wait_answers(self, timeout_s: float) -> list[Any]:
        """Block until every exposure in flight is answered (batch runs that want the worker's
        answers at the tick, deterministically; never called by the real-time loop)."""
        out = self.results()
        deadline = time.monotonic() + timeout_s
        while self.in_flight > 0 and self.alive:
            left = deadline - time.monotonic()
            if left <= 0 or not self._res.poll(left):
                raise TimeoutError(f"exposure worker: {self.in_flight} exposures unanswered after {timeout_s:.0f} s")
            out.extend(self.results())
        return out

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self._req.send(None)
        for c in (self._req, self._res):
            with contextlib.suppress(OSError):
                c.close()
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)


def parent_rt_priority() -> int | None:
    """One below this process's SCHED_FIFO priority, or None when it is not real time."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            p = os.sched_getparam(0).sched_priority
            return p - 1 if p > 1 else None
    except OSError:
        pass
    return None


class WorkerPoseSource(PoseSource):
    """The loop side of a pose source whose exposures a worker answers (see the module
    docstring).  ``prepare`` (after each period's write) exposes the newest frame captured by the
    next tick; ``poll`` delivers the newest answer whose ``capture + latency`` has passed.  A
    subclass says what one exposure request holds (``request``) and what an answer means to the
    loop (``measurement``); ``pose_worker`` names what the worker does (the stats' key)."""

    pose_worker: ClassVar[str] = ""
    """``"cameras"`` (stereo render + tracking) or ``"fluoroscopy"`` (C-arm exposure + fit)."""

    def __init__(self, twin: Any, worker: ExposureWorker, rate_hz: float, latency_s: float, phase_s: float) -> None:
        self.twin = twin
        self.worker = worker
        self.rate_hz = float(rate_hz)
        self.latency_s = float(latency_s)
        self.phase_s = float(phase_s)
        self._next_k = 0
        self._pending: deque[Any] = deque(maxlen=8)
        self._period_s = 0.0
        self.late = 0          # answers that arrived after the tick their delivery time fell on
        self.delivered = 0

    def capture_time(self, k: int) -> float:
        return k / self.rate_hz + self.phase_s

    def request(self, k: int, t_capture_s: float) -> Any:
        """The exposure request of frame ``k`` (the twin's TRUE state at ``t_capture_s``)."""
        raise NotImplementedError

    def measurement(self, answer: Any) -> PoseMeasurement:
        """The worker's answer as the loop's measurement (W)."""
        raise NotImplementedError

    def prepare(self, t_s: float, period_s: float) -> None:
        """Expose the newest frame captured by the next tick (older unexposed ones are lost)."""
        self._period_s = period_s
        horizon = (math.floor(t_s / period_s + 1e-9) + 1) * period_s
        k = math.floor((horizon - self.phase_s) * self.rate_hz + 1e-9)
        if k < self._next_k:
            return
        self._next_k = k + 1
        if self.twin.faults.camera_dropout:
            return
        t_cap = self.capture_time(k)
        self.twin.sync(max(t_cap, 0.0))
        self.worker.expose(self.request(k, t_cap))

    def settle(self, timeout_s: float = 60.0) -> None:
        """Wait for the worker's answers to the exposures made so far (deterministic batch use)."""
        self._pending.extend(self.worker.wait_answers(timeout_s))

    def poll(self, t_s: float) -> PoseMeasurement | None:
        for r in self.worker.results():
            if r.t_capture_s + self.latency_s < t_s - self._period_s + 1e-9:
                self.late += 1     # due at an earlier tick: the worker was slower than the camera
            self._pending.append(r)
        m = None
        while self._pending and self._pending[0].t_capture_s + self.latency_s <= t_s + 1e-9:
            m = self._pending.popleft()
        if m is None:
            return None
        self.delivered += 1
        return self.measurement(m)

    def stats(self) -> dict[str, Any]:
        """What the worker does (``pose_worker``), frames delivered to the loop, answers later
        than their tick, exposures dropped."""
        return {"pose_worker": self.pose_worker, "worker_pid": self.worker.proc.pid, "delivered": self.delivered,
                "late": self.late, "dropped": self.worker.dropped, "in_flight": self.worker.in_flight,
                "alive": self.worker.alive}

    def close(self) -> None:
        self.worker.close()


class WorkerImagePoseSource(WorkerPoseSource, RegisteredPoseSource):
    """Image pose feedback with the cameras and the tracker in a worker process (the live
    console's default), registered to W by the motion capture."""

    pose_worker = "cameras"

    def __init__(self, twin: Any, worker: ExposureWorker, registration: Any, mocap: Any = None,
                 mocap_period_s: float = 0.1) -> None:
        RegisteredPoseSource.__init__(self, registration, mocap, mocap_period_s)
        WorkerPoseSource.__init__(self, twin, worker, twin.camera_rate_hz, twin.delays.camera_latency_s,
                                  twin.camera_phase_s)

    def request(self, k: int, t_capture_s: float) -> Exposure:
        f = self.twin.faults
        p, n = self.twin.true_tip_pose_holder(max(t_capture_s, 0.0))
        return Exposure(k, t_capture_s, tuple(p.tolist()), tuple(n.tolist()), bool(f.camera_freeze),
                        float(f.pose_outlier_prob), float(f.pose_outlier_offset_m))

    def measurement(self, answer: TrackedFrame) -> PoseMeasurement:
        return self._in_world(np.asarray(answer.p_h_m), np.asarray(answer.n_h), answer.t_capture_s, answer.valid,
                              answer.reason, answer.reprojection_px)

    def poll(self, t_s: float) -> PoseMeasurement | None:
        self._refresh_registration(t_s)
        return WorkerPoseSource.poll(self, t_s)


def worker_pose_source(cfg: Any, twin: Any, registration: Any, mocap: Any) -> WorkerImagePoseSource:
    """The twin's cameras and the configured tracker in a worker process (waits for it to start:
    start-up, not a period)."""
    from control.twin.devices import camera_render_config

    setup = WorkerSetup(cfg.cameras, camera_render_config(twin), cfg.tracking, twin.camera_seed, twin.camera_rate_hz,
                        twin.delays.camera_latency_s, twin.camera_phase_s, parent_rt_priority())
    return WorkerImagePoseSource(twin, ExposureWorker(setup), registration, mocap)
