"""Stereo reconstruction of the magnet's axis line and centre in the holder frame H.

Each view's blob axis back-projects (through the undistorted centroid and endpoints) to a plane
through its camera centre; the magnet's axis is the intersection line of the two planes
(direction ``n ∝ n_left × n_right``).  The centre is where each view's centroid ray meets that
line (averaged over the views), after removing the perspective shift of the silhouette's
centroid (the nearer half of a tilted magnet looks longer and wider).  The residual is the
reprojection error of the centre.  Metres, pixels, unit vectors in H.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.tracking.camera_model import PinholeCamera
from control.tracking.segmentation import Blob


@dataclass(frozen=True)
class AxisEstimate:
    p_h_m: np.ndarray            # (3,) magnet centre
    n_h: np.ndarray              # (3,) unit axis direction (sign not yet resolved)
    reprojection_px: float       # RMS over the two views of |project(p) − centroid|
    length_m: float              # magnet length seen by the two views (mean)
    plane_angle_deg: float       # angle between the two back-projected planes


def view_plane(cam: PinholeCamera, blob: Blob) -> np.ndarray:
    """Unit normal (3,) in H of the plane through the camera centre and the blob's axis."""
    rays = cam.rays_h(np.vstack([blob.endpoints_px, blob.centroid_px]))
    return np.linalg.svd(rays)[2][-1]


def _line_param(x0: np.ndarray, d: np.ndarray, origin: np.ndarray, ray: np.ndarray) -> float:
    """Parameter s of the point x0 + s d closest to the ray origin + a · ray (closed form of the
    2 × 2 normal equations)."""
    dd, dr, rr = float(d @ d), float(d @ ray), float(ray @ ray)
    w = origin - x0
    wd, wr = float(w @ d), float(w @ ray)
    det = dr * dr - dd * rr
    return (wr * dr - wd * rr) / det


def silhouette_centroid_px(cam: PinholeCamera, p_h: np.ndarray, n_h: np.ndarray, length_m: float,
                           samples: int = 33) -> np.ndarray:
    """Area centroid (2,) px of a thin cylinder's projection (width ∝ 1/depth), which differs
    from ``project(p)`` under perspective."""
    return _centroid_and_projection(cam, p_h, n_h, length_m, samples)[0]


def _centroid_and_projection(cam: PinholeCamera, p_h: np.ndarray, n_h: np.ndarray, length_m: float,
                             samples: int = 33) -> tuple[np.ndarray, np.ndarray]:
    """``silhouette_centroid_px`` and ``project(p)`` from one projection of the samples."""
    s = np.linspace(-0.5, 0.5, samples) * length_m
    pts = np.vstack([p_h[None, :] + s[:, None] * n_h[None, :], p_h[None, :]])
    pc = pts @ cam.R.T + cam.t
    uv_all = cam.distort_normalised(pc[:, :2] / pc[:, 2:3])
    uv, z = uv_all[:-1], pc[:-1, 2]
    mid = 0.5 * (uv[1:] + uv[:-1])
    w = np.linalg.norm(np.diff(uv, axis=0), axis=1) * (2.0 / (z[1:] + z[:-1]))
    return (mid * w[:, None]).sum(axis=0) / w.sum(), uv_all[-1]


def triangulate_axis(left: PinholeCamera, right: PinholeCamera, blob_l: Blob, blob_r: Blob,
                     length_m: float, correct_perspective: bool = True) -> AxisEstimate | None:
    """Magnet axis and centre in H from the two views' blobs (None if the planes are parallel)."""
    cams = (left, right)
    blobs = (blob_l, blob_r)
    # Rays (H) through each blob's two endpoints and centroid.
    rays = [c.rays_h(np.vstack([b.endpoints_px, b.centroid_px])) for c, b in zip(cams, blobs, strict=True)]
    normals = [np.linalg.svd(r)[2][-1] for r in rays]
    centres = [c.centre_h for c in cams]
    d = np.cross(normals[0], normals[1])
    sin_ang = float(np.linalg.norm(d))
    if sin_ang < 1e-6:
        return None
    d = d / sin_ang
    # The point of both planes nearest the origin: minimum-norm solution of A x = b (A: 2 × 3).
    a = np.vstack(normals)
    b = np.array([normals[k] @ centres[k] for k in range(2)])
    x0 = a.T @ np.linalg.solve(a @ a.T, b)
    s_c = [_line_param(x0, d, centres[k], rays[k][2]) for k in range(2)]
    p = x0 + 0.5 * (s_c[0] + s_c[1]) * d
    centroids = [b_.centroid_px for b_ in blobs]
    if correct_perspective:
        shifts = []
        for c in cams:
            # 9 samples: the midpoint rule on this smooth weight is within 1e-3 px of 33 samples
            sil, proj = _centroid_and_projection(c, p, d, length_m, samples=9)
            shifts.append(sil - proj)
        centroids = [centroids[k] - shifts[k] for k in range(2)]
        s_c = [_line_param(x0, d, centres[k], cams[k].rays_h(centroids[k])[0]) for k in range(2)]
        p = x0 + 0.5 * (s_c[0] + s_c[1]) * d
    err = [float(np.linalg.norm(cams[k].project(p)[0] - centroids[k])) for k in range(2)]
    lengths = [abs(_line_param(x0, d, centres[k], rays[k][1]) - _line_param(x0, d, centres[k], rays[k][0]))
               for k in range(2)]
    return AxisEstimate(
        p_h_m=p,
        n_h=d,
        reprojection_px=float(np.sqrt(np.mean(np.square(err)))),
        length_m=float(np.mean(lengths)),
        plane_angle_deg=float(np.degrees(np.arcsin(min(sin_ang, 1.0)))),
    )


def triangulate_points(left: PinholeCamera, right: PinholeCamera, uv_l: np.ndarray, uv_r: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of corresponding distorted pixels (N, 2) → points (N, 3) in H,
    on undistorted normalised coordinates."""
    xl = left.undistort(uv_l)
    xr = right.undistort(uv_r)
    pl = np.hstack([left.R, left.t[:, None]])
    pr = np.hstack([right.R, right.t[:, None]])
    out = np.empty((xl.shape[0], 3))
    for i in range(xl.shape[0]):
        a = np.vstack([xl[i, 0] * pl[2] - pl[0], xl[i, 1] * pl[2] - pl[1],
                       xr[i, 0] * pr[2] - pr[0], xr[i, 1] * pr[2] - pr[1]])
        _, _, vt = np.linalg.svd(a)
        out[i] = vt[-1, :3] / vt[-1, 3]
    return out
