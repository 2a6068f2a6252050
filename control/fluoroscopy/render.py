"""Attenuation projections of the magnet, the guidewire behind it and the fiducial beads, with
quantum noise (Beer–Lambert, Poisson).

For every detector pixel (supersampled ``ss × ss``) the ray from the focal spot is intersected in
closed form with each object: a finite cylinder for the magnet and each wire segment, a sphere
per bead.  The expected count is ``N_open · exp(−Σ μ_k L_k)`` with ``N_open`` the detected photons
of an unobstructed pixel at the configured dose; the image is one Poisson draw of it, and the
tracker works on its log-attenuation ``−ln(N / N_open)``.  Objects are given in W and moved into
the C-arm frame with the C-arm's *true* placement (``world_from_carm``).  Metres, pixels.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from control.fluoroscopy.config import FluoroscopyConfig
from control.frames import RigidTransform
from control.tracking.camera_model import PinholeCamera

SUPERSAMPLE = 4
"""Sub-rays per pixel side: a pixel integrates over its area.  The magnet is ~3 px wide on the
detector; 2 × 2 point samples of its sharp-edged profile alias into the image (the lines it
draws shift by up to ~0.05 px with their sub-pixel phase, a ~0.2° tilt of the reconstructed axis
that the scene does not have), 4 × 4 leave < 0.01° (tests/control/fluoroscopy/test_pose.py)."""


@dataclass(frozen=True)
class Roi:
    """A square region of the detector: top-left pixel (u0, v0) and side (px)."""

    u0: int
    v0: int
    size: int


@dataclass(frozen=True)
class Scene:
    """What the X-rays see, in W: the magnet (centre, unit axis, length, diameter), the guidewire
    as a polyline ending at the magnet's back, and the fiducial beads."""

    magnet_p_w_m: np.ndarray
    magnet_n_w: np.ndarray
    magnet_length_m: float
    magnet_diameter_m: float
    wire_w_m: np.ndarray          # (K, 3), K ≥ 2 (or empty)
    beads_w_m: np.ndarray         # (B, 3)


def open_counts(cfg: FluoroscopyConfig) -> float:
    """Detected photons of an unobstructed pixel per frame."""
    pixel_mm2 = (cfg.pixel_pitch_m * 1e3) ** 2
    return cfg.dose_ngy_per_frame * cfg.photons_per_mm2_per_ngy * pixel_mm2 * cfg.detector_efficiency


def pixel_rays(cam: PinholeCamera, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
    """Unit ray directions (len(v), len(u), 3) in the camera's reference frame through the pixel
    positions ``u_px`` × ``v_px`` (sub-pixel centres)."""
    k = cam.K
    x = (np.asarray(u_px, dtype=float)[None, :] - k[0, 2]) / k[0, 0]
    y = (np.asarray(v_px, dtype=float)[:, None] - k[1, 2]) / k[1, 1]
    d = (x[..., None] * cam.R[0] + y[..., None] * cam.R[1]) + cam.R[2]   # R^T [x, y, 1]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _subgrid(roi: Roi, ss: int) -> np.ndarray:
    """Sub-pixel centre coordinates (ss·size,) along one axis of ``roi``, from its origin."""
    return (np.arange(roi.size * ss) + 0.5) / ss - 0.5


def _box(cam: PinholeCamera, pts_c: np.ndarray, margin_m: float, roi: Roi, ss: int) -> tuple[slice, slice] | None:
    """Sub-pixel index ranges (rows, cols) of ``roi`` that can see the points ``pts_c`` (C) grown
    by ``margin_m``; None when the object is outside the ROI."""
    uv = cam.project(pts_c)
    z = cam.to_camera(pts_c)[:, 2]
    grow = 2.0 + margin_m * cam.focal_px / max(float(z.min()), 1e-6)
    lo = (uv.min(axis=0) - grow - [roi.u0, roi.v0] + 0.5) * ss
    hi = (uv.max(axis=0) + grow - [roi.u0, roi.v0] + 0.5) * ss
    n = roi.size * ss
    c0, r0 = max(int(np.floor(lo[0])), 0), max(int(np.floor(lo[1])), 0)
    c1, r1 = min(int(np.ceil(hi[0])), n), min(int(np.ceil(hi[1])), n)
    if c1 <= c0 or r1 <= r0:
        return None
    return slice(r0, r1), slice(c0, c1)


def cylinder_path(o: np.ndarray, d: np.ndarray, centre: np.ndarray, axis: np.ndarray, radius: float,
                  half_length: float) -> np.ndarray:
    """Chord length (m) of rays ``o + s d`` (d unit, (..., 3)) through a finite solid cylinder."""
    w = o - centre
    da = d @ axis
    wa = float(w @ axis)
    dp = d - da[..., None] * axis
    wp = w - wa * axis
    a = np.einsum("...i,...i->...", dp, dp)
    b = 2.0 * (dp @ wp)
    c = float(wp @ wp) - radius * radius
    disc = b * b - 4.0 * a * c
    ok = (disc > 0.0) & (a > 1e-18)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    a_safe = np.where(ok, a, 1.0)
    s1, s2 = (-b - sq) / (2 * a_safe), (-b + sq) / (2 * a_safe)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half_length - wa) / da, (half_length - wa) / da
    lo_ax = np.where(np.abs(da) > 1e-12, np.minimum(t1, t2), -np.inf)
    hi_ax = np.where(np.abs(da) > 1e-12, np.maximum(t1, t2), np.inf)
    inside_slab = (np.abs(da) > 1e-12) | (abs(wa) <= half_length)   # a ray parallel to the caps
    lo, hi = np.maximum(s1, lo_ax), np.minimum(s2, hi_ax)
    return np.where(ok & inside_slab, np.maximum(hi - lo, 0.0), 0.0)


def sphere_path(o: np.ndarray, d: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Chord length (m) of rays ``o + s d`` (d unit) through a solid sphere."""
    w = centre - o
    s = d @ w
    perp2 = float(w @ w) - s * s
    return np.where((perp2 < radius * radius) & (s > 0), 2.0 * np.sqrt(np.maximum(radius * radius - perp2, 0.0)), 0.0)


def line_integral(cfg: FluoroscopyConfig, cam: PinholeCamera, world_from_carm: RigidTransform, scene: Scene,
                  roi: Roi, ss: int = SUPERSAMPLE) -> np.ndarray:
    """Σ μ L per sub-pixel ray (ss·size, ss·size), dimensionless.  Each object is traced only on
    the rays of its projected bounding box (the rest of the ROI sees nothing of it)."""
    to_c = world_from_carm.inverse()
    o = cam.centre_h
    grid = _subgrid(roi, ss)
    total = np.zeros((roi.size * ss, roi.size * ss))

    def add(pts_c: np.ndarray, margin_m: float, trace) -> None:
        box = _box(cam, pts_c, margin_m, roi, ss)
        if box is not None:
            rows, cols = box
            d = pixel_rays(cam, roi.u0 + grid[cols], roi.v0 + grid[rows])
            total[rows, cols] += trace(d)

    p = to_c.apply(scene.magnet_p_w_m)
    n = to_c.apply_vector(scene.magnet_n_w)
    n = n / np.linalg.norm(n)
    h, r = 0.5 * scene.magnet_length_m, 0.5 * scene.magnet_diameter_m
    add(np.array([p - h * n, p + h * n]), r,
        lambda d: cfg.mu_magnet_per_m * cylinder_path(o, d, p, n, r, h))
    wire = to_c.apply(scene.wire_w_m) if len(scene.wire_w_m) else np.zeros((0, 3))
    rw = 0.5 * cfg.wire_diameter_m
    for a, b in itertools.pairwise(wire):
        length = float(np.linalg.norm(b - a))
        pieces = max(1, int(np.ceil(length / 0.004)))       # short pieces: small bounding boxes
        for k in range(pieces):
            a_k, b_k = a + (b - a) * k / pieces, a + (b - a) * (k + 1) / pieces
            piece_m = length / pieces
            c_k, ax = 0.5 * (a_k + b_k), (b_k - a_k) / max(piece_m, 1e-12)
            add(np.array([a_k, b_k]), rw,
                lambda d, c_k=c_k, ax=ax, h_k=0.5 * piece_m: cfg.mu_wire_per_m * cylinder_path(o, d, c_k, ax, rw, h_k))
    for bead in to_c.apply(scene.beads_w_m) if len(scene.beads_w_m) else []:
        add(np.atleast_2d(bead), cfg.bead_radius_m,
            lambda d, bead=bead: cfg.mu_bead_per_m * sphere_path(o, d, bead, cfg.bead_radius_m))
    return total


def pixel_transmission(mu_l: np.ndarray, size: int, ss: int) -> np.ndarray:
    """Each pixel's mean transmission over its ``ss × ss`` sub-rays, ``mean exp(−μL)`` (size, size):
    the detector integrates the photons over the pixel's area.  Only the rays that cross an
    object are exponentiated (the rest transmit 1)."""
    idx = np.flatnonzero(mu_l)
    rows, cols = np.divmod(idx, size * ss)
    pix = (rows // ss) * size + cols // ss
    absorbed = np.bincount(pix, weights=-np.expm1(-mu_l.ravel()[idx]), minlength=size * size)
    return (1.0 - absorbed / (ss * ss)).reshape(size, size)


def exposure(cfg: FluoroscopyConfig, transmission: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """Log-attenuation image ``−ln(N / N_open)`` of one Poisson draw N of the expected counts
    ``N_open · transmission`` at the configured dose (``rng=None``: the noise-free expectation)."""
    if rng is None:
        return -np.log(transmission)
    n_open = open_counts(cfg)
    counts = rng.poisson(n_open * transmission).astype(float)
    return -np.log(np.maximum(counts, 0.5) / n_open)


def render(cfg: FluoroscopyConfig, cam: PinholeCamera, world_from_carm: RigidTransform, scene: Scene, roi: Roi,
           rng: np.random.Generator | None, ss: int = SUPERSAMPLE) -> np.ndarray:
    """Log-attenuation image (size, size) of ``roi`` (``exposure`` of the scene's transmission;
    ``rng=None``: the noise-free expectation)."""
    mu_l = line_integral(cfg, cam, world_from_carm, scene, roi, ss)
    return exposure(cfg, pixel_transmission(mu_l, roi.size, ss), rng)


def roi_around(cam: PinholeCamera, p_c: np.ndarray, size: int) -> Roi:
    """A ``size``-pixel square centred on the projection of ``p_c`` (C), clamped to the detector."""
    uv = cam.project(np.atleast_2d(p_c))[0]
    u0 = int(np.clip(round(uv[0] - size / 2), 0, cam.width - size))
    v0 = int(np.clip(round(uv[1] - size / 2), 0, cam.height - size))
    return Roi(u0, v0, size)


__all__ = ["SUPERSAMPLE", "Roi", "Scene", "cylinder_path", "exposure", "line_integral", "open_counts", "pixel_rays",
           "pixel_transmission", "render", "roi_around", "sphere_path"]
