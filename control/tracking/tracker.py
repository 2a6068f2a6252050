"""The stereo tip tracker (paper Sec. "Tracking, Motorized Advancer, and Anatomical Model"):
background subtraction → magnet blob and principal axis per view → triangulated magnet centre
and axis direction in the holder frame H, with validity checks.

Every measurement carries its capture time and frame index; an invalid one says why (not found
in a view, truncated, degenerate geometry, reprojection error, length mismatch, a blob wider than
the magnet (merged with an artefact), jump, frozen or stale image).  The axis sign points to the
distal end: continuous with the last valid pose when that is recent, otherwise along
``distal_prior_h`` (the rest direction e_Hz).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from control.devices import StereoFrame
from control.frames import rotation_angle_deg
from control.tracking.camera_model import StereoCalibration
from control.tracking.config import TrackingConfig
from control.tracking.segmentation import Blob, Segmentation, segment, segment_window
from control.tracking.triangulation import triangulate_axis

_NAN3 = np.full(3, np.nan)
_NAN3.setflags(write=False)


@dataclass(frozen=True)
class TipMeasurement:
    """One stereo measurement in the holder frame H (NaN position/direction when none exists)."""

    p_h_m: np.ndarray            # (3,) magnet centre, m
    n_h: np.ndarray              # (3,) unit axis direction towards the distal end
    valid: bool
    reason: str                  # "" when valid
    reprojection_px: float       # NaN when not triangulated
    t_capture_s: float           # mid-exposure time of the image pair (backend clock)
    index: int                   # frame index
    length_m: float = float("nan")
    processing_s: float = 0.0    # wall-clock tracking time

    def age_s(self, now_s: float) -> float:
        """How old the measurement is at ``now_s`` (same clock as ``t_capture_s``)."""
        return float(now_s - self.t_capture_s)

    def to_dict(self) -> dict:
        return {
            "p_m": [float(x) for x in self.p_h_m], "n": [float(x) for x in self.n_h],
            "valid": self.valid, "reason": self.reason, "reprojection_px": float(self.reprojection_px),
            "t_capture_s": self.t_capture_s, "index": self.index, "length_m": self.length_m,
        }


class StereoTracker:
    """Stateful tracker: background reference, last blobs (search windows), last valid pose."""

    def __init__(self, cameras: StereoCalibration, cfg: TrackingConfig) -> None:
        self.cameras = cameras
        self.cfg = cfg
        self._bg: tuple[np.ndarray, np.ndarray] | None = None
        self._last_blobs: list[Blob | None] = [None, None]
        self._shift_px: list[np.ndarray] = [np.zeros(2), np.zeros(2)]   # blob motion per frame
        self._prev_sample: tuple | None = None
        self._last_t: float = -np.inf
        self._last_index: int | None = None
        self._ref: tuple[np.ndarray, np.ndarray, float] | None = None   # jump/sign reference (p, n, t)
        self._rejects = 0
        prior = np.asarray(cfg.distal_prior_h, dtype=float)
        self._prior = prior / np.linalg.norm(prior)

    # --- background -------------------------------------------------------------------------
    def set_background(self, left: np.ndarray, right: np.ndarray) -> None:
        """Reference (empty) frames, 8-bit grey, the calibrated image sizes."""
        for name, img, cam in (("left", left, self.cameras.left), ("right", right, self.cameras.right)):
            if img is None or img.ndim != 2 or img.dtype != np.uint8:
                raise ValueError(f"{name} background must be a 2-D uint8 image")
            if img.shape != (cam.height, cam.width):
                raise ValueError(f"{name} background is {img.shape[1]}x{img.shape[0]}, "
                                 f"calibration says {cam.width}x{cam.height}")
        self._bg = (np.ascontiguousarray(left).copy(), np.ascontiguousarray(right).copy())

    def refresh_background(self, frame: StereoFrame, exclude_magnet: bool = True, pad_px: int = 24) -> None:
        """Take a new reference from ``frame``; with ``exclude_magnet`` the old reference is kept in
        a window around the last blob (the magnet must not become background)."""
        for img, cam in ((frame.left, self.cameras.left), (frame.right, self.cameras.right)):
            if img.shape != (cam.height, cam.width):
                raise ValueError("a new background reference needs full frames, not areas of interest")
        if self._bg is None or not exclude_magnet:
            self.set_background(frame.left, frame.right)
            return
        new = []
        for k, img in enumerate((frame.left, frame.right)):
            bg = np.ascontiguousarray(img).copy()
            blob = self._last_blobs[k]
            if blob is not None:
                x, y, w, h = blob.bbox
                ya, xa = max(y - pad_px, 0), max(x - pad_px, 0)
                bg[ya:y + h + pad_px, xa:x + w + pad_px] = self._bg[k][ya:y + h + pad_px, xa:x + w + pad_px]
            new.append(bg)
        self.set_background(new[0], new[1])

    @property
    def has_background(self) -> bool:
        return self._bg is not None

    def reset(self) -> None:
        """Forget the temporal state (search windows, last pose, frozen-image sample)."""
        self._last_blobs = [None, None]
        self._shift_px = [np.zeros(2), np.zeros(2)]
        self._prev_sample = None
        self._last_t = -np.inf
        self._last_index = None
        self._ref = None
        self._rejects = 0

    # --- tracking ---------------------------------------------------------------------------
    def _invalid(self, frame: StereoFrame, reason: str, t0: float, p: np.ndarray = _NAN3,
                 n: np.ndarray = _NAN3, reproj: float = float("nan"), length: float = float("nan")) -> TipMeasurement:
        return TipMeasurement(p, n, False, reason, reproj, float(frame.t_capture_s), int(frame.index), length,
                              time.perf_counter() - t0)

    def next_windows(self) -> tuple[tuple[int, int, int, int] | None, tuple[int, int, int, int] | None] | None:
        """The areas of interest (x, y, w, h per view) the cameras should read out next: the last
        blob's box moved by its last per-frame motion, grown by ``roi_margin_px``; None for a view
        where the magnet is lost (full frame: re-acquisition), None overall without ``use_roi``."""
        if not self.cfg.use_roi:
            return None
        m = self.cfg.roi_margin_px
        out: list[tuple[int, int, int, int] | None] = []
        for k in range(2):
            b = self._last_blobs[k]
            if b is None:
                out.append(None)
                continue
            x, y, w, h = b.bbox
            dx, dy = (round(float(v)) for v in self._shift_px[k])
            out.append((x - m + min(dx, 0), y - m + min(dy, 0), w + 2 * m + abs(dx), h + 2 * m + abs(dy)))
        return None if out[0] is None and out[1] is None else (out[0], out[1])

    def _segment_view(self, k: int, image: np.ndarray, origin: tuple[int, int]) -> Segmentation:
        assert self._bg is not None
        cam = (self.cameras.left, self.cameras.right)[k]
        if image.shape != (cam.height, cam.width):      # an area of interest: all there is
            return segment_window(image, self._bg[k], origin, self.cfg)
        last = self._last_blobs[k]
        if self.cfg.use_roi and last is not None:
            x, y, w, h = last.bbox
            m = self.cfg.roi_margin_px
            roi = (x - m, y - m, w + 2 * m, h + 2 * m)
            seg = segment(image, self._bg[k], self.cfg, roi)
            if seg.blob is not None:
                bx, by, bw, bh = seg.blob.bbox
                inner = (bx > max(roi[0], 0) + 1 and by > max(roi[1], 0) + 1
                         and bx + bw < min(roi[0] + roi[2], cam.width) - 1
                         and by + bh < min(roi[1] + roi[3], cam.height) - 1)
                if inner:
                    return seg
        return segment(image, self._bg[k], self.cfg, None)

    def _frozen(self, frame: StereoFrame) -> bool:
        sample = (frame.left[::8, ::4].copy(), frame.right[::8, ::4].copy(), frame.origin_left_px,
                  frame.origin_right_px)
        prev = self._prev_sample
        self._prev_sample = sample
        if prev is None or not self.cfg.detect_frozen:
            return False
        same = [prev[2 + k] == sample[2 + k] and prev[k].shape == sample[k].shape
                and bool(np.array_equal(prev[k], sample[k])) for k in range(2)]
        return same[0] or same[1]

    def _merged_view(self, p_h: np.ndarray, blob_l: Blob, blob_r: Blob) -> str:
        """Why a view's blob is wider than the magnet can look ("" if neither is): its diameter
        seen at the triangulated depth, × (1 + ``width_tolerance``).  A wider blob is the magnet
        merged with an artefact touching it (a bubble, a smudge): its principal axis is tilted
        (a bubble on the magnet's side turned a 4.8° tip into 1.9°, with a 1.6 px reprojection
        error and its length within tolerance), so the pose is not trusted."""
        for name, cam, blob in (("left", self.cameras.left, blob_l), ("right", self.cameras.right, blob_r)):
            depth_m = float(cam.to_camera(p_h)[0, 2])
            magnet_px = self.cfg.magnet_diameter_m * cam.focal_px / max(depth_m, 1e-6)
            width_px = 2.0 * blob.half_width_px
            if width_px > (1.0 + self.cfg.width_tolerance) * magnet_px:
                return (f"{name} blob {width_px:.1f} px wide, the magnet {magnet_px:.1f} px there "
                        "(merged with an artefact)")
        return ""

    def track(self, frame: StereoFrame) -> TipMeasurement:
        """Measure the tip in one stereo frame (H frame)."""
        t0 = time.perf_counter()
        if self._bg is None:
            return self._invalid(frame, "no background reference", t0)
        for name, img, cam, (ox, oy) in (("left", frame.left, self.cameras.left, frame.origin_left_px),
                                         ("right", frame.right, self.cameras.right, frame.origin_right_px)):
            if (img.dtype != np.uint8 or img.ndim != 2 or ox < 0 or oy < 0 or img.shape[0] < 8 or img.shape[1] < 8
                    or oy + img.shape[0] > cam.height or ox + img.shape[1] > cam.width):
                raise ValueError(f"{name} image must be uint8 {cam.height}x{cam.width} or a window of it "
                                 f"(at least 8x8), got {img.dtype} {img.shape} at {(ox, oy)}")
        t_cap = float(frame.t_capture_s)
        if t_cap <= self._last_t or (self._last_index is not None and frame.index <= self._last_index):
            return self._invalid(frame, "stale frame (not newer than the previous one)", t0)
        self._last_t, self._last_index = t_cap, int(frame.index)
        if self._frozen(frame):
            return self._invalid(frame, "frozen image (identical to the previous frame)", t0)

        segs = [self._segment_view(0, frame.left, frame.origin_left_px),
                self._segment_view(1, frame.right, frame.origin_right_px)]
        missing = [name for name, s in zip(("left", "right"), segs, strict=True) if s.blob is None]
        for k in range(2):
            new, old = segs[k].blob, self._last_blobs[k]
            self._shift_px[k] = new.centroid_px - old.centroid_px if new is not None and old is not None \
                else np.zeros(2)
            self._last_blobs[k] = new
        if missing:
            why = "; ".join(f"{name}: {segs[k].reason}" for k, name in enumerate(("left", "right"))
                            if segs[k].blob is None)
            return self._invalid(frame, f"magnet not found in {' and '.join(missing)} view ({why})", t0)
        blob_l, blob_r = segs[0].blob, segs[1].blob
        assert blob_l is not None and blob_r is not None
        est = triangulate_axis(self.cameras.left, self.cameras.right, blob_l, blob_r, self.cfg.magnet_length_m)
        if est is None or est.plane_angle_deg < self.cfg.min_plane_angle_deg:
            return self._invalid(frame, "degenerate stereo geometry (axis in an epipolar plane)", t0)

        # Direction sign: continuous with a recent valid pose, else the distal prior.
        ref = self._ref
        recent = ref is not None and t_cap - ref[2] <= self.cfg.continuity_timeout_s
        n = est.n_h if est.n_h @ (ref[1] if recent and ref is not None else self._prior) >= 0 else -est.n_h
        p = est.p_h_m
        if est.reprojection_px > self.cfg.max_reprojection_px:
            return self._invalid(frame, f"reprojection error {est.reprojection_px:.2f} px too large", t0,
                                 p, n, est.reprojection_px, est.length_m)
        rel = est.length_m / self.cfg.magnet_length_m - 1.0
        if abs(rel) > self.cfg.length_tolerance:
            return self._invalid(frame, f"magnet length {est.length_m * 1e3:.1f} mm inconsistent", t0,
                                 p, n, est.reprojection_px, est.length_m)
        wide = self._merged_view(p, blob_l, blob_r)
        if wide:
            return self._invalid(frame, wide, t0, p, n, est.reprojection_px, est.length_m)
        if ref is not None:
            dt = t_cap - ref[2]
            jump_m = float(np.linalg.norm(p - ref[0]))
            jump_deg = rotation_angle_deg(n, ref[1])
            lim_m = self.cfg.max_jump_m + self.cfg.max_speed_m_s * dt
            lim_deg = self.cfg.max_jump_deg + self.cfg.max_angular_speed_deg_s * dt
            if jump_m > lim_m or jump_deg > lim_deg:
                self._rejects += 1
                if self._rejects < self.cfg.jump_reset_frames:
                    self._last_blobs = [None, None]   # search the full frame next time
                    return self._invalid(frame, f"jump too large ({jump_m * 1e3:.1f} mm, {jump_deg:.1f} deg "
                                         f"in {dt * 1e3:.0f} ms)", t0, p, n, est.reprojection_px, est.length_m)
        self._rejects = 0
        self._ref = (p, n, t_cap)
        return TipMeasurement(p, n, True, "", est.reprojection_px, t_cap, int(frame.index), est.length_m,
                              time.perf_counter() - t0)
