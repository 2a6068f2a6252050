"""Pinhole camera model, OpenCV convention (``x_cam = R x_H + t``; pixels ``u = K distort(x/z)``).

Pure functions of a calibration: projection (with distortion), undistortion to normalised
image coordinates, projection matrices, back-projected rays and planes, all in the holder
frame H, metres and pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from control.tracking.config import CameraCalibration, CamerasConfig

# Iterate the undistortion to convergence (OpenCV's default is a fixed 5 iterations).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)


@dataclass(frozen=True)
class PinholeCamera:
    """One calibrated camera (holder → camera extrinsics, metres)."""

    width: int
    height: int
    K: np.ndarray          # (3, 3)
    dist: np.ndarray       # (4|5|8,)
    R: np.ndarray          # (3, 3) holder → camera
    t: np.ndarray          # (3,) m
    # (k1, k2, p1, p2, k3, k4, k5, k6, fx, skew, cx, fy, cy) as floats, once (K and dist are not changed in place)
    _coef: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        k = np.zeros(8)
        k[: self.dist.size] = self.dist
        kk = self.K
        object.__setattr__(self, "_coef", (*(float(v) for v in k), float(kk[0, 0]), float(kk[0, 1]),
                                           float(kk[0, 2]), float(kk[1, 1]), float(kk[1, 2])))

    @staticmethod
    def from_config(c: CameraCalibration) -> PinholeCamera:
        return PinholeCamera(c.width, c.height, np.asarray(c.K, dtype=float), np.asarray(c.dist, dtype=float),
                             np.asarray(c.R, dtype=float), np.asarray(c.t, dtype=float))

    @property
    def centre_h(self) -> np.ndarray:
        """Camera centre in H (m)."""
        return -self.R.T @ self.t

    @property
    def focal_px(self) -> float:
        return float(0.5 * (self.K[0, 0] + self.K[1, 1]))

    def projection_matrix(self) -> np.ndarray:
        """``P = K [R | t]`` (3, 4) for undistorted pixels."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def to_camera(self, p_h: np.ndarray) -> np.ndarray:
        """Points (N, 3) in H → camera frame (N, 3)."""
        return np.atleast_2d(p_h) @ self.R.T + self.t

    def project(self, p_h: np.ndarray) -> np.ndarray:
        """Points (N, 3) m in H → distorted pixel coordinates (N, 2) (points must be in front);
        the OpenCV rational/tangential model (same result as ``cv2.projectPoints``)."""
        pc = np.atleast_2d(np.asarray(p_h, dtype=float)) @ self.R.T + self.t
        return self.distort_normalised(pc[:, :2] / pc[:, 2:3])

    def distort_normalised(self, xy: np.ndarray) -> np.ndarray:
        """Normalised undistorted coordinates (N, 2) → distorted pixels (N, 2)."""
        k1, k2, p1, p2, k3, k4, k5, k6, fx, sk, cx, fy, cy = self._coef
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        out = np.empty((xy.shape[0], 2))
        out[:, 0] = fx * xd + sk * yd + cx
        out[:, 1] = fy * yd + cy
        return out

    def undistort(self, uv_px: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) → normalised image coordinates (N, 2) (``x/z, y/z``)."""
        uv = np.ascontiguousarray(np.atleast_2d(uv_px), dtype=np.float64).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(uv, self.K, self.dist, R=None, P=None, criteria=_UNDISTORT_CRITERIA)
        return xy.reshape(-1, 2)

    def rays_h(self, uv_px: np.ndarray) -> np.ndarray:
        """Unit back-projected ray directions (N, 3) in H of distorted pixels (N, 2)."""
        xy = self.undistort(uv_px)
        d_c = np.hstack([xy, np.ones((xy.shape[0], 1))])
        d_h = d_c @ self.R          # R^T d_c for each row
        return d_h / np.linalg.norm(d_h, axis=1, keepdims=True)

    def in_image(self, uv_px: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        uv = np.atleast_2d(uv_px)
        return ((uv[:, 0] >= margin_px) & (uv[:, 0] <= self.width - 1 - margin_px)
                & (uv[:, 1] >= margin_px) & (uv[:, 1] <= self.height - 1 - margin_px))


@dataclass(frozen=True)
class StereoCalibration:
    """The two cameras of the stereo pair (both relative to the holder frame H)."""

    left: PinholeCamera
    right: PinholeCamera

    @staticmethod
    def from_config(cfg: CamerasConfig) -> StereoCalibration:
        return StereoCalibration(PinholeCamera.from_config(cfg.left), PinholeCamera.from_config(cfg.right))

    @staticmethod
    def from_yaml(path: Path | str) -> StereoCalibration:
        """A ``CAMERAS.yaml`` with entries ``left`` and ``right`` (``width, height, K, dist, R, t``);
        a full system config with a ``cameras:`` section is accepted too."""
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f"cannot read camera calibration {path}: {exc}") from exc
        if isinstance(data, dict) and "cameras" in data and isinstance(data["cameras"], dict):
            data = data["cameras"]
        if not isinstance(data, dict) or "left" not in data or "right" not in data:
            raise ValueError(f"{path}: expected a mapping with entries 'left' and 'right'")
        try:
            left = CameraCalibration.model_validate(data["left"])
            right = CameraCalibration.model_validate(data["right"])
        except Exception as exc:  # pydantic ValidationError: name the file
            raise ValueError(f"{path}: invalid camera calibration: {exc}") from exc
        return StereoCalibration(PinholeCamera.from_config(left), PinholeCamera.from_config(right))


def look_at_rotation(centre_h: np.ndarray, target_h: np.ndarray, down_h: np.ndarray) -> np.ndarray:
    """Holder → camera rotation of a camera at ``centre_h`` looking at ``target_h`` with the image's
    y axis (down) as close as possible to ``down_h``."""
    z = np.asarray(target_h, float) - np.asarray(centre_h, float)
    z /= np.linalg.norm(z)
    y = np.asarray(down_h, float) - (np.asarray(down_h, float) @ z) * z
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("down direction is parallel to the viewing direction")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.vstack([x, y, z])
