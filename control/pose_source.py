"""Pose feedback for the loop: the newest tip measurement in the world frame W, with its age.

Two sources share one interface:
- ``ImagePoseSource``: stereo images → ``StereoTracker`` (segmentation, PCA, triangulation in
  the holder frame) → ``HolderRegistration`` from motion-capture markers → W (the real pipeline);
- ``control.twin.pose_sensor.TwinPoseSensor``: the twin's true pose delayed and with noise, at
  the camera rate, for fast batch studies (no rendering).
A measurement is never presented as fresh: it carries its capture time, the loop computes age.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from control.frames import RigidTransform


@dataclass(frozen=True)
class PoseMeasurement:
    """One tip measurement: magnet centre ``p_w_m`` (m) and axis ``n_w`` in W."""

    p_w_m: np.ndarray
    n_w: np.ndarray
    t_capture_s: float
    valid: bool
    reason: str = ""
    reprojection_px: float = 0.0
    world_from_holder: RigidTransform | None = None


class PoseSource(ABC):
    """Polled once per control period with the backend time."""

    rate_hz: float

    @abstractmethod
    def poll(self, t_s: float) -> PoseMeasurement | None:
        """The newest measurement delivered by ``t_s`` and not returned before, else None."""

    def world_from_holder(self) -> RigidTransform | None:
        """The current holder registration (None until known)."""
        return None

    def close(self) -> None:  # noqa: B027 - optional hook
        pass


class ImagePoseSource(PoseSource):
    """Cameras + tracker + motion-capture registration (the paper's pipeline).

    The tracker runs in the loop on the area of interest the cameras read out around the tip it
    predicts (``StereoTracker.next_windows`` → ``StereoCamera.set_windows``; full frame to
    re-acquire), so a pair costs one window per view instead of two 1440 × 1080 frames.  Why in
    the loop and not in a worker: (1) the same code path is the batch path, deterministic in
    simulated time; (2) a worker thread in the SCHED_FIFO loop process would hold the GIL the
    loop needs, and a worker process adds a hop per pose; (3) with the twin, the frame can only
    be rendered once the physics has reached its capture time (at the tick), so an
    asynchronous renderer delivers at the next tick at the earliest — a frame age of one loop
    period, which the water/vessel delay budget (T_d = 15 ms = 5 ms hold + 9.2 ms amplifier +
    1 ms transport − 0.5 ms) has no room for (docs/architecture.md §3, delay budget).
    """

    def __init__(self, cameras, tracker, registration, mocap=None, mocap_period_s: float = 0.1) -> None:
        self.cameras = cameras
        self.tracker = tracker
        self.registration = registration
        self.mocap = mocap
        self.rate_hz = float(cameras.rate_hz)
        self._mocap_period_s = mocap_period_s
        self._next_mocap_s = -np.inf
        bg = cameras.background()
        if bg is not None:
            tracker.set_background(*bg)

    def world_from_holder(self) -> RigidTransform | None:
        return self.registration.transform

    def _refresh_registration(self, t_s: float) -> None:
        if self.mocap is None or t_s < self._next_mocap_s:
            return
        self._next_mocap_s = t_s + self._mocap_period_s
        reading = self.mocap.read(t_s)
        if reading.status.ok:
            self.registration.update(reading.markers_w_m)

    def poll(self, t_s: float) -> PoseMeasurement | None:
        self._refresh_registration(t_s)
        frame = self.cameras.grab(t_s)
        if frame is None:
            return None
        m = self.tracker.track(frame)
        self.cameras.set_windows(self.tracker.next_windows())
        T = self.registration.transform
        if T is None:
            return PoseMeasurement(np.zeros(3), np.array([0.0, 0.0, 1.0]), m.t_capture_s, False,
                                   "holder not registered", m.reprojection_px)
        if not m.valid:
            return PoseMeasurement(np.zeros(3), np.array([0.0, 0.0, 1.0]), m.t_capture_s, False, m.reason,
                                   m.reprojection_px, T)
        return PoseMeasurement(T.apply(m.p_h_m), T.apply_vector(m.n_h), m.t_capture_s, True, "", m.reprojection_px, T)

    def close(self) -> None:
        self.cameras.close()
