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
    """Cameras + tracker + motion-capture registration (the paper's pipeline)."""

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
