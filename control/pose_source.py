"""Pose feedback for the loop: the newest tip measurement in the world frame W, with its age.

Two sources share one interface:
- ``ImagePoseSource``: stereo images → ``StereoTracker`` (segmentation, PCA, triangulation in
  the holder frame) → ``HolderRegistration`` from motion-capture markers → W (the real pipeline);
- ``control.twin.pose_sensor.TwinPoseSensor``: the twin's true pose delayed and with noise, at
  the camera rate, for fast batch studies (no rendering).
A measurement is never presented as fresh: it carries its capture time, the loop computes age.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from control.frames import RigidTransform

_E_Z = np.array([0.0, 0.0, 1.0])


def max_pose_age_ms(rate_hz: float, latency_s: float) -> float:
    """The oldest a pose gets before the next one arrives (ms): one frame period plus the delivery
    latency.  ``safety.pose_loss_ms`` must exceed it, or every frame gap is a pose loss."""
    return 1e3 / rate_hz + 1e3 * latency_s


def pose_loss_floor_ms(rate_hz: float, latency_s: float) -> float:
    """The pose-loss limit that tolerates one missed frame (ms, rounded up): the pose's own age
    between frames plus one frame period; two missed frames are a pose loss."""
    return float(math.ceil(max_pose_age_ms(rate_hz, latency_s) + 1e3 / rate_hz))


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

    def prepare(self, t_s: float, period_s: float) -> None:  # noqa: B027 - optional hook
        """Called after the period's write (the loop never waits on it): a source that works
        ahead (``control.camera_worker``) triggers the exposures due before the next tick."""

    def world_from_holder(self) -> RigidTransform | None:
        """The current holder registration (None until known)."""
        return None

    def close(self) -> None:  # noqa: B027 - optional hook
        pass


class RegisteredPoseSource(PoseSource):
    """A tracker's holder-frame measurements registered to W by the motion capture markers."""

    def __init__(self, registration, mocap=None, mocap_period_s: float = 0.1) -> None:
        self.registration = registration
        self.mocap = mocap
        self._mocap_period_s = mocap_period_s
        self._next_mocap_s = -np.inf

    def world_from_holder(self) -> RigidTransform | None:
        return self.registration.transform

    def _refresh_registration(self, t_s: float) -> None:
        if self.mocap is None or t_s < self._next_mocap_s:
            return
        self._next_mocap_s = t_s + self._mocap_period_s
        reading = self.mocap.read(t_s)
        if reading.status.ok:
            self.registration.update(reading.markers_w_m)

    def _in_world(self, p_h_m: np.ndarray, n_h: np.ndarray, t_capture_s: float, valid: bool, reason: str,
                  reprojection_px: float) -> PoseMeasurement:
        T = self.registration.transform
        if T is None:
            return PoseMeasurement(np.zeros(3), _E_Z, t_capture_s, False, "holder not registered", reprojection_px)
        if not valid:
            return PoseMeasurement(np.zeros(3), _E_Z, t_capture_s, False, reason, reprojection_px, T)
        return PoseMeasurement(T.apply(p_h_m), T.apply_vector(n_h), t_capture_s, True, "", reprojection_px, T)


class ImagePoseSource(RegisteredPoseSource):
    """Cameras + tracker + motion-capture registration (the paper's pipeline), in the loop.

    The tracker runs on the area of interest the cameras read out around the tip it predicts
    (``StereoTracker.next_windows`` → ``StereoCamera.set_windows``; full frame to re-acquire),
    so a pair costs one window per view instead of two 1440 × 1080 frames.  This is the batch
    path: deterministic in simulated time, the frame delivered at the tick rendered then from
    the twin's history at its capture time (the configured latency earlier).  The live loop
    runs the same cameras and tracker in a worker process (``control.camera_worker``).
    """

    def __init__(self, cameras, tracker, registration, mocap=None, mocap_period_s: float = 0.1) -> None:
        super().__init__(registration, mocap, mocap_period_s)
        self.cameras = cameras
        self.tracker = tracker
        self.rate_hz = float(cameras.rate_hz)
        bg = cameras.background()
        if bg is not None:
            tracker.set_background(*bg)

    def poll(self, t_s: float) -> PoseMeasurement | None:
        self._refresh_registration(t_s)
        frame = self.cameras.grab(t_s)
        if frame is None:
            return None
        m = self.tracker.track(frame)
        self.cameras.set_windows(self.tracker.next_windows())
        return self._in_world(m.p_h_m, m.n_h, m.t_capture_s, m.valid, m.reason, m.reprojection_px)

    def close(self) -> None:
        self.cameras.close()
