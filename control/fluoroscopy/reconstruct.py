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

import dataclasses
import math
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


_SUB = (np.arange(4) + 0.5) / 4 - 0.5
"""Sub-pixel sample offsets (px) of the profile model's pixel average (4 × 4 per pixel)."""


@dataclass(frozen=True)
class _Band:
    """The pixels of an oriented band around a line (centre ``c``, unit direction ``a``, full
    detector px): along-axis ``s`` and across-axis ``d`` coordinates, values, end-taper weights."""

    s: np.ndarray
    d: np.ndarray
    value: np.ndarray
    taper: np.ndarray


def _band(log_img: np.ndarray, roi: Roi, blob: Blob, c: np.ndarray, a: np.ndarray, half_band_px: float,
          half_len_px: float, taper_px: float) -> _Band:
    """The band's pixels, from the blob's bounding box grown by the band (not the whole ROI).  The
    taper is a raised cosine over the band's last ``taper_px`` at each end, so a pixel enters or
    leaves the band with no weight, whatever the grid."""
    x, y, bw, bh = blob.bbox
    grow = math.ceil(half_band_px) + 2
    u0, v0 = max(x - roi.u0 - grow, 0), max(y - roi.v0 - grow, 0)
    u1, v1 = min(x - roi.u0 + bw + grow, log_img.shape[1]), min(y - roi.v0 + bh + grow, log_img.shape[0])
    vs, us = np.mgrid[v0:v1, u0:u1]
    du, dv = (us + roi.u0 - c[0]).ravel(), (vs + roi.v0 - c[1]).ravel()
    s, d = du * a[0] + dv * a[1], du * -a[1] + dv * a[0]
    sel = (np.abs(s) < half_len_px) & (np.abs(d) <= half_band_px)
    ramp = np.clip((half_len_px - np.abs(s[sel])) / taper_px, 0.0, 1.0)
    return _Band(s[sel], d[sel], log_img[v0:v1, u0:u1].ravel()[sel], 0.5 * (1.0 - np.cos(np.pi * ramp)))


def _profile_residual(x: np.ndarray, obs_t: np.ndarray, sw: np.ndarray, sub_s: np.ndarray, sub_d: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted residual ``sw (T_obs − T_model)`` of the cylinder profile model (``fit_axis_profile``)
    in transmission at ``x = (d0, θ, A, R)`` and its Jacobian (pixels × 4)."""
    d0, theta, amp, rad = x
    q = (sub_d - d0 - theta * sub_s) / rad
    inside = np.abs(q) < 1.0
    g = np.sqrt(np.where(inside, 1.0 - q * q, 0.0))
    t = np.exp(-amp * g)
    # d(mean T)/dx, with dT/dq = A T q / g inside the chord
    dt_dq = np.where(inside, amp * t * q / np.maximum(g, 1e-3), 0.0)
    dmean = np.stack([(dt_dq * (-1.0 / rad)).mean(axis=1), (dt_dq * (-sub_s / rad)).mean(axis=1),
                      (-g * t).mean(axis=1), (dt_dq * (-q / rad)).mean(axis=1)], axis=1)
    return sw * (obs_t - t.mean(axis=1)), -sw[:, None] * dmean


def _levenberg_marquardt(x: np.ndarray, obs_t: np.ndarray, sw: np.ndarray, sub_s: np.ndarray, sub_d: np.ndarray,
                         iterations: int = 12) -> np.ndarray:
    """The profile model's parameters (``_profile_residual``) that minimise its weighted residual,
    from ``x`` (analytic Jacobian; a step that raises the cost is retaken with more damping)."""
    lam, cost = 1e-3, np.inf
    x_ok, r_ok, jac_ok = x, None, None
    for _ in range(iterations):
        r, jac = _profile_residual(x, obs_t, sw, sub_s, sub_d)
        c_new = float(r @ r)
        if c_new > cost and r_ok is not None:
            x, r, jac, lam = x_ok, r_ok, jac_ok, lam * 10.0
        else:
            cost, lam = c_new, max(lam * 0.3, 1e-6)
        x_ok, r_ok, jac_ok = x, r, jac
        jtj = jac.T @ jac
        step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), -jac.T @ r)
        x = x + step
        if abs(step[0]) < 1e-3 and abs(step[1]) < 1e-5:          # 0.001 px, 0.0006°
            break
    return x


def fit_axis_profile(log_img: np.ndarray, roi: Roi, blob: Blob, half_band_px: float = 4.0,
                     end_fraction: float = 0.85, taper_px: float = 4.0) -> Blob:
    """The projected axis by fitting a model of the magnet's image to every pixel around it.

    The thresholded region's moments (``segment_magnet``) tilt the axis by up to ~0.4°: the
    threshold cuts the magnet's ~3 px wide transverse profile where the pixel grid happens to
    sample it.  Even the weighted centroid across the axis without a threshold is off by up to
    ~0.03 px, periodically in the line's sub-pixel phase (pixel locking), and along a line close to
    a pixel row or column that phase hardly changes, so the error becomes a tilt (≈ 0.15° in the
    lateral view).  The model has neither: across the axis the magnet is a cylinder, log-attenuation
    ``A √(1 − (d/R)²)`` at the offset ``d`` from the line ``d = d0 + θ s`` (s along it), and a pixel
    reads ``−ln`` of its mean transmission over its area (4 × 4 samples), as a detector pixel does.
    The line ``(d0, θ)``, the peak ``A`` and the projected radius ``R`` (px) are fitted by
    Levenberg–Marquardt over the central ``end_fraction`` of the magnet's length (the ends and
    the wire behind it stay out; tapered ends), ``half_band_px`` either side, from the
    taper-weighted centroid line.  The blob's position along its axis is kept.  The blob is
    returned unchanged when the fit does not converge to a magnet-like profile.  Full-detector px."""
    c, a = np.asarray(blob.centroid_px, dtype=float), np.asarray(blob.axis, dtype=float)
    half_len = end_fraction * blob.half_length_px
    for _ in range(2):                       # start: the taper-weighted centroid line, twice
        b = _band(log_img, roi, blob, c, a, half_band_px, half_len, taper_px)
        wt = np.maximum(b.value, 0.0) * b.taper
        wsum = float(wt.sum())
        if wsum <= 0.0 or b.s.size < 12:
            return blob
        s_m, d_m = float(wt @ b.s) / wsum, float(wt @ b.d) / wsum
        var_s = float(wt @ (b.s - s_m) ** 2) / wsum
        if var_s <= 1e-9:
            return blob
        theta = float(wt @ ((b.s - s_m) * (b.d - d_m))) / wsum / var_s
        nrm = np.array([-a[1], a[0]])
        c, a = c + (d_m - theta * s_m) * nrm, (a + theta * nrm) / math.hypot(1.0, theta)
    b = _band(log_img, roi, blob, c, a, half_band_px, half_len, taper_px)
    nrm = np.array([-a[1], a[0]])
    ou, ov = np.meshgrid(_SUB, _SUB)
    sub_s = b.s[:, None] + (ou.ravel() * a[0] + ov.ravel() * a[1])[None, :]
    sub_d = b.d[:, None] + (ou.ravel() * nrm[0] + ov.ravel() * nrm[1])[None, :]
    # residuals in transmission (the counts over the open field): −ln of a count of a few photons
    # is far from Gaussian at low dose.  Start: a semicircle profile of radius R has variance R²/4
    # across the axis (a pixel adds 1/12).  Then the Poisson weights (σ² ∝ the expected
    # transmission) from the first fit's model, and again.
    obs_t = np.exp(-b.value)
    wpos = np.maximum(b.value, 0.0) * b.taper
    var_d = float(wpos @ (b.d - float(wpos @ b.d) / float(wpos.sum())) ** 2) / float(wpos.sum())
    x = np.array([0.0, 0.0, max(1.2 * float(b.value.max()), 0.1), 2.0 * math.sqrt(max(var_d - 1.0 / 12.0, 0.04))])
    sw = np.sqrt(b.taper)
    x = _levenberg_marquardt(x, obs_t, sw, sub_s, sub_d)
    r, _ = _profile_residual(x, obs_t, sw, sub_s, sub_d)
    model_t = obs_t - r / np.maximum(sw, 1e-12)
    x = _levenberg_marquardt(x, obs_t, np.sqrt(b.taper / np.maximum(model_t, 0.05)), sub_s, sub_d)
    d0, theta, _amp, rad = x
    if not (np.all(np.isfinite(x)) and 0.2 < rad < 2.0 * half_band_px and abs(theta) < 0.1 and abs(d0) < 2.0):
        return blob
    a_new = (a + theta * nrm) / math.hypot(1.0, theta)
    c_line = c + d0 * nrm
    c_along = float((np.asarray(blob.centroid_px, dtype=float) - c_line) @ a_new)
    return dataclasses.replace(blob, centroid_px=c_line + c_along * a_new, axis=a_new)


BEAD_SEARCH_PX = 192
"""Side of the region searched for a bead around its nominal projection: ±96 px is ±19 mm at the
isocentre, > 3σ of the configured placement error (5 mm, 1° at ~70 mm from the isocentre).  A
96 px region cut off a bead that the C-arm's placement moved ~10 mm (a 0.45 mm registration
error at the isocentre)."""
BEAD_ROI_PX = 40
"""Side of the region, centred on the bead found, whose centroid is the bead's (a 1 mm bead is
~10 px across)."""


def bead_centroid(log_img: np.ndarray, roi: Roi, threshold: float = 1.0, min_area_px: int = 4) -> np.ndarray | None:
    """Weighted centroid (full-detector px) of the high-attenuation spot nearest the centre of
    ``roi`` (where the bead is expected), or None when there is none."""
    mask = (log_img > threshold).astype(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    ok = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_area_px]
    if not ok:
        return None
    mid = 0.5 * (roi.size - 1)
    k = min(ok, key=lambda k: float(np.hypot(*(cents[k] - mid))))
    ys, xs = np.nonzero(labels == k)
    w = log_img[ys, xs]
    return np.array([(w * xs).sum() / w.sum() + roi.u0, (w * ys).sum() / w.sum() + roi.v0])


def bead_rois(cfg: FluoroscopyConfig, cam: PinholeCamera, size: int = BEAD_SEARCH_PX) -> list[Roi]:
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
        for roi in bead_rois(cfg, cam):        # coarse search (the spot nearest the prediction), then
            c = bead_centroid(render(cfg, cam, world_from_carm, beads, roi, rng, 1), roi)
            if c is not None:                  # its centroid, centred on it (not cut off by the search)
                fine = Roi(int(np.clip(round(c[0] - BEAD_ROI_PX / 2), 0, cam.width - BEAD_ROI_PX)),
                           int(np.clip(round(c[1] - BEAD_ROI_PX / 2), 0, cam.height - BEAD_ROI_PX)), BEAD_ROI_PX)
                c = bead_centroid(render(cfg, cam, world_from_carm, beads, fine, rng), fine)
            cents[v].append(c)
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
        blobs.append(fit_axis_profile(img, roi, b))
    est = triangulate_axis(cams[0], cams[1], blobs[0], blobs[1], length_m)
    if est is None:
        return FluoroPose(np.zeros(3), np.array([0.0, 0.0, 1.0]), False, "views are parallel", 0.0)
    t = reg.world_from_carm
    p_w, n_w = t.apply(along_axis_centre(cams, blobs, est.p_h_m, est.n_h)), t.apply_vector(est.n_h)
    if n_w @ forward_w < 0:
        n_w = -n_w
    return FluoroPose(p_w, n_w / np.linalg.norm(n_w), True, "", est.reprojection_px)


__all__ = ["FluoroPose", "Registration", "bead_centroid", "bead_rois", "fit_axis_profile", "reconstruct", "register",
           "register_from_exposure", "segment_magnet"]
