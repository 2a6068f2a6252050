"""The twin's stereo cameras (docs/architecture.md §3): two calibrated pinhole cameras, 1440×1080 8-bit,
LED backlight (dark magnet on a bright, slightly vignetted background), shot and read noise,
slight optical blur, occasional air bubbles (dark rings/discs) and refraction smudges (faint
elongated blobs), and the 9 mm × 0.6 mm tubular magnet rendered at its true pose.

The magnet's silhouette is the projection of a cylinder = projected axis segment ⊕ projected end
disc: a band of half-width ``f r / depth`` (tapered along the segment) closed by elliptical caps
whose along-axis semi-axis is ``r |d · view ray|``; anti-aliased through a signed distance
evaluated only in a window around the magnet, composited into a full-size frame drawn from a
bank of precomputed noisy backgrounds (fresh noise inside the magnet's window every frame: a
slice at a random offset of a pool of i.i.d. standard normals drawn once, ``NOISE_POOL``; drawing
~14 k normals per view per frame cost ~40 % of a window render).

``TwinStereoCamera`` is the registered ``cameras`` driver ``twin``: frame k is captured at
``k / rate_hz + phase_s`` (mid-exposure; the twin triggers its cameras ``latency_s`` ahead of
the loop's tick, ``control.twin.delays.trigger_phase_s``) and delivered at ``capture +
latency_s``; ``grab(t)`` renders the
newest delivered frame lazily from ``pose_source(t_capture)``, in the area of interest the
tracker asked for (``set_windows``; a window render is exactly the crop of the full render).
Deterministic given the seed.

What the tracker does not model (each a knob of ``cameras.render``): the images are formed by
cameras ``calibration_error_px`` (0.3 px RMS) away from the tracker's calibration; in water the
magnet is seen through a planar interface (``refraction``, index 1.333, 20 mm of water); a share
``artefact_on_magnet_prob`` (10 %) of bubbles and refraction smudges lands over the magnet's
window, where it can touch or merge with the silhouette (paper, Fig. fa_vs_torque: "occasional
artifacts ... attributed primarily to air bubbles and optical refraction").  The optics are in
``control.twin.optics``.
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
from control.twin.optics import apparent_segment, perturbed_calibration

PoseSource = Callable[[float], tuple[np.ndarray, np.ndarray]]
NOISE_POOL = 1 << 21   # standard normals (8 MB float32) the magnet windows' fresh noise is sliced from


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


Window = tuple[int, int, int, int]   # x, y, w, h in full-image pixels


def clip_window(win: Window | None, width: int, height: int) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` of a window clipped to the image; the whole image for None or for a
    window that lies entirely outside it."""
    if win is None:
        return 0, 0, width, height
    x, y, w, h = (int(v) for v in win)
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, width), min(y + h, height)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return 0, 0, width, height
    return x0, y0, x1, y1


def _mean_u8(frames: list[np.ndarray]) -> np.ndarray:
    """The rounded mean of 8-bit frames (summed in uint16: no float copy of the whole stack)."""
    acc = np.zeros(frames[0].shape, np.uint16)
    for f in frames:
        acc += f
    n = len(frames)
    return ((acc + n // 2) // n).astype(np.uint8)


def _on_canvas(img: np.ndarray, x0: int, y0: int, size: int) -> bool:
    """Whether a ``size``-square patch at canvas position (x0, y0) overlaps the canvas."""
    return x0 < img.shape[1] and y0 < img.shape[0] and x0 + size > 0 and y0 + size > 0


class StereoRenderer:
    """Renders stereo pairs of the magnet at a given pose (holder frame H).  Deterministic: frame k
    draws from ``default_rng([seed, k])``, and a window render (``windows``) is pixel-for-pixel
    the crop of the full render (every random draw is made over the full frame's geometry).

    ``cameras`` is the calibration the IMAGES are formed with; with ``cfg.calibration_error_px``
    > 0 it is the tracker's calibration perturbed once (``control.twin.optics``), and with
    ``cfg.refraction.enabled`` the magnet is seen through the planar water interface."""

    def __init__(self, cameras: StereoCalibration, cfg: TwinRenderConfig, seed: int = 0) -> None:
        self.nominal = cameras
        self.cfg = cfg
        self.seed = int(seed)
        self.cameras = perturbed_calibration(cameras, cfg.calibration_error_px, self.seed)
        self._cams = (self.cameras.left, self.cameras.right)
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
        self._mean = [_mean_u8(b) for b in self._bank]
        self._pool = np.random.default_rng([self.seed, 1 << 29]).standard_normal(NOISE_POOL, dtype=np.float32)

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

    def magnet_images(self, p_h: np.ndarray, n_h: np.ndarray) -> tuple[MagnetImage, MagnetImage]:
        """The magnet's silhouette geometry in each view as the twin's optics form it."""
        cfg = self.cfg
        out = []
        for cam in self._cams:
            p, n, length = p_h, n_h, cfg.magnet_length_m
            if cfg.refraction.enabled:   # None (unresolved, see resolve_render) counts as air
                p, n, length = apparent_segment(cam, p_h, n_h, cfg.magnet_length_m, cfg.refraction)
            out.append(magnet_image(cam, p, n, length, cfg.magnet_diameter_m))
        return out[0], out[1]

    def render(self, k: int, p_h: np.ndarray, n_h: np.ndarray, artefacts: bool = True,
               outlier_offset_m: float = 0.0,
               windows: tuple[Window | None, Window | None] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Frame k of the magnet centred at ``p_h`` (m) with axis ``n_h`` in H (8-bit pair).  A
        non-zero ``outlier_offset_m`` renders the magnet displaced that far in a random direction.
        ``windows`` (per view, None = full frame): render only that area of interest; the images
        returned are the windows clipped to the frame (origin ``clip_window(...)[:2]``)."""
        rng = np.random.default_rng([self.seed, int(k)])
        idx = self._bank_index(k, rng)
        p = np.asarray(p_h, dtype=float)
        if outlier_offset_m > 0.0:
            off = rng.standard_normal(3)
            p = p + outlier_offset_m * off / np.linalg.norm(off)
        mags = self.magnet_images(p, np.asarray(n_h, float))
        out = []
        for c, cam in enumerate(self._cams):
            x0, y0, x1, y1 = clip_window(None if windows is None else windows[c], cam.width, cam.height)
            img = self._bank[c][idx][y0:y1, x0:x1].copy()
            roi = self._draw_magnet(img, x0, y0, cam, self._clean[c], mags[c], rng)
            if artefacts:
                self._artefacts(img, x0, y0, cam, roi, rng)
            out.append(img)
        return out[0], out[1]

    def _draw_magnet(self, img: np.ndarray, ox: int, oy: int, cam: PinholeCamera, clean: np.ndarray,
                     m: MagnetImage, rng: np.random.Generator) -> tuple[int, int, int, int] | None:
        """Composite the magnet into ``img`` (a canvas whose top-left pixel is (ox, oy) of the
        frame); returns the magnet's window in the frame.  Noise is drawn over the whole window."""
        cfg = self.cfg
        if not m.visible:
            return None
        pad = max(m.r_a_px, m.r_b_px) + 4.0 * cfg.blur_sigma_px + 3.0
        lo = np.floor(np.minimum(m.a_px, m.b_px) - pad).astype(int)
        hi = np.ceil(np.maximum(m.a_px, m.b_px) + pad).astype(int) + 1
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], cam.width), min(hi[1], cam.height)
        if x1 - x0 <= 0 or y1 - y0 <= 0:
            return None
        noise = self._fresh_noise(rng, y1 - y0, x1 - x0)
        # The part of the magnet's window on the canvas.
        cx0, cy0 = max(x0, ox), max(y0, oy)
        cx1, cy1 = min(x1, ox + img.shape[1]), min(y1, oy + img.shape[0])
        if cx1 > cx0 and cy1 > cy0:
            # Coverage on a window padded by the blur support, blurred, then cropped.
            cov = magnet_coverage(m, lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1])
            if cfg.blur_sigma_px > 0:
                cov = cv2.GaussianBlur(cov, (0, 0), cfg.blur_sigma_px, borderType=cv2.BORDER_CONSTANT)
            cov = cov[cy0 - lo[1]:cy1 - lo[1], cx0 - lo[0]:cx1 - lo[0]]
            bg = clean[cy0:cy1, cx0:cx1]
            level = bg - cov * (bg - np.float32(cfg.magnet_dn))
            noisy = level + _sigma(level, cfg) * noise[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
            img[cy0 - oy:cy1 - oy, cx0 - ox:cx1 - ox] = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return x0, y0, x1 - x0, y1 - y0

    def _fresh_noise(self, rng: np.random.Generator, h: int, w: int) -> np.ndarray:
        """(h, w) i.i.d. standard normals (float32) for one frame's window: a slice of the pool at
        a random offset (a fresh draw for a window larger than a quarter of the pool).  Two frames
        share a pixel's noise only at the same offset (chance h w / NOISE_POOL per pair of frames,
        the rest of a partial overlap is shifted)."""
        m = h * w
        if 4 * m > NOISE_POOL:
            return rng.standard_normal((h, w), dtype=np.float32)
        off = int(rng.integers(0, NOISE_POOL - m + 1))
        return self._pool[off:off + m].reshape(h, w)

    def _artefacts(self, img: np.ndarray, ox: int, oy: int, cam: PinholeCamera,
                   roi: tuple[int, int, int, int] | None, rng: np.random.Generator) -> None:
        cfg = self.cfg
        w, h = cam.width, cam.height
        draws = rng.random(2)
        if draws[0] < cfg.bubble_prob:
            radius = float(rng.uniform(3.0, 14.0))
            contrast = float(rng.uniform(60.0, 130.0))
            size = int(np.ceil(radius + 4))
            cx, cy = self._place(rng, w, h, size, roi)
            if _on_canvas(img, cx - size - ox, cy - size - oy, 2 * size + 1):
                yy, xx = np.mgrid[-size:size + 1, -size:size + 1].astype(np.float32)
                rr = np.sqrt(xx * xx + yy * yy)
                if radius < 6.0:   # small bubble: a dark disc
                    cov = np.clip(radius + 0.5 - rr, 0.0, 1.0)
                else:              # large bubble: a dark ring with a bright-ish centre
                    cov = np.clip(1.5 - np.abs(rr - radius), 0.0, 1.0)
                self._darken(img, cx - size - ox, cy - size - oy, cov * contrast)
        if draws[1] < cfg.refraction_prob:
            s_a, s_b = float(rng.uniform(12.0, 45.0)), float(rng.uniform(2.0, 6.0))
            contrast = float(rng.uniform(12.0, 45.0))
            ang = float(rng.uniform(0.0, np.pi))
            size = int(np.ceil(3.0 * s_a))
            cx, cy = self._place(rng, w, h, size, roi)
            if _on_canvas(img, cx - size - ox, cy - size - oy, 2 * size + 1):
                yy, xx = np.mgrid[-size:size + 1, -size:size + 1].astype(np.float32)
                u = xx * np.cos(ang) + yy * np.sin(ang)
                v = -xx * np.sin(ang) + yy * np.cos(ang)
                prof = np.exp(-0.5 * ((u / s_a) ** 2 + (v / s_b) ** 2)).astype(np.float32)
                self._darken(img, cx - size - ox, cy - size - oy, prof * contrast)

    def _place(self, rng: np.random.Generator, w: int, h: int, size: int,
               roi: tuple[int, int, int, int] | None) -> tuple[int, int]:
        """A random centre for an artefact of half-size ``size``.  With probability
        ``artefact_on_magnet_prob`` (and the magnet in view) it is placed so that it overlaps the
        magnet's window (it can touch or merge with the silhouette, as bubbles and refraction
        through the phantom do in the lab); otherwise uniformly over the frame."""
        u = rng.random(3)
        if roi is not None and u[0] < self.cfg.artefact_on_magnet_prob:
            x, y, rw, rh = roi
            cx = int(x + u[1] * rw)
            cy = int(y + u[2] * rh)
            return min(max(cx, size), w - size - 1), min(max(cy, size), h - size - 1)
        return int(rng.integers(size, w - size)), int(rng.integers(size, h - size))

    @staticmethod
    def _darken(img: np.ndarray, x0: int, y0: int, amount: np.ndarray) -> None:
        """Subtract ``amount`` at canvas position (x0, y0); clipped to the canvas."""
        h, w = amount.shape
        xa, ya = max(x0, 0), max(y0, 0)
        xb, yb = min(x0 + w, img.shape[1]), min(y0 + h, img.shape[0])
        if xb <= xa or yb <= ya:
            return
        sub = img[ya:yb, xa:xb]
        sub[:] = np.clip(sub.astype(np.float32) - amount[ya - y0:yb - y0, xa - x0:xb - x0], 0, 255).astype(np.uint8)


def resolve_render(cfg: TwinRenderConfig, in_water: bool) -> TwinRenderConfig:
    """``cfg`` with ``refraction.enabled: null`` resolved (on when the wire is in water)."""
    if cfg.refraction.enabled is not None:
        return cfg
    return cfg.model_copy(update={"refraction": cfg.refraction.model_copy(update={"enabled": bool(in_water)})})


class TwinStereoCamera(StereoCamera):
    """The twin's stereo camera device.

    ``pose_source(t_s) -> (p_h_m (3,), n_h (3,))``: the TRUE magnet centre and axis direction in
    the holder frame at a (past) time ``t_s``.  Frame k: captured at ``k / rate_hz + phase_s``
    (mid-exposure), delivered ``latency_s`` later.  ``grab(t_s)`` returns the newest delivered frame not
    yet returned (older undelivered-by-then frames are skipped), rendered from
    ``pose_source(t_capture)`` — in the window set by ``set_windows`` (the area of interest a
    real camera reads out), else the full frame; None if there is none.  Faults
    (``FaultKnobs``): ``camera_dropout`` (nothing delivered; frames captured meanwhile are lost),
    ``camera_freeze`` (the last image pair again, with a new index and time),
    ``pose_outlier_prob``/``pose_outlier_offset_m``.
    """

    def __init__(self, cameras_cfg: CamerasConfig, render_cfg: TwinRenderConfig | None = None,
                 pose_source: PoseSource | None = None, faults: FaultKnobs | None = None, seed: int = 0,
                 rate_hz: float | None = None, latency_s: float | None = None, phase_s: float = 0.0) -> None:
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
        self.phase_s = float(phase_s)
        if self.rate_hz <= 0 or self.latency_s < 0 or abs(self.phase_s) * self.rate_hz >= 1.0:
            raise ValueError("rate_hz must be > 0, latency_s ≥ 0 and |phase_s| < 1 / rate_hz")
        self._renderer: StereoRenderer | None = None
        self._last_k = -1
        self._last_frame: StereoFrame | None = None
        self._windows: tuple[Window | None, Window | None] | None = None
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

    def set_windows(self, windows: tuple[Window | None, Window | None] | None) -> None:
        self._windows = None if windows is None or (windows[0] is None and windows[1] is None) else windows

    def capture_time(self, k: int) -> float:
        return k / self.rate_hz + self.phase_s

    def newest_capture(self, t_s: float) -> int:
        """Index of the newest capture delivered by ``t_s`` (−1 before the first)."""
        return int(np.floor((t_s - self.latency_s - self.phase_s) * self.rate_hz + 1e-9))

    def capture(self, k: int, p_h: np.ndarray, n_h: np.ndarray) -> StereoFrame | None:
        """Expose frame k with the magnet at (p_h, n_h) (the true pose at its capture time) and read
        it out (honouring the faults and the area of interest).  None while the camera drops out."""
        if self.faults.camera_dropout:
            return None
        t_cap = self.capture_time(k)
        last = self._last_frame
        if self.faults.camera_freeze and last is not None:
            return StereoFrame(last.left.copy(), last.right.copy(), t_cap, k, last.origin_left_px,
                               last.origin_right_px)
        rng = np.random.default_rng([self.seed, k, 7])
        outlier = self.faults.pose_outlier_prob > 0 and rng.random() < self.faults.pose_outlier_prob
        r = self.renderer
        win = self._windows
        left, right = r.render(k, p_h, n_h, outlier_offset_m=self.faults.pose_outlier_offset_m if outlier else 0.0,
                               windows=win)
        origins = [clip_window(None if win is None else win[c], cam.width, cam.height)[:2]
                   for c, cam in enumerate((r.cameras.left, r.cameras.right))]
        frame = StereoFrame(left, right, t_cap, k, origins[0], origins[1])
        self._last_frame = frame
        self.last_truth = (k, np.asarray(p_h, float).copy(), np.asarray(n_h, float).copy(), bool(outlier))
        return frame

    def grab(self, t_s: float) -> StereoFrame | None:
        k_new = self.newest_capture(t_s)
        if k_new < 0 or k_new <= self._last_k:
            return None
        self._last_k = k_new
        if self.faults.camera_dropout:
            return None
        p, n = self.pose_source(max(self.capture_time(k_new), 0.0))   # before t = 0: the initial pose
        return self.capture(k_new, p, n)

    def background(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.renderer.background()
