"""The track section's state: the newest measurement, the last valid one, and the jump gate.

A pose that jumps further than the tip can move since the last valid one is rejected
(outliers: bubbles, refraction, a wrong blob); after ``jump_reset_frames`` consecutive
rejections the new pose is accepted (the tip really is there).
"""

from __future__ import annotations

import math

import numpy as np

from control.pose_source import PoseMeasurement
from control.tracking.config import TrackingConfig


def jump_allowed_m(max_jump_m: float, max_speed_m_s: float, dt_s: float) -> float:
    """Largest plausible position change (m) between captures ``dt_s`` apart."""
    return max_jump_m + max_speed_m_s * max(dt_s, 0.0)


class PoseTrack:
    """Newest and last valid tip measurement (W frame), and the holder rotation in use."""

    def __init__(self, cfg: TrackingConfig, r_wh: np.ndarray) -> None:
        self.cfg = cfg
        self.last_meas: PoseMeasurement | None = None
        self.last_valid: PoseMeasurement | None = None
        self.last_valid_capture_s = -math.inf
        self.r_wh = r_wh
        self.rejected = 0

    def update(self, meas: PoseMeasurement | None) -> tuple[PoseMeasurement | None, str]:
        """Gate this period's measurement and remember it; returns it (possibly marked
        invalid by the gate) and an event message when a jump was accepted after rejections."""
        note = ""
        if meas is not None and meas.valid:
            meas, note = self._gate(meas)
        if meas is not None:
            self.last_meas = meas
            if meas.world_from_holder is not None:
                self.r_wh = meas.world_from_holder.rotation
            if meas.valid:
                self.last_valid = meas
                self.last_valid_capture_s = meas.t_capture_s
        return meas, note

    def _gate(self, meas: PoseMeasurement) -> tuple[PoseMeasurement, str]:
        last = self.last_valid
        if last is None:
            return meas, ""
        c = self.cfg
        jump = float(np.linalg.norm(meas.p_w_m - last.p_w_m))
        if jump <= jump_allowed_m(c.max_jump_m, c.max_speed_m_s, meas.t_capture_s - last.t_capture_s):
            self.rejected = 0
            return meas, ""
        self.rejected += 1
        if self.rejected >= c.jump_reset_frames:
            self.rejected = 0
            return meas, f"accepted a {jump * 1e3:.1f} mm jump after repeated rejections"
        return PoseMeasurement(meas.p_w_m, meas.n_w, meas.t_capture_s, False, f"jump too large ({jump * 1e3:.1f} mm)",
                               meas.reprojection_px, meas.world_from_holder), ""
