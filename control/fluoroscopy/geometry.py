"""Cone-beam geometry of a biplane C-arm: each view is a pinhole camera in the C-arm frame C.

An X-ray view projects a point x through the focal spot S onto the flat detector at
source-to-image distance SID, so in pixels it is a distortion-free pinhole camera with focal
length ``f = SID / pitch`` and the principal point at the foot of the central ray.  The frame C is
where the C-arm believes it is (its nominal placement, which coincides with W); the C-arm's true
placement differs by a small rigid motion that only the fiducials reveal (``reconstruct``).
Metres, pixels.
"""

from __future__ import annotations

import numpy as np

from control.fluoroscopy.config import CArmViewConfig, FluoroscopyConfig
from control.frames import RigidTransform
from control.tracking.camera_model import PinholeCamera, look_at_rotation


def source_direction(view: CArmViewConfig) -> np.ndarray:
    """Unit vector from the isocentre to the focal spot, in C."""
    az, el = np.radians(view.azimuth_deg), np.radians(view.elevation_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def view_camera(cfg: FluoroscopyConfig, view: CArmViewConfig) -> PinholeCamera:
    """The view as a pinhole camera with C as its reference frame (``x_cam = R x_C + t``)."""
    iso = np.asarray(cfg.isocentre_w_m, dtype=float)
    src = iso + cfg.source_isocentre_m * source_direction(view)
    down = np.array([0.0, 0.0, -1.0])          # W's up reads as up in the image
    if abs(source_direction(view) @ down) > 0.99:
        down = np.array([0.0, 1.0, 0.0])
    r = look_at_rotation(src, iso, down)
    f_px = cfg.source_detector_m / cfg.pixel_pitch_m
    c_px = 0.5 * (cfg.detector_px - 1)
    k = np.array([[f_px, 0.0, c_px], [0.0, f_px, c_px], [0.0, 0.0, 1.0]])
    return PinholeCamera(cfg.detector_px, cfg.detector_px, k, np.zeros(5), r, -r @ src)


def biplane(cfg: FluoroscopyConfig) -> tuple[PinholeCamera, PinholeCamera]:
    """Both views' cameras in C."""
    return view_camera(cfg, cfg.views[0]), view_camera(cfg, cfg.views[1])


def magnification(cfg: FluoroscopyConfig) -> float:
    """Detector size of an object at the isocentre per its true size (SID / SOD)."""
    return cfg.source_detector_m / cfg.source_isocentre_m


def perturbed_placement(cfg: FluoroscopyConfig, rng: np.random.Generator) -> RigidTransform:
    """A true ``world_from_carm`` that differs from the nominal (identity) by the configured 1σ
    translation and a rotation about a random axis through the isocentre."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.radians(cfg.carm_placement_error_deg) * rng.normal()
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    r = np.eye(3) + np.sin(ang) * k + (1.0 - np.cos(ang)) * (k @ k)
    iso = np.asarray(cfg.isocentre_w_m, dtype=float)
    t = iso - r @ iso + cfg.carm_placement_error_m * rng.normal(size=3)
    return RigidTransform(r, t)


__all__ = ["biplane", "magnification", "perturbed_placement", "source_direction", "view_camera"]
