"""Accuracy of the fluoroscopy pose against the twin's truth, and the dose–accuracy table.

Random magnet poses around the isocentre (±30 mm, directions within ~17° of the holder axis) are
rendered in both views with a perturbed C-arm placement, registered through the beads and
reconstructed; the errors are against the exact pose that was rendered (the oracle).
"""

from __future__ import annotations

import numpy as np

from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, perturbed_placement
from control.fluoroscopy.reconstruct import reconstruct, register_from_exposure
from control.fluoroscopy.render import Scene, render, roi_around


def pose_errors(cfg: FluoroscopyConfig, n_poses: int = 30, seed: int = 0, magnet_length_m: float = 0.009,
                magnet_diameter_m: float = 0.0006,
                axis_w: tuple[float, float, float] = (1.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Position errors (mm) and direction errors (deg) of ``n_poses`` reconstructed poses."""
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
        imgs = tuple(render(cfg, cam, truth, scene, roi, rng) for cam, roi in zip(cams, rois, strict=True))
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
    """Median and 95th-percentile errors per dose (nGy per frame at the detector)."""
    rows = []
    for dose in doses_ngy:
        pos, ang = pose_errors(FluoroscopyConfig(dose_ngy_per_frame=dose), n_poses, seed)
        rows.append({"dose_ngy_per_frame": dose, "position_mm_median": float(np.median(pos)),
                     "position_mm_p95": float(np.percentile(pos, 95)), "direction_deg_median": float(np.median(ang)),
                     "direction_deg_p95": float(np.percentile(ang, 95))})
    return rows


__all__ = ["dose_table", "pose_errors"]
