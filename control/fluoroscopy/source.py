"""``pose_source: fluoroscopy``: the tip pose from two simulated X-ray views of the twin.

Exposures fall on the frame grid ``k / frame_rate_hz`` (7.5 or 15 frames/s); exposure k shows
the twin's TRUE state at ``k / rate`` (the twin's pose history) and its pose is delivered
``latency_s`` later, with its capture time, to the delay-aware Kalman filter.  Each exposure
renders both views in a region of interest around the last reconstructed tip (the whole
detector when there is none), segments the magnet, reconstructs it in the C-arm frame and maps
it to W with the registration that the fiducial beads gave at start-up.  The C-arm's true
placement differs from its nominal one by ``carm_placement_error_*``; only the registration
knows it.  Rendering and reconstruction run in the period that delivers the pose (on the
simulated clock in batch runs; about 5 ms per biplane exposure on this machine, at most once
every 66 ms at 15 frames/s, in the live loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, perturbed_placement
from control.fluoroscopy.reconstruct import FluoroPose, Registration, reconstruct, register_from_exposure
from control.fluoroscopy.render import SUPERSAMPLE, Roi, Scene, render, roi_around
from control.frames import RigidTransform
from control.pose_source import PoseMeasurement, PoseSource


@dataclass(frozen=True)
class Exposure:
    """The newest biplane exposure, kept for a display (``control/fluoroscopy/display.py``): both
    views' log-attenuation images of their ROIs and what the reconstruction found in them."""

    index: int
    """Exposures since the source started (1, 2, …)."""
    t_capture_s: float
    """Backend-clock time the exposure shows (s)."""
    images: tuple[np.ndarray, np.ndarray]
    rois: tuple[Roi, Roi]
    fit: FluoroPose


class FluoroscopyPoseSource(PoseSource):
    """Biplane fluoroscopy of the digital twin, polled once per control period."""

    def __init__(self, cfg: FluoroscopyConfig, twin, magnet_length_m: float, magnet_diameter_m: float,
                 seed: int = 0) -> None:
        self.cfg = cfg
        self.twin = twin
        self.rate_hz = float(cfg.frame_rate_hz)
        self.magnet_length_m = magnet_length_m
        self.magnet_diameter_m = magnet_diameter_m
        self.cams = biplane(cfg)
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 19]))
        self.true_world_from_carm = perturbed_placement(cfg, self._rng)
        self.registration: Registration = register_from_exposure(cfg, self.cams, self.true_world_from_carm, self._rng)
        self._last_index: int | None = None
        self._last_p_c: np.ndarray | None = None
        self.last_exposure: Exposure | None = None
        """Replaced whole once per exposure (a reader in another thread sees one exposure or the next)."""

    def world_from_holder(self) -> RigidTransform:
        return self.twin.world_from_holder

    def scene_at(self, t_s: float) -> Scene:
        """What the X-rays see at ``t_s`` (W): the true magnet and the wire back to the holder."""
        p_h, n_h = self.twin.true_tip_pose_holder(t_s)
        t = self.twin.world_from_holder
        p_w, n_w = t.apply(p_h), t.apply_vector(n_h)
        back = p_w - 0.5 * self.magnet_length_m * n_w
        pivot = t.apply(self.twin.pivot_h())
        wire = [back, pivot]
        if self.cfg.wire_length_m > np.linalg.norm(back - pivot):
            d = pivot - back
            wire.append(pivot + d / max(np.linalg.norm(d), 1e-9) * (self.cfg.wire_length_m - np.linalg.norm(d)))
        return Scene(p_w, n_w, self.magnet_length_m, self.magnet_diameter_m, np.array(wire), np.zeros((0, 3)))

    def expose(self, t_capture_s: float) -> PoseMeasurement:
        """Render both views at ``t_capture_s``, reconstruct, and map to W."""
        scene = self.scene_at(t_capture_s)
        reg = self.registration
        if self._last_p_c is not None:
            rois = tuple(roi_around(cam, self._last_p_c, self.cfg.roi_px) for cam in self.cams)
        else:
            rois = tuple(Roi(0, 0, cam.width) for cam in self.cams)
        ss = SUPERSAMPLE if self._last_p_c is not None else 1   # the whole-detector search is coarser
        images = tuple(render(self.cfg, cam, self.true_world_from_carm, scene, roi, self._rng, ss)
                       for cam, roi in zip(self.cams, rois, strict=True))
        forward_w = self.twin.world_from_holder.rotation[:, 2]
        fp = reconstruct(self.cams, images, rois, reg, self.cfg.magnet_threshold, self.magnet_length_m, forward_w)
        n = self.last_exposure.index + 1 if self.last_exposure is not None else 1
        self.last_exposure = Exposure(n, t_capture_s, images, rois, fp)       # for a display
        t_wh = self.twin.world_from_holder
        if not fp.valid:
            self._last_p_c = None                                   # search the whole detector next time
            return PoseMeasurement(np.zeros(3), np.array([0.0, 0.0, 1.0]), t_capture_s, False, fp.reason,
                                   fp.reprojection_px, t_wh)
        self._last_p_c = reg.world_from_carm.inverse().apply(fp.p_w_m)
        return PoseMeasurement(fp.p_w_m, fp.n_w, t_capture_s, True, "", fp.reprojection_px, t_wh)

    def poll(self, t_s: float) -> PoseMeasurement | None:
        self.twin.sync(t_s)
        faults = getattr(self.twin, "faults", None)
        if faults is not None and faults.camera_dropout:
            return None
        k = math.floor((t_s - self.cfg.latency_s) * self.rate_hz + 1e-6)
        if k < 0 or k == self._last_index:
            return None
        self._last_index = k
        try:
            return self.expose(k / self.rate_hz)
        except ValueError:                                          # older than the twin's history
            return None


__all__ = ["Exposure", "FluoroscopyPoseSource"]
