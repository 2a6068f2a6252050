"""Config models of the ``cameras:`` and ``tracking:`` sections.

``control/config.py`` imports this module while it builds ``Config``; to avoid an import cycle
the models derive from a local base with exactly the settings of ``control.config.Strict``
(unknown keys and non-finite numbers are errors, frozen).
Units in the field names; camera calibrations follow the OpenCV convention.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import Field, field_validator, model_validator

from control.schema import Rotation3, StrictModel


class CameraCalibration(StrictModel):
    """One pinhole camera, OpenCV convention: ``x_cam = R x_holder + t`` (metres), pixel
    ``u = K · distort(x_cam / z_cam)``; ``dist`` = (k1, k2, p1, p2[, k3[, k4, k5, k6]])."""

    width: int = Field(gt=0, le=16384)
    height: int = Field(gt=0, le=16384)
    K: list[list[float]]
    dist: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0])
    R: Rotation3
    t: tuple[float, float, float]

    @field_validator("K")
    @classmethod
    def _check_k(cls, v: list[list[float]]) -> list[list[float]]:
        k = np.asarray(v, dtype=float)
        if k.shape != (3, 3):
            raise ValueError("K must be a 3x3 matrix")
        if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], [0.0, 0.0, 1.0]) or k[1, 0] != 0 or k[2, 0] != 0:
            raise ValueError("K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        return v

    @field_validator("dist")
    @classmethod
    def _check_dist(cls, v: list[float]) -> list[float]:
        if len(v) not in (4, 5, 8):
            raise ValueError("dist must have 4, 5 or 8 coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]])")
        return v



class RefractionConfig(StrictModel):
    """The planar air/water interface between each twin camera and the magnet
    (``control.twin.optics``).  ``enabled: null`` = on wherever the wire is in water (every
    guidewire preset except ``air``)."""

    enabled: bool | None = None
    index: float = Field(1.333, ge=1.0, le=2.0)               # water at 20 °C (sodium D line)
    water_path_m: float = Field(0.02, ge=0.0, le=0.2)         # water in front of the holder origin


class TwinRenderConfig(StrictModel):
    """Image formation of the twin's backlit cameras (8-bit grey levels, DN) and the optics the
    tracker does not model (calibration error, refraction; ``control.twin.optics``)."""

    background_dn: float = Field(210.0, ge=1.0, le=255.0)     # LED backlight at the image centre
    vignetting: float = Field(0.12, ge=0.0, lt=1.0)           # relative fall-off at the corners
    magnet_dn: float = Field(35.0, ge=0.0, le=255.0)          # the opaque magnet's grey level
    read_noise_dn: float = Field(1.5, ge=0.0)                 # sigma^2 = read^2 + gain * level
    shot_noise_gain_dn: float = Field(0.04, ge=0.0)
    blur_sigma_px: float = Field(0.7, ge=0.0, le=5.0)         # optics/defocus (Gaussian)
    bubble_prob: float = Field(0.05, ge=0.0, le=1.0)          # per frame and view
    refraction_prob: float = Field(0.05, ge=0.0, le=1.0)      # per frame and view
    noise_bank: int = Field(8, ge=4, le=64)                   # precomputed noisy backgrounds
    magnet_length_m: float = Field(0.009, gt=0.0)
    magnet_diameter_m: float = Field(0.0006, gt=0.0)
    # Fraction of artefacts placed over the magnet's window (they touch or merge with it).
    artefact_on_magnet_prob: float = Field(0.1, ge=0.0, le=1.0)
    # RMS image displacement (px) between the cameras that form the images and the tracker's
    # calibration: a good stereo calibration's reprojection error is a few tenths of a pixel.
    calibration_error_px: float = Field(0.3, ge=0.0, le=20.0)
    refraction: RefractionConfig = RefractionConfig()


class OpenCVSourcesConfig(StrictModel):
    """``type: opencv``: two ``cv2.VideoCapture`` sources (device index or video / image-sequence
    path) and the recorded empty frames used as the background reference."""

    left: int | str = 0
    right: int | str = 1
    background_left: Path | None = None
    background_right: Path | None = None


class BaslerConfig(StrictModel):
    """``type: basler`` (pypylon): camera serial numbers (empty: first two found)."""

    serial_left: str = ""
    serial_right: str = ""
    exposure_us: float = Field(1000.0, gt=0.0)
    timeout_ms: int = Field(1000, gt=0)
    background_left: Path | None = None
    background_right: Path | None = None
    # pylon camera emulation only (PYLON_CAMEMU=2): serve these image files / folders.
    emulation_images_left: Path | None = None
    emulation_images_right: Path | None = None


def _default_left() -> CameraCalibration:
    # The twin's left camera: 0.30 m from the holder origin, looking along ≈ +y_H (sees α).
    return CameraCalibration(
        width=1440, height=1080, K=[[3000.0, 0.0, 716.3], [0.0, 3000.0, 543.8], [0.0, 0.0, 1.0]],
        dist=[-0.08, 0.05, 0.0004, -0.0003, 0.0],
        R=[[-0.998752339, -0.049937617, 0.0], [-0.004141955, 0.082839096, 0.996554328],
           [-0.049765548, 0.995310966, -0.082942580]],
        t=(0.0, 0.0, 0.301413337))


def _default_right() -> CameraCalibration:
    # The twin's right camera: 0.32 m from the holder origin, looking along ≈ +x_H (sees β).
    return CameraCalibration(
        width=1440, height=1080, K=[[3150.0, 0.0, 724.9], [0.0, 3150.0, 536.2], [0.0, 0.0, 1.0]],
        dist=[-0.06, 0.03, -0.0002, 0.0005, 0.0],
        R=[[-0.062378286, 0.998052578, 0.0], [0.055943038, 0.003496440, 0.998427840],
           [0.996483480, 0.062280217, -0.056052196]],
        t=(0.0, 0.0, 0.321129257))


class CamerasConfig(StrictModel):
    """The stereo pair: driver ``type``, rate, delivery latency and the two calibrations
    (holder → camera).  The shipped values are the twin's cameras (config/default.yaml)."""

    type: str = "twin"                                        # twin | opencv | basler
    rate_hz: float = Field(100.0, gt=0.0, le=1000.0)          # 100 Hz, or 15 Hz (fluoroscopy rate)
    latency_s: float = Field(0.004, ge=0.0, le=1.0)           # capture (mid-exposure) → delivery
    left: CameraCalibration = Field(default_factory=_default_left)
    right: CameraCalibration = Field(default_factory=_default_right)
    render: TwinRenderConfig = TwinRenderConfig()
    opencv: OpenCVSourcesConfig = OpenCVSourcesConfig()
    basler: BaslerConfig = BaslerConfig()


class TrackingConfig(StrictModel):
    """Segmentation gates, triangulation checks and validity rules of the stereo tip tracker."""

    threshold_dn: float = Field(40.0, gt=0.0, lt=255.0)      # background − image ≥ this → foreground
    min_area_px: int = Field(80, ge=1)
    max_area_px: int = Field(40000, ge=1)
    min_elongation: float = Field(4.0, ge=1.0)               # ratio of principal standard deviations
    min_contrast_dn: float = Field(80.0, ge=0.0)             # mean darkening of the blob (rejects smudges)
    border_margin_px: int = Field(2, ge=0)                   # a blob this close to the border is truncated
    search_downsample: int = Field(4, ge=1, le=8)            # full-frame search on every 4th pixel (≤ magnet width)
    use_roi: bool = True                                     # search a window around the last blob first
    roi_margin_px: int = Field(48, ge=4)
    max_reprojection_px: float = Field(2.5, gt=0.0)
    length_tolerance: float = Field(0.35, gt=0.0, lt=1.0)    # |measured length / magnet length − 1|
    magnet_length_m: float = Field(0.009, gt=0.0)
    magnet_diameter_m: float = Field(0.0006, gt=0.0)
    width_tolerance: float = Field(0.5, gt=0.0)              # blob width ≤ (1 + this) × the magnet's
    max_jump_m: float = Field(0.003, ge=0.0)                 # allowed jump = max_jump + speed · dt
    max_speed_m_s: float = Field(0.2, ge=0.0)
    max_jump_deg: float = Field(15.0, ge=0.0)
    max_angular_speed_deg_s: float = Field(1500.0, ge=0.0)
    jump_reset_frames: int = Field(5, ge=1)                  # consecutive rejections → new reference
    continuity_timeout_s: float = Field(0.5, gt=0.0)         # sign continuity with a recent valid pose
    distal_prior_h: tuple[float, float, float] = (0.0, 0.0, 1.0)  # direction sign prior (rest direction)
    detect_frozen: bool = True
    min_plane_angle_deg: float = Field(5.0, gt=0.0, lt=90.0)  # the two views' planes must intersect

    @model_validator(mode="after")
    def _check(self) -> TrackingConfig:
        if self.min_area_px >= self.max_area_px:
            raise ValueError("min_area_px must be < max_area_px")
        if np.linalg.norm(self.distal_prior_h) < 1e-9:
            raise ValueError("distal_prior_h must be a non-zero vector")
        return self

