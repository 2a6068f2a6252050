"""The twin's stereo cameras (docs/architecture.md §3): two calibrated pinhole cameras, 1440×1080 8-bit,
LED backlight (dark magnet on a bright, slightly vignetted background), shot and read noise,
slight optical blur, occasional air bubbles (dark rings/discs) and refraction smudges (faint
elongated blobs), and the 9 mm × 0.6 mm tubular magnet rendered at its true pose.

The magnet's silhouette is the projection of a cylinder = projected axis segment ⊕ projected end
disc: a band of half-width ``f r / depth`` (tapered along the segment) closed by elliptical caps
whose along-axis semi-axis is ``r |d · view ray|``; anti-aliased through a signed distance
evaluated only in a window around the magnet, composited into a full-size frame drawn from a
bank of precomputed noisy backgrounds (fresh noise is drawn inside the window every frame).

``TwinStereoCamera`` is the registered ``cameras`` driver ``twin``: frame k is captured at
``k / rate_hz`` (mid-exposure) and delivered at ``capture + latency_s``; ``grab(t)`` renders the
newest delivered frame lazily from ``pose_source(t_capture)``.  Deterministic given the seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from control.devices import DeviceStatus, Status, StereoCamera, StereoFrame
from control.tracking.camera_model import PinholeCamera, StereoCalibration
from control.tracking.config import CamerasConfig, TwinRenderConfig
from control.twin.faults import FaultKnobs

PoseSource = Callable[[float], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class MagnetImage:
    """The magnet's projected geometry in one view (pixels)."""

    a_px: np.ndarray     # (2,) projected proximal end (p − L/2 n)
    b_px: np.ndarray     # (2,) projected distal end (p + L/2 n)
    r_a_px: float        # projected radius at each end
    r_b_px: float
    e_a_px: float        # along-axis semi-axis of the elliptical end caps
    e_b_px: float
    visible: bool        # both ends in front of the camera


def magnet_image(cam: PinholeCamera, p_h: np.ndarray, n_h: np.ndarray, length_m: float,
                 diameter_m: float) -> MagnetImage:
    """Projected end points, radii and cap semi-axes of the magnet (centre p, axis n, in H)."""
    n = np.asarray(n_h, float) / np.linalg.norm(n_h)
    ends = np.vstack([p_h - 0.5 * length_m * n, p_h + 0.5 * length_m * n])
    zc = cam.to_camera(ends)[:, 2]
    if np.any(zc <= 1e-3):
        z = np.zeros(2)
        return MagnetImage(z, z, 0.0, 0.0, 0.0, 0.0, False)
    uv = cam.project(ends)
    r = cam.focal_px * 0.5 * diameter_m / zc
    rays = ends - cam.centre_h
    cos_g = np.abs(rays @ n) / np.linalg.norm(rays, axis=1)
    e = np.maximum(r * cos_g, 0.05)
    return MagnetImage(uv[0], uv[1], float(r[0]), float(r[1]), float(e[0]), float(e[1]), True)


def magnet_coverage(m: MagnetImage, x0: int, y0: int, w: int, h: int) -> np.ndarray:
    """Anti-aliased coverage (h, w) float32 ∈ [0, 1] of the silhouette in the window at (x0, y0);
    pixel centres at integer coordinates (OpenCV convention)."""
    xs = np.arange(x0, x0 + w, dtype=np.float32)[None, :] - np.float32(m.a_px[0])
    ys = np.arange(y0, y0 + h, dtype=np.float32)[:, None] - np.float32(m.a_px[1])
    d = m.b_px - m.a_px
    length = float(np.hypot(d[0], d[1]))
    ax, ay = (d / length) if length > 1e-6 else (1.0, 0.0)
    ax, ay = np.float32(ax), np.float32(ay)
    u = xs * ax + ys * ay
    v = np.abs(ys * ax - xs * ay)
    t = np.clip(u / np.float32(max(length, 1e-6)), 0.0, 1.0)
    # Band between the ends: depth = min(distance to the side, distance along the axis to the cap
    # boundary at this lateral offset); beyond the ends: (approximate) signed distance to the ellipse.
    ca = np.float32(m.e_a_px) * np.sqrt(np.clip(1.0 - (v / np.float32(m.r_a_px)) ** 2, 0.0, 1.0))
    cb = np.float32(m.e_b_px) * np.sqrt(np.clip(1.0 - (v / np.float32(m.r_b_px)) ** 2, 0.0, 1.0))
    sd = np.maximum(v - (np.float32(m.r_a_px) + t * np.float32(m.r_b_px - m.r_a_px)),
                    np.maximum(-(u + ca), u - np.float32(length) - cb))
    return np.clip(np.float32(0.5) - sd, 0.0, 1.0).astype(np.float32)


def background_level(cam: PinholeCamera, cfg: TwinRenderConfig, phase: float) -> np.ndarray:
    """Noise-free backlight (H, W) float32 in DN: vignetting plus a faint static non-uniformity."""
    h, w = cam.height, cam.width
    x = (np.arange(w, dtype=np.float32) - w / 2) / (w / 2)
    y = (np.arange(h, dtype=np.float32) - h / 2) / (w / 2)
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    r2 /= r2.max()
    ripple = 2.0 * np.cos(2.1 * x[None, :] + phase) * np.cos(1.7 * y[:, None] - 0.5 * phase)
    return (cfg.background_dn * (1.0 - cfg.vignetting * r2) + ripple).astype(np.float32)


def _sigma(level: np.ndarray, cfg: TwinRenderConfig) -> np.ndarray:
    return np.sqrt(cfg.read_noise_dn ** 2 + cfg.shot_noise_gain_dn * np.maximum(level, 0.0)).astype(np.float32)


class StereoRenderer:
    """Renders stereo pairs of the magnet at a given pose (holder frame H).  Deterministic: frame k
    draws from ``default_rng([seed, k])``."""

    def __init__(self, cameras: StereoCalibration, cfg: TwinRenderConfig, seed: int = 0) -> None:
        self.cameras = cameras
        self.cfg = cfg
        self.seed = int(seed)
        self._cams = (cameras.left, cameras.right)
        self._clean = [background_level(c, cfg, phase=float(k)) for k, c in enumerate(self._cams)]
        rng = np.random.default_rng([self.seed, 1 << 30])
        self._bank: list[list[np.ndarray]] = []
        for clean in self._clean:
            sig = _sigma(clean, cfg)
            frames = []
            for _ in range(cfg.noise_bank):
                noisy = clean + sig * rng.standard_normal(clean.shape, dtype=np.float32)
                frames.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
            self._bank.append(frames)
        self._mean = [np.clip(np.rint(np.mean(b, axis=0)), 0, 255).astype(np.uint8) for b in self._bank]

    def background(self) -> tuple[np.ndarray, np.ndarray]:
        """Empty reference pair: the mean of the bank's empty frames (as averaged at start-up)."""
        return self._mean[0].copy(), self._mean[1].copy()

    def render_background(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """An empty (magnet-free) noisy pair, frame index k."""
        idx = self._bank_index(k, np.random.default_rng([self.seed, int(k)]))
        return self._bank[0][idx].copy(), self._bank[1][idx].copy()

    def _bank_index(self, k: int, rng: np.random.Generator) -> int:
        # Consecutive frames never share a bank entry: idx_k − idx_{k−1} ∈ {1, 2, 3} (mod N ≥ 4).
        return int((2 * k + rng.integers(2)) % self.cfg.noise_bank)

    def render(self, k: int, p_h: np.ndarray, n_h: np.ndarray, artefacts: bool = True,
               outlier_offset_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Frame k of the magnet centred at ``p_h`` (m) with axis ``n_h`` in H (8-bit pair).  A
        non-zero ``outlier_offset_m`` renders the magnet displaced that far in a random direction."""
        rng = np.random.default_rng([self.seed, int(k)])
        idx = self._bank_index(k, rng)
        p = np.asarray(p_h, dtype=float)
        if outlier_offset_m > 0.0:
            off = rng.standard_normal(3)
            p = p + outlier_offset_m * off / np.linalg.norm(off)
        out = []
        for c, cam in enumerate(self._cams):
            img = self._bank[c][idx].copy()
            roi = self._draw_magnet(img, cam, self._clean[c], p, np.asarray(n_h, float), rng)
            if artefacts:
                self._artefacts(img, self._clean[c], roi, rng)
            out.append(img)
        return out[0], out[1]

    def _draw_magnet(self, img: np.ndarray, cam: PinholeCamera, clean: np.ndarray, p: np.ndarray,
                     n: np.ndarray, rng: np.random.Generator) -> tuple[int, int, int, int] | None:
        cfg = self.cfg
        m = magnet_image(cam, p, n, cfg.magnet_length_m, cfg.magnet_diameter_m)
        if not m.visible:
            return None
        pad = max(m.r_a_px, m.r_b_px) + 4.0 * cfg.blur_sigma_px + 3.0
        lo = np.floor(np.minimum(m.a_px, m.b_px) - pad).astype(int)
        hi = np.ceil(np.maximum(m.a_px, m.b_px) + pad).astype(int) + 1
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], cam.width), min(hi[1], cam.height)
        if x1 - x0 <= 0 or y1 - y0 <= 0:
            return None
        # Coverage on a window padded by the blur support, blurred, then cropped to the image.
        bx0, by0 = lo[0], lo[1]
        cov = magnet_coverage(m, bx0, by0, hi[0] - lo[0], hi[1] - lo[1])
        if cfg.blur_sigma_px > 0:
            cov = cv2.GaussianBlur(cov, (0, 0), cfg.blur_sigma_px, borderType=cv2.BORDER_CONSTANT)
        cov = cov[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0]
        bg = clean[y0:y1, x0:x1]
        level = bg - cov * (bg - np.float32(cfg.magnet_dn))
        noisy = level + _sigma(level, cfg) * rng.standard_normal(level.shape, dtype=np.float32)
        img[y0:y1, x0:x1] = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return x0, y0, x1 - x0, y1 - y0

    def _artefacts(self, img: np.ndarray, clean: np.ndarray, roi: tuple[int, int, int, int] | None,
                   rng: np.random.Generator) -> None:
        cfg = self.cfg
        h, w = img.shape
        draws = rng.random(2)
        if draws[0] < cfg.bubble_prob:
            radius = float(rng.uniform(3.0, 14.0))
            contrast = float(rng.uniform(60.0, 130.0))
            size = int(np.ceil(radius + 4))
            cx, cy = self._place(rng, w, h, size, roi)
            if cx is not None:
                yy, xx = np.mgrid[-size:size + 1, -size:size + 1].astype(np.float32)
                rr = np.sqrt(xx * xx + yy * yy)
                if radius < 6.0:   # small bubble: a dark disc
                    cov = np.clip(radius + 0.5 - rr, 0.0, 1.0)
                else:              # large bubble: a dark ring with a bright-ish centre
                    cov = np.clip(1.5 - np.abs(rr - radius), 0.0, 1.0)
                self._darken(img, cx - size, cy - size, cov * contrast)
        if draws[1] < cfg.refraction_prob:
            s_a, s_b = float(rng.uniform(12.0, 45.0)), float(rng.uniform(2.0, 6.0))
            contrast = float(rng.uniform(12.0, 45.0))
            ang = float(rng.uniform(0.0, np.pi))
            size = int(np.ceil(3.0 * s_a))
            cx, cy = self._place(rng, w, h, size, roi)
            if cx is not None:
                yy, xx = np.mgrid[-size:size + 1, -size:size + 1].astype(np.float32)
                u = xx * np.cos(ang) + yy * np.sin(ang)
                v = -xx * np.sin(ang) + yy * np.cos(ang)
                prof = np.exp(-0.5 * ((u / s_a) ** 2 + (v / s_b) ** 2)).astype(np.float32)
                self._darken(img, cx - size, cy - size, prof * contrast)

    @staticmethod
    def _place(rng: np.random.Generator, w: int, h: int, size: int,
               roi: tuple[int, int, int, int] | None) -> tuple[int | None, int | None]:
        """A random centre whose artefact window stays clear of the magnet's window (an artefact
        over the magnet is an occlusion, not an artefact)."""
        for _ in range(10):
            cx, cy = int(rng.integers(size, w - size)), int(rng.integers(size, h - size))
            if roi is None:
                return cx, cy
            x, y, rw, rh = roi
            if cx + size < x - 4 or cx - size > x + rw + 4 or cy + size < y - 4 or cy - size > y + rh + 4:
                return cx, cy
        return None, None

    @staticmethod
    def _darken(img: np.ndarray, x0: int, y0: int, amount: np.ndarray) -> None:
        h, w = amount.shape
        sub = img[y0:y0 + h, x0:x0 + w]
        sub[:] = np.clip(sub.astype(np.float32) - amount, 0, 255).astype(np.uint8)


class TwinStereoCamera(StereoCamera):
    """The twin's stereo camera device.

    ``pose_source(t_s) -> (p_h_m (3,), n_h (3,))``: the TRUE magnet centre and axis direction in
    the holder frame at a (past) time ``t_s``.  Frame k: captured at ``k / rate_hz`` (mid-exposure),
    delivered at ``k / rate_hz + latency_s``.  ``grab(t_s)`` returns the newest delivered frame not
    yet returned (older undelivered-by-then frames are skipped), rendered lazily from
    ``pose_source(t_capture)``; None if there is none.  Faults (``FaultKnobs``): ``camera_dropout``
    (nothing delivered; frames captured meanwhile are lost), ``camera_freeze`` (the last image pair
    again, with a new index and time), ``pose_outlier_prob``/``pose_outlier_offset_m``.
    """

    def __init__(self, cameras_cfg: CamerasConfig, render_cfg: TwinRenderConfig | None = None,
                 pose_source: PoseSource | None = None, faults: FaultKnobs | None = None, seed: int = 0,
                 rate_hz: float | None = None, latency_s: float | None = None) -> None:
        if pose_source is None:
            raise ValueError("TwinStereoCamera needs a pose_source(t_s) -> (p_h_m, n_h)")
        self.cameras_cfg = cameras_cfg
        self.render_cfg = render_cfg if render_cfg is not None else cameras_cfg.render
        self.calibration = StereoCalibration.from_config(cameras_cfg)
        self.pose_source = pose_source
        self.faults = faults if faults is not None else FaultKnobs()
        self.seed = int(seed)
        self.rate_hz = float(rate_hz if rate_hz is not None else cameras_cfg.rate_hz)
        self.latency_s = float(latency_s if latency_s is not None else cameras_cfg.latency_s)
        if self.rate_hz <= 0 or self.latency_s < 0:
            raise ValueError("rate_hz must be > 0 and latency_s ≥ 0")
        self._renderer: StereoRenderer | None = None
        self._last_k = -1
        self._last_images: tuple[np.ndarray, np.ndarray] | None = None
        self._connected = False
        self.last_truth: tuple[int, np.ndarray, np.ndarray, bool] | None = None  # k, p, n, outlier

    @property
    def renderer(self) -> StereoRenderer:
        if self._renderer is None:
            self._renderer = StereoRenderer(self.calibration, self.render_cfg, self.seed)
        return self._renderer

    def connect(self) -> DeviceStatus:
        _ = self.renderer
        self._connected = True
        return self.status()

    def close(self) -> None:
        self._connected = False

    def status(self) -> DeviceStatus:
        if not self._connected:
            return DeviceStatus(Status.DEACTIVATE, "not connected")
        if self.faults.camera_dropout:
            return DeviceStatus(Status.ERROR, "no frames delivered (camera dropout)")
        return DeviceStatus()

    def capture_time(self, k: int) -> float:
        return k / self.rate_hz

    def grab(self, t_s: float) -> StereoFrame | None:
        k_new = int(np.floor((t_s - self.latency_s) * self.rate_hz + 1e-9))
        if k_new < 0 or k_new <= self._last_k:
            return None
        self._last_k = k_new
        if self.faults.camera_dropout:
            return None
        t_cap = self.capture_time(k_new)
        if self.faults.camera_freeze and self._last_images is not None:
            left, right = self._last_images
            return StereoFrame(left.copy(), right.copy(), t_cap, k_new)
        p, n = self.pose_source(t_cap)
        rng = np.random.default_rng([self.seed, k_new, 7])
        outlier = self.faults.pose_outlier_prob > 0 and rng.random() < self.faults.pose_outlier_prob
        left, right = self.renderer.render(k_new, p, n, outlier_offset_m=self.faults.pose_outlier_offset_m
                                           if outlier else 0.0)
        self._last_images = (left, right)
        self.last_truth = (k_new, np.asarray(p, float).copy(), np.asarray(n, float).copy(), bool(outlier))
        return StereoFrame(left, right, t_cap, k_new)

    def background(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.renderer.background()
