"""Frames and tip-angle conventions (docs/architecture.md §2, paper Fig. guidewire_frames).

- MPEM frame M: the field model's own frame (+y towards the coils).
- World frame W: centre of the coil cover, z from the coils into the workspace;
  by default ``x_W = x, y_W = z, z_W = 0.20 − y`` (``p_W = R_WM p_M + t_WM``).
- Holder frame H: the reference of the tip angles; ``n = R_WH R_y(α) R_x(β) e_z``,
  i.e. ``n_H = [sin α cos β, −sin β, cos α cos β]``.
- Body frame B at the magnet: ``R_WB = R_WH R_y(α) R_x(β)``, ``e_Bz = n``.
Angles in radians unless a name says ``_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``skew(v) w = v × w`` (3, 3)."""
    x, y, z = (float(c) for c in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` for 3-vectors (same result as ``np.cross``, ~20× cheaper on single vectors)."""
    ax, ay, az = (float(c) for c in a)
    bx, by, bz = (float(c) for c in b)
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def n_from_angles(alpha_rad: float, beta_rad: float, r_wh: np.ndarray) -> np.ndarray:
    """Dipole direction in W from the tip angles (α about e_Hy, β about e_Hx)."""
    ca, sa, cb, sb = np.cos(alpha_rad), np.sin(alpha_rad), np.cos(beta_rad), np.sin(beta_rad)
    return np.asarray(r_wh) @ np.array([sa * cb, -sb, ca * cb])


def angles_from_n(n_w: np.ndarray, r_wh: np.ndarray) -> tuple[float, float]:
    """Tip angles (α, β) in rad of a direction n in W (inverse of n_from_angles)."""
    x, y, z = (np.asarray(n_w, dtype=float) @ np.asarray(r_wh)).tolist()  # R_WH^T n, as floats
    norm = math.sqrt(x * x + y * y + z * z)
    beta = math.asin(max(-1.0, min(1.0, -y / norm)))
    alpha = math.atan2(x / norm, z / norm)
    return alpha, beta


def body_rotation(alpha_rad: float, beta_rad: float, r_wh: np.ndarray) -> np.ndarray:
    """``R_WB`` (body → world); the paper's R (world → body) is its transpose."""
    return np.asarray(r_wh) @ rot_y(alpha_rad) @ rot_x(beta_rad)


def body_rotation_from_n(n_w: np.ndarray, r_wh: np.ndarray) -> np.ndarray:
    """``R_WB`` of a measured direction, through its tip angles (regular for |β| < 90°)."""
    a, b = angles_from_n(n_w, r_wh)
    return body_rotation(a, b, r_wh)


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def quaternion_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation matrix, w ≥ 0 (Shepperd's method: the largest of
    the four squared components is computed first, so no branch divides by a small number)."""
    r = np.asarray(r, dtype=float)
    tr = float(np.trace(r))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    n = math.sqrt(sum(x * x for x in q))
    sign = 1.0 if q[0] >= 0 else -1.0
    w, x, y, z = (float(sign * c / n) for c in q)
    return w, x, y, z


def frame_from_axis(axis: np.ndarray, column: int = 2) -> np.ndarray:
    """A rotation whose ``column``-th column is the unit vector along ``axis`` (the other two
    completed right-handed; which ones is arbitrary but deterministic)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(ref, a)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    cols = [u, v, a]  # (u, v, a) is right-handed
    order = {2: (0, 1, 2), 0: (2, 0, 1), 1: (1, 2, 0)}[column]
    return np.column_stack([cols[k] for k in order])


@dataclass(frozen=True)
class RigidTransform:
    """``x_to = R x_from + t`` (metres)."""

    rotation: np.ndarray
    translation_m: np.ndarray

    @staticmethod
    def identity() -> RigidTransform:
        return RigidTransform(np.eye(3), np.zeros(3))

    def apply(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p) @ self.rotation.T + self.translation_m

    def apply_vector(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v) @ self.rotation.T

    def inverse(self) -> RigidTransform:
        rt = self.rotation.T
        return RigidTransform(rt, -rt @ self.translation_m)

    def compose(self, other: RigidTransform) -> RigidTransform:
        """``self ∘ other``: first other, then self."""
        return RigidTransform(self.rotation @ other.rotation, self.rotation @ other.translation_m + self.translation_m)

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_m
        return m


def default_mpem_to_world(cover_y_m: float = 0.20) -> RigidTransform:
    """The data README's W: ``x_W = x, y_W = z, z_W = cover_y − y``."""
    r = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    return RigidTransform(r, np.array([0.0, 0.0, cover_y_m]))
