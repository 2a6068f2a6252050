"""Tip pose from two fluoroscopy views: magnet segmentation, two-view reconstruction with the
cone-beam geometry, and registration of the C-arm to the eMNS frame through fiducial beads.

- **Segmentation** (one view): the radiopaque magnet is the elongated region whose
  log-attenuation exceeds ``magnet_threshold`` (the thinner, less dense wire stays below it);
  its axis, sub-pixel centroid and endpoints come from the log-attenuation-weighted second
  moments (a :class:`control.tracking.segmentation.Blob`).
- **Reconstruction**: each view's axis back-projects to a plane through its focal spot; the
  magnet's axis is the planes' intersection and its centre where the centroid rays meet it,
  perspective-corrected (``control.tracking.triangulation.triangulate_axis``, the stereo
  cameras' method: a C-arm view is a pinhole camera).
- **Registration**: the beads, at known positions in W, are found in both views near where the
  nominal geometry predicts them, triangulated in the C-arm frame C and fitted to W by Kabsch;
  this removes the C-arm's placement error.
Metres, pixels, unit vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.render import Roi, Scene, render, roi_around
from control.frames import RigidTransform
from control.tracking.camera_model import PinholeCamera
from control.tracking.registration import kabsch
from control.tracking.segmentation import Blob
from control.tracking.triangulation import triangulate_axis, triangulate_points


def segment_magnet(log_img: np.ndarray, roi: Roi, threshold: float, min_area_px: int = 6,
                   min_elongation: float = 3.0) -> tuple[Blob | None, str]:
    """The magnet's blob in a log-attenuation ROI image (centroid in full-detector pixels)."""
    mask = (log_img > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    best: Blob | None = None
    reason = "no region above the magnet threshold"
    for k in range(1, n):
        area = int(stats[k, cv2.CC_STAT_AREA])
        if area < min_area_px:
            continue
        ys, xs = np.nonzero(labels == k)
        w = log_img[ys, xs]
        wsum = float(w.sum())
        cx, cy = float((w * xs).sum() / wsum), float((w * ys).sum() / wsum)
        dx, dy = xs - cx, ys - cy
        cov = np.array([[(w * dx * dx).sum(), (w * dx * dy).sum()], [(w * dx * dy).sum(), (w * dy * dy).sum()]]) / wsum
        evals, evecs = np.linalg.eigh(cov)
        var_minor, var_major = max(float(evals[0]), 1e-6), float(evals[1])
        elong = float(np.sqrt(var_major / var_minor))
        if elong < min_elongation:
            reason = f"region not elongated (elongation {elong:.1f})"
            continue
        blob = Blob(centroid_px=np.array([cx + roi.u0, cy + roi.v0]), axis=evecs[:, 1],
                    half_length_px=float(np.sqrt(3.0 * var_major)), half_width_px=float(np.sqrt(3.0 * var_minor)),
                    area_px=area, elongation=elong, contrast_dn=float(w.mean()),
                    bbox=(int(stats[k, 0]) + roi.u0, int(stats[k, 1]) + roi.v0, int(stats[k, 2]), int(stats[k, 3])))
        if best is None or blob.area_px > best.area_px:
            best = blob
    return best, "" if best is not None else reason


def bead_centroid(log_img: np.ndarray, roi: Roi, threshold: float = 1.0) -> np.ndarray | None:
    """Weighted centroid (full-detector px) of the largest round high-attenuation spot in ``roi``."""
    mask = (log_img > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    ys, xs = np.nonzero(labels == k)
    w = log_img[ys, xs]
    return np.array([(w * xs).sum() / w.sum() + roi.u0, (w * ys).sum() / w.sum() + roi.v0])


def bead_rois(cfg: FluoroscopyConfig, cam: PinholeCamera, size: int = 96) -> list[Roi]:
    """Where each bead should appear under the nominal placement (C = W), one ROI per bead."""
    return [roi_around(cam, np.asarray(b, dtype=float), size) for b in cfg.fiducials_w_m]


@dataclass(frozen=True)
class Registration:
    """``world_from_carm`` fitted to the beads, with its residual (m) and how many beads it used."""

    world_from_carm: RigidTransform
    residual_m: float
    n_beads: int


def register(cfg: FluoroscopyConfig, cams: tuple[PinholeCamera, PinholeCamera],
             centroids: tuple[list[np.ndarray | None], list[np.ndarray | None]]) -> Registration:
    """Triangulate the beads seen in both views (C) and fit them to their known W positions."""
    seen = [k for k in range(len(cfg.fiducials_w_m)) if centroids[0][k] is not None and centroids[1][k] is not None]
    if len(seen) < 3:
        raise ValueError(f"registration needs 3 beads seen in both views, got {len(seen)}")
    uv0 = np.array([centroids[0][k] for k in seen])
    uv1 = np.array([centroids[1][k] for k in seen])
    p_c = triangulate_points(cams[0], cams[1], uv0, uv1)
    p_w = np.asarray(cfg.fiducials_w_m, dtype=float)[seen]
    t, resid = kabsch(p_c, p_w)
    return Registration(t, resid, len(seen))


@dataclass(frozen=True)
class FluoroPose:
    """One reconstructed tip pose in W, or the reason there is none."""

    p_w_m: np.ndarray
    n_w: np.ndarray
    valid: bool
    reason: str
    reprojection_px: float


def along_axis_centre(cams: tuple[PinholeCamera, PinholeCamera], blobs: list[Blob], p_c: np.ndarray,
                      n_c: np.ndarray) -> np.ndarray:
    """The centre on the reconstructed axis line where the views' centroid rays pass closest,
    each view weighted by sin² of its ray's angle to the axis: a view that sees the magnet nearly
    end-on says where the line is, not where along it the magnet sits."""
    num = den = 0.0
    for cam, blob in zip(cams, blobs, strict=True):
        c = cam.centre_h
        r = cam.rays_h(blob.centroid_px)[0]
        a = np.array([[n_c @ n_c, -(n_c @ r)], [n_c @ r, -(r @ r)]])
        if abs(np.linalg.det(a)) < 1e-12:
            continue
        s = float(np.linalg.solve(a, np.array([(c - p_c) @ n_c, (c - p_c) @ r]))[0])
        w = float(np.linalg.norm(np.cross(n_c, r))) ** 2
        num, den = num + w * s, den + w
    return p_c + (num / den) * n_c if den > 0 else p_c


def register_from_exposure(cfg: FluoroscopyConfig, cams: tuple[PinholeCamera, PinholeCamera],
                           world_from_carm: RigidTransform, rng: np.random.Generator | None) -> Registration:
    """Expose the beads in both views with the C-arm at its (true) ``world_from_carm``, find each
    where the nominal geometry puts it, and register C to W (``register``)."""
    beads = Scene(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.0, 0.0, np.zeros((0, 3)),
                  np.asarray(cfg.fiducials_w_m, dtype=float))
    cents: tuple[list, list] = ([], [])
    for v, cam in enumerate(cams):
        for roi in bead_rois(cfg, cam):
            cents[v].append(bead_centroid(render(cfg, cam, world_from_carm, beads, roi, rng), roi))
    return register(cfg, cams, cents)


def reconstruct(cams: tuple[PinholeCamera, PinholeCamera], images: tuple[np.ndarray, np.ndarray],
                rois: tuple[Roi, Roi], reg: Registration, threshold: float, length_m: float,
                forward_w: np.ndarray) -> FluoroPose:
    """Tip pose in W from the two views' log images; the axis sign points along ``forward_w``
    (the holder's z: the tip points away from the holder)."""
    blobs = []
    for img, roi in zip(images, rois, strict=True):
        b, why = segment_magnet(img, roi, threshold)
        if b is None:
            return FluoroPose(np.zeros(3), np.array([0.0, 0.0, 1.0]), False, why, 0.0)
        blobs.append(b)
    est = triangulate_axis(cams[0], cams[1], blobs[0], blobs[1], length_m)
    if est is None:
        return FluoroPose(np.zeros(3), np.array([0.0, 0.0, 1.0]), False, "views are parallel", 0.0)
    t = reg.world_from_carm
    p_w, n_w = t.apply(along_axis_centre(cams, blobs, est.p_h_m, est.n_h)), t.apply_vector(est.n_h)
    if n_w @ forward_w < 0:
        n_w = -n_w
    return FluoroPose(p_w, n_w / np.linalg.norm(n_w), True, "", est.reprojection_px)


__all__ = ["FluoroPose", "Registration", "bead_centroid", "bead_rois", "reconstruct", "register",
           "register_from_exposure", "segment_magnet"]
