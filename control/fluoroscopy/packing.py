"""Exposure images on the worker → loop pipe as 16-bit integers with a scale (a quarter of float64).

The exposure worker (``control.camera_worker``) sends each view's log-attenuation ROI image back
to the loop process, which only keeps it for the console's display (``control.fluoroscopy.display``;
the reconstruction already ran in the worker).  As float64 that is 8 B/px (2 × 160² px ≈ 400 KB
per exposure, 16 MB for a whole-detector search) unpickled in the loop thread; packed it is 2 B/px.

Quantisation: ``L ≈ lo + q · scale`` with ``q`` uint16 and ``scale = (max − min) / 65535``, so the
error is at most ``scale / 2`` (≈ 8e-5 for the ~10 units of log attenuation an exposure spans:
≈ 0.02 grey levels of the display's ``200 · exp(−L)``; a displayed pixel moves by at most one level).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Q_MAX = 65535


@dataclass(frozen=True)
class PackedImage:
    """A float image as ``lo + q · scale`` (``q`` uint16, same shape)."""

    q: np.ndarray
    lo: float
    scale: float

    @property
    def shape(self) -> tuple[int, ...]:
        return self.q.shape

    def unpack(self) -> np.ndarray:
        """The image (float64), within ``scale / 2`` of the packed one."""
        return self.lo + self.q.astype(np.float64) * self.scale


def pack_image(img: np.ndarray) -> PackedImage:
    """``img`` (finite values) as 16-bit integers with an offset and a scale."""
    a = np.asarray(img, dtype=np.float64)
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError("pack_image needs a non-empty image of finite values")
    lo, hi = float(a.min()), float(a.max())
    scale = (hi - lo) / Q_MAX if hi > lo else 1.0
    q = np.rint((a - lo) / scale).clip(0, Q_MAX).astype(np.uint16)
    return PackedImage(q, lo, scale)


def as_image(img: np.ndarray | PackedImage) -> np.ndarray:
    """An exposure image as an array (unpacked when it came packed from the worker)."""
    return img.unpack() if isinstance(img, PackedImage) else np.asarray(img, dtype=np.float64)


__all__ = ["Q_MAX", "PackedImage", "as_image", "pack_image"]
