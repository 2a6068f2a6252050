"""The twin's optics beyond the tracker's pinhole model (docs/architecture.md §3): the two ways the
lab's images differ from what the tracker's calibration predicts.

- Calibration error: the images are formed by cameras that differ from the calibration the
  tracker uses by a small random perturbation (principal point, focal length, extrinsic rotation
  and translation), scaled so that it displaces image points of the working volume by
  ``calibration_error_px`` RMS — the reprojection error a good OpenCV stereo calibration
  reports is a few tenths of a pixel.
- Refraction: the magnet sits in water behind a planar interface normal to each camera's
  optical axis (the phantom's wall), ``water_path_m`` in front of the holder origin.  A point at
  camera depth z behind the interface at depth d is seen along the exact Snell ray (air n = 1,
  water ``index``), at the paraxial apparent depth ``d + (z − d)/index``; a pinhole tracker in
  air sees the magnet slightly magnified and displaced.

Pure functions; metres, pixels, the holder frame H, camera frames in the OpenCV convention.
"""

from __future__ import annotations

import math

import numpy as np

from control.tracking.camera_model import PinholeCamera, StereoCalibration
from control.tracking.config import RefractionConfig

_WORK_HALF_M = 0.015   # the working volume the calibration error is measured on: ±15 mm cube


def _rotvec(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (rad), Rodrigues."""
    a = float(np.linalg.norm(w))
    if a < 1e-15:
        return np.eye(3)
    k = w / a
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * kx + (1.0 - np.cos(a)) * kx @ kx


def workspace_points_h(n_per_axis: int = 5) -> np.ndarray:
    """A grid (N, 3) m over the ±15 mm cube about the holder origin (where the magnet moves)."""
    s = np.linspace(-_WORK_HALF_M, _WORK_HALF_M, n_per_axis)
    g = np.stack(np.meshgrid(s, s, s, indexing="ij"), axis=-1).reshape(-1, 3)
    return g + np.array([0.0, 0.0, 0.010])


def _perturb(cam: PinholeCamera, d: np.ndarray, scale: float) -> PinholeCamera:
    """``cam`` with the unit perturbation ``d`` (8,) scaled: principal point (px), focal (relative
    to the half width), rotation (px at the focal length), translation (px at the target depth)."""
    f = cam.focal_px
    z = float(np.linalg.norm(cam.t))
    k = cam.K.copy()
    k[0, 2] += scale * d[0]
    k[1, 2] += scale * d[1]
    rel_f = scale * d[2] / (0.5 * cam.width)
    k[0, 0] *= 1.0 + rel_f
    k[1, 1] *= 1.0 + rel_f
    r = _rotvec(scale * d[3:6] / f) @ cam.R
    t = cam.t + scale * np.array([d[6], d[7], 0.0]) * (z / f)
    return PinholeCamera(cam.width, cam.height, k, cam.dist.copy(), r, t)


def displacement_rms_px(a: PinholeCamera, b: PinholeCamera, pts_h: np.ndarray) -> float:
    """RMS distance (px) between the two cameras' projections of the points."""
    return float(np.sqrt(np.mean(np.sum((a.project(pts_h) - b.project(pts_h)) ** 2, axis=1))))


def perturbed_camera(cam: PinholeCamera, error_px: float, rng: np.random.Generator) -> PinholeCamera:
    """A random perturbation of ``cam`` displacing the working volume's image by ``error_px`` RMS."""
    if error_px <= 0.0:
        return cam
    d = rng.standard_normal(8)
    pts = workspace_points_h()
    scale = error_px / max(displacement_rms_px(cam, _perturb(cam, d, 1.0), pts), 1e-12)
    # The map is linear to first order; one correction step makes the RMS exact to < 0.1 %.
    scale *= error_px / max(displacement_rms_px(cam, _perturb(cam, d, scale), pts), 1e-12)
    return _perturb(cam, d, scale)


def perturbed_calibration(calib: StereoCalibration, error_px: float, seed: int) -> StereoCalibration:
    """The cameras the images are formed with: ``calib`` perturbed per camera (deterministic in
    ``seed``) so that each displaces image points by ``error_px`` RMS; ``calib`` itself at 0."""
    if error_px <= 0.0:
        return calib
    rng = np.random.default_rng([int(seed), 0xCA1B])
    return StereoCalibration(perturbed_camera(calib.left, error_px, rng),
                             perturbed_camera(calib.right, error_px, rng))


def interface_depth_m(cam: PinholeCamera, refr: RefractionConfig) -> float:
    """Camera-frame depth (m) of the planar air/water interface in front of ``cam``."""
    return float(cam.t[2]) - refr.water_path_m


def _apparent_camera(x: float, y: float, z: float, d: float, nw: float) -> tuple[float, float, float]:
    """One point (camera frame) behind the interface at depth d: where the camera sees it."""
    if z <= d:
        return x, y, z
    rho = math.hypot(x, y)
    h = z - d
    if rho < 1e-15:
        return x, y, d + h / nw
    q = nw * rho * d / (h + nw * d)                     # paraxial start
    for _ in range(6):
        a1 = math.sqrt(q * q + d * d)
        a2 = math.sqrt((rho - q) ** 2 + h * h)
        f = q / a1 - nw * (rho - q) / a2
        df = d * d / a1 ** 3 + nw * h * h / a2 ** 3
        q = min(max(q - f / df, 0.0), rho)
    z_app = d + h / nw
    s = q / rho * z_app / d
    return x * s, y * s, z_app


def apparent_points_h(cam: PinholeCamera, p_h: np.ndarray, refr: RefractionConfig) -> np.ndarray:
    """Where the pinhole camera ``cam`` sees the points (N, 3) in H through the interface: on the
    exact refracted ray, at the paraxial apparent depth.  Points in front of the interface are
    unchanged.  Newton's method on Snell's law in the plane of incidence (6 steps: sines agree to
    1e-12); scalar arithmetic, as it is called for the magnet's two ends."""
    pc = cam.to_camera(p_h)
    d = interface_depth_m(cam, refr)
    app = np.array([_apparent_camera(float(x), float(y), float(z), d, refr.index) for x, y, z in pc])
    return (app - cam.t) @ cam.R          # R^T (x_c − t) per row


def apparent_segment(cam: PinholeCamera, p_h: np.ndarray, n_h: np.ndarray, length_m: float,
                     refr: RefractionConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """The magnet's axis segment (centre p, axis n, length L) as ``cam`` sees it through the
    interface: apparent centre (3,), unit axis (3,) and apparent length (m)."""
    n = np.asarray(n_h, float) / np.linalg.norm(n_h)
    ends = np.vstack([p_h - 0.5 * length_m * n, p_h + 0.5 * length_m * n])
    a, b = apparent_points_h(cam, ends, refr)
    d = b - a
    ln = float(np.linalg.norm(d))
    return 0.5 * (a + b), d / ln, ln
