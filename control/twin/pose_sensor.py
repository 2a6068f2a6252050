"""``twin_pose``: the twin's pose feedback without rendering — the true magnet pose on the camera
grid (capture k / rate, delivered after the camera latency of the twin's delay budget), mapped
to W with the true holder registration, with tracker-level noise.  For batch studies where the
image pipeline's cost is not the question; the live console uses images.
"""

from __future__ import annotations

import numpy as np

from control.frames import RigidTransform
from control.pose_source import PoseMeasurement, PoseSource


class TwinPoseSensor(PoseSource):
    """Noise (1σ): position ``noise_m`` per axis, direction ``noise_rad`` about two axes ⟂ n —
    the accuracy the stereo tracker reaches on rendered images (≈ 0.03 mm, ≈ 0.03°)."""

    def __init__(self, twin, seed: int = 0, noise_m: float = 3e-5, noise_rad: float = 5e-4) -> None:
        self.twin = twin
        self.rate_hz = float(twin.camera_rate_hz)
        self.noise_m = float(noise_m)
        self.noise_rad = float(noise_rad)
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
        self._last_index: int | None = None

    def world_from_holder(self) -> RigidTransform:
        return self.twin.world_from_holder

    def poll(self, t_s: float) -> PoseMeasurement | None:
        f = self.twin.pose_frame(t_s)
        if f is None or f.index == self._last_index:
            return None  # nothing new (or a frozen camera re-delivering the same capture)
        self._last_index = f.index
        T = self.twin.world_from_holder
        n = f.n_h + self.noise_rad * self._rng.normal(size=3)
        n = n / np.linalg.norm(n)
        p = f.p_h_m + self.noise_m * self._rng.normal(size=3)
        return PoseMeasurement(T.apply(p), T.apply_vector(n), f.t_capture_s, True, "", 0.0, T)
