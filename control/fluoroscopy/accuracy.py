"""Accuracy of the fluoroscopy pose against the twin's truth, and the dose–accuracy table.

Random magnet poses around the isocentre (±30 mm, directions within ~17° of the holder axis) are
rendered in both views with a perturbed C-arm placement, registered through the beads and
reconstructed; the errors are against the exact pose that was rendered (the oracle).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, perturbed_placement
from control.fluoroscopy.reconstruct import reconstruct, register_from_exposure
from control.fluoroscopy.render import SUPERSAMPLE, Scene, exposure, line_integral, pixel_transmission, roi_around


def pose_errors(cfg: FluoroscopyConfig, n_poses: int = 30, seed: int = 0, magnet_length_m: float = 0.009,
                magnet_diameter_m: float = 0.0006,
                axis_w: tuple[float, float, float] = (1.0, 0.0, 0.0), draws: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Position errors (mm) and direction errors (deg) of ``n_poses`` reconstructed poses, each
    exposed ``draws`` times (independent quantum noise on the same scene)."""
    rng = np.random.default_rng(seed)
    cams = biplane(cfg)
    truth = perturbed_placement(cfg, rng)
    reg = register_from_exposure(cfg, cams, truth, rng)
    iso = np.asarray(cfg.isocentre_w_m)
    fwd = np.asarray(axis_w, dtype=float)
    pos, ang = [], []
    for _ in range(n_poses):
        p = iso + rng.uniform(-0.03, 0.03, 3)
        n = fwd + rng.uniform(-0.3, 0.3, 3)
        n /= np.linalg.norm(n)
        back = p - 0.5 * magnet_length_m * n
        scene = Scene(p, n, magnet_length_m, magnet_diameter_m, np.array([back, back - 0.04 * n]), np.zeros((0, 3)))
        rois = tuple(roi_around(cam, reg.world_from_carm.inverse().apply(p), cfg.roi_px) for cam in cams)
        trans = [pixel_transmission(line_integral(cfg, cam, truth, scene, roi), roi.size, SUPERSAMPLE)
                 for cam, roi in zip(cams, rois, strict=True)]
        for _ in range(draws):
            imgs = (exposure(cfg, trans[0], rng), exposure(cfg, trans[1], rng))
            fp = reconstruct(cams, imgs, rois, reg, cfg.magnet_threshold, magnet_length_m, fwd)
            if not fp.valid:
                pos.append(np.inf)
                ang.append(np.inf)
                continue
            pos.append(1e3 * float(np.linalg.norm(fp.p_w_m - p)))
            ang.append(float(np.degrees(np.arccos(np.clip(fp.n_w @ n, -1.0, 1.0)))))
    return np.asarray(pos), np.asarray(ang)


def dose_table(doses_ngy: tuple[float, ...] = (3.0, 10.0, 30.0, 100.0), n_poses: int = 30,
               seed: int = 0) -> list[dict[str, float]]:
    """Median and 95th-percentile errors per dose (nGy per frame at the detector), and the
    per-axis noise the filter assumes at that dose (``filter_noise_deg``, ``direction_noise_rad``)."""
    rows = []
    for dose in doses_ngy:
        cfg = FluoroscopyConfig(dose_ngy_per_frame=dose)
        pos, ang = pose_errors(cfg, n_poses, seed)
        rows.append({"dose_ngy_per_frame": dose, "position_mm_median": float(np.median(pos)),
                     "position_mm_p95": float(np.percentile(pos, 95)), "direction_deg_median": float(np.median(ang)),
                     "direction_deg_p95": float(np.percentile(ang, 95)),
                     "filter_noise_deg": math.degrees(direction_noise_rad(cfg))})
    return rows


NOISE_POSES, NOISE_DRAWS = 8, 4
"""Poses, and exposures of each, the filter's measurement noise is measured on
(``measured_direction_noise_rad``)."""


@functools.lru_cache(maxsize=32)
def measured_direction_noise_rad(cfg: FluoroscopyConfig, magnet_length_m: float = 0.009,
                                 magnet_diameter_m: float = 0.0006) -> float:
    """The reconstruction's tip-angle noise at ``cfg``'s dose and geometry (1σ per axis, rad):
    ``sqrt(mean θ² / 2)`` of the direction errors θ (two axes ⟂ the magnet share θ²) of
    ``NOISE_POSES`` random poses exposed ``NOISE_DRAWS`` times each, against the rendered pose
    (``pose_errors``, seed 0: the same configuration always gets the same figure; ~0.2 s, once per
    configuration and process)."""
    _pos, ang = pose_errors(cfg, NOISE_POSES, 0, magnet_length_m, magnet_diameter_m, draws=NOISE_DRAWS)
    n = NOISE_POSES * NOISE_DRAWS
    ang = ang[np.isfinite(ang)]
    if ang.size < n // 2:
        raise ValueError(f"fluoroscopy reconstruction failed on {n - ang.size} of {n} exposures "
                         f"at {cfg.dose_ngy_per_frame:g} nGy/frame: no measurement noise to design with")
    return math.radians(float(np.sqrt(np.mean(ang**2) / 2.0)))


def direction_noise_rad(cfg: FluoroscopyConfig, magnet_length_m: float = 0.009,
                        magnet_diameter_m: float = 0.0006) -> float:
    """The measurement noise (1σ per axis, rad) of a fluoroscopy pose: the configured
    ``measurement_noise_rad``, else the measured one (``measured_direction_noise_rad``)."""
    if cfg.measurement_noise_rad is not None:
        return float(cfg.measurement_noise_rad)
    return measured_direction_noise_rad(cfg, magnet_length_m, magnet_diameter_m)


__all__ = ["NOISE_DRAWS", "NOISE_POSES", "direction_noise_rad", "dose_table", "measured_direction_noise_rad",
           "pose_errors"]
