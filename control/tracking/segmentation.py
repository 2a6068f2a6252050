"""Magnet segmentation in one backlit view: background subtraction, threshold, connected
components with area / elongation / contrast gates, and the blob's principal axis (PCA of the
grey-level-weighted second moments) with its sub-pixel centroid and endpoints.

The magnet is dark on a bright LED background, so the foreground is ``background − image``
(saturating).  Bubbles (round) fail the elongation gate, faint refraction smudges the contrast
gate, a magnet cut by the image border is reported as truncated.  Pixels, 8-bit grey levels (DN).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from control.tracking.config import TrackingConfig


@dataclass(frozen=True)
class Blob:
    """The magnet's projection in one view (distorted pixel coordinates)."""

    centroid_px: np.ndarray     # (2,) grey-level-weighted centroid (u, v)
    axis: np.ndarray            # (2,) unit principal axis (sign arbitrary)
    half_length_px: float       # sqrt(3 var_major): half-extent of an equivalent bar
    half_width_px: float        # sqrt(3 var_minor)
    area_px: int                # thresholded pixel count
    elongation: float           # sqrt(var_major / var_minor)
    contrast_dn: float          # mean darkening over the thresholded pixels
    bbox: tuple[int, int, int, int]   # x, y, w, h in the full image

    @property
    def endpoints_px(self) -> np.ndarray:
        """(2, 2): centroid ∓ half_length · axis."""
        d = self.half_length_px * self.axis
        return np.vstack([self.centroid_px - d, self.centroid_px + d])


@dataclass(frozen=True)
class Segmentation:
    """Result of one view: the blob, or None and the reason."""

    blob: Blob | None
    reason: str = ""
    n_candidates: int = 0


def _components(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    # Grana's block-based labelling: the same components, a third of the default's fixed cost
    # on the small areas of interest (≈ 30 µs against ≈ 90 µs for 190 × 110 px).
    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
    return n, labels, stats


def _measure(diff: np.ndarray, bg: np.ndarray, labels: np.ndarray, label: int, stat: np.ndarray, x0: int,
             y0: int, cfg: TrackingConfig) -> tuple[Blob | None, str]:
    """Gate one component and measure it (all in the frame of ``diff``, offset by x0, y0)."""
    x, y, w, h, area = (int(v) for v in stat)
    if area < cfg.min_area_px:
        return None, "too small"
    if area > cfg.max_area_px:
        return None, "too large"
    pad = 2
    xa, ya = max(x - pad, 0), max(y - pad, 0)
    xb, yb = min(x + w + pad, diff.shape[1]), min(y + h + pad, diff.shape[0])
    sub_lab = labels[ya:yb, xa:xb] == label
    sub = diff[ya:yb, xa:xb]
    contrast = float(sub[sub_lab].mean())
    if contrast < cfg.min_contrast_dn:
        return None, "too faint"
    # Weights ≈ opacity: the darkening relative to the local backlight (so vignetting does not
    # pull the centroid), over the component grown by 1 px (anti-aliased edge pixels count).
    grown = cv2.dilate(sub_lab.astype(np.uint8), np.ones((3, 3), np.uint8))
    opacity = sub.astype(np.float32) / np.maximum(bg[ya:yb, xa:xb].astype(np.float32), 1.0)
    weights = np.where(grown > 0, opacity, np.float32(0.0))
    m = cv2.moments(weights)
    if m["m00"] <= 0:
        return None, "empty"
    cu, cv = m["m10"] / m["m00"], m["m01"] / m["m00"]
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
    evals, evecs = np.linalg.eigh(cov)
    lam_min, lam_max = max(float(evals[0]), 1e-9), float(evals[1])
    elong = float(np.sqrt(lam_max / lam_min))
    if elong < cfg.min_elongation:
        return None, "not elongated"
    axis = evecs[:, 1] / np.linalg.norm(evecs[:, 1])
    blob = Blob(
        centroid_px=np.array([cu + xa + x0, cv + ya + y0]),
        axis=axis,
        half_length_px=float(np.sqrt(3.0 * lam_max)),
        half_width_px=float(np.sqrt(3.0 * lam_min)),
        area_px=area,
        elongation=elong,
        contrast_dn=contrast,
        bbox=(x + x0, y + y0, w, h),
    )
    return blob, ""


def _best_in(diff: np.ndarray, bg: np.ndarray, x0: int, y0: int, cfg: TrackingConfig) -> tuple[Blob | None, str, int]:
    """Largest gated blob in a difference image (offset x0, y0 in the full frame)."""
    mask = cv2.threshold(diff, cfg.threshold_dn - 0.5, 255, cv2.THRESH_BINARY)[1]
    n, labels, stats = _components(mask)
    if n <= 1:
        return None, "no foreground", 0
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
    reasons = []
    for lab in order[:8]:
        blob, why = _measure(diff, bg, labels, int(lab), stats[lab], x0, y0, cfg)
        if blob is not None:
            return blob, "", n - 1
        reasons.append(why)
    return None, "no magnet-shaped blob (" + ", ".join(sorted(set(reasons))) + ")", n - 1


def _touches_border(blob: Blob, width: int, height: int, margin: int) -> bool:
    x, y, w, h = blob.bbox
    return x <= margin or y <= margin or x + w >= width - margin or y + h >= height - margin


def segment(image: np.ndarray, background: np.ndarray, cfg: TrackingConfig,
            roi: tuple[int, int, int, int] | None = None) -> Segmentation:
    """Find the magnet in one 8-bit view.  ``roi = (x, y, w, h)`` restricts the search to a window
    (the caller falls back to the full frame); without it the frame is searched on a
    ``search_downsample``-reduced difference image and refined at full resolution."""
    if image.shape != background.shape or image.ndim != 2:
        raise ValueError(f"image {image.shape} and background {background.shape} must be equal 2-D shapes")
    if image.dtype != np.uint8 or background.dtype != np.uint8:
        raise ValueError("images must be 8-bit (uint8)")
    hgt, wid = image.shape
    if roi is not None:
        x, y, w, h = roi
        xa, ya, xb, yb = max(x, 0), max(y, 0), min(x + w, wid), min(y + h, hgt)
        if xb - xa < 4 or yb - ya < 4:
            return Segmentation(None, "empty search window")
        bgw = background[ya:yb, xa:xb]
        blob, why, n = _best_in(cv2.subtract(bgw, image[ya:yb, xa:xb]), bgw, xa, ya, cfg)
    else:
        blob, why, n = _search_full(image, background, cfg)
    if blob is not None and _touches_border(blob, wid, hgt, cfg.border_margin_px):
        return Segmentation(None, "magnet truncated at the image border", n)
    return Segmentation(blob, why, n)


def segment_window(image: np.ndarray, background: np.ndarray, origin_px: tuple[int, int],
                   cfg: TrackingConfig) -> Segmentation:
    """Find the magnet in an area of interest ``image`` read out at ``origin_px`` = (x, y) of the
    full frame (``background`` is the full reference frame).  A blob cut by the window's edge is
    not trusted (the caller searches the full frame next); one cut by the image border is
    truncated."""
    hgt, wid = background.shape
    x0, y0 = int(origin_px[0]), int(origin_px[1])
    h, w = image.shape
    bgw = background[y0:y0 + h, x0:x0 + w]
    blob, why, n = _best_in(cv2.subtract(bgw, image), bgw, x0, y0, cfg)
    if blob is None:
        return Segmentation(None, why, n)
    if _touches_border(blob, wid, hgt, cfg.border_margin_px):
        return Segmentation(None, "magnet truncated at the image border", n)
    bx, by, bw, bh = blob.bbox
    if bx <= x0 + 1 or by <= y0 + 1 or bx + bw >= x0 + w - 1 or by + bh >= y0 + h - 1:
        return Segmentation(None, "magnet at the edge of the area of interest", n)
    return Segmentation(blob, "", n)


def _search_full(image: np.ndarray, background: np.ndarray, cfg: TrackingConfig) -> tuple[Blob | None, str, int]:
    """Coarse search on every ``s``-th pixel of each ``s``-th row (the 0.6 mm magnet is ≳ 5 px wide,
    so the lattice always hits it), then refinement at full resolution around each candidate."""
    s = cfg.search_downsample
    if s == 1:
        return _best_in(cv2.subtract(background, image), background, 0, 0, cfg)
    hgt, wid = image.shape
    small = cv2.subtract(np.ascontiguousarray(background[::s, ::s]), np.ascontiguousarray(image[::s, ::s]))
    mask = cv2.threshold(small, cfg.threshold_dn - 0.5, 255, cv2.THRESH_BINARY)[1]
    n, _, stats = _components(mask)
    if n <= 1:
        return None, "no foreground", 0
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
    best: Blob | None = None
    reasons = []
    for lab in order[:8]:
        x, y, w, h, _area = (int(v) for v in stats[lab])
        m = 3
        xa, ya = max((x - m) * s, 0), max((y - m) * s, 0)
        xb, yb = min((x + w + m) * s, wid), min((y + h + m) * s, hgt)
        bgw = background[ya:yb, xa:xb]
        blob, why, _ = _best_in(cv2.subtract(bgw, image[ya:yb, xa:xb]), bgw, xa, ya, cfg)
        if blob is None:
            reasons.append(why)
        elif best is None or blob.area_px > best.area_px:
            best = blob
    if best is None:
        return None, "no magnet-shaped blob (" + "; ".join(sorted(set(reasons))) + ")", n - 1
    return best, "", n - 1
