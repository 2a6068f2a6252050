"""What a display shows of the newest fluoroscopy exposure (the console's fluoroscopy panel).

Each view's rendered region (``Roi``) as an 8-bit radiograph, and the detected magnet drawn into
it: the reconstructed pose (W) taken back into the C-arm frame through the *registration* and
projected with the view's nominal camera, so the overlay shows what the pose source believes,
in the pixels it was found in.  The grey level is the transmitted fraction ``exp(−μL)`` of the
log-attenuation image: an open pixel is ``OPEN_GREY`` (Poisson noise above it up to 255), the
radiopaque magnet dark, as on a fluoroscopy monitor.  Pixels (u right, v down) relative to the
ROI's top-left corner.

``display_frame`` runs in the loop process's command thread, never in the loop thread, and does
no encoding: it copies two ROI-sized byte images; the server encodes them (PNG).  In the live
loop the exposure (images, ROIs, fit) comes back from the exposure worker with its pose
(``WorkerFluoroscopyPoseSource``); the display shows the newest one the loop has taken.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control.fluoroscopy.packing import as_image
from control.fluoroscopy.source import (
    FLUOROSCOPY_SOURCES,
    Exposure,
    FluoroscopyPoseSource,
    WorkerFluoroscopyPoseSource,
)

OPEN_GREY = 200.0
"""Grey level (0–255) of an unobstructed pixel's expected count."""


def radiograph_u8(log_attenuation: np.ndarray) -> np.ndarray:
    """8-bit grey image of a log-attenuation image ``−ln(N / N_open)``: ``OPEN_GREY · N / N_open``, clipped."""
    return np.clip(np.rint(OPEN_GREY * np.exp(-np.asarray(log_attenuation, dtype=float))), 0, 255).astype(np.uint8)


def overlay_px(source: FluoroscopyPoseSource | WorkerFluoroscopyPoseSource,
               exposure: Exposure) -> list[dict[str, Any] | None]:
    """Per view, the detected magnet's back and tip (front) ends in ROI pixels, or None when the
    reconstruction failed."""
    fit = exposure.fit
    if not fit.valid:
        return [None, None]
    to_c = source.registration.world_from_carm.inverse()
    half = 0.5 * source.magnet_length_m * np.asarray(fit.n_w, dtype=float)
    ends_c = to_c.apply(np.array([fit.p_w_m - half, fit.p_w_m + half]))
    out: list[dict[str, Any] | None] = []
    for cam, roi in zip(source.cams, exposure.rois, strict=True):
        uv = cam.project(ends_c) - np.array([roi.u0, roi.v0], dtype=float)
        out.append({"back_px": [float(uv[0, 0]), float(uv[0, 1])], "tip_px": [float(uv[1, 0]), float(uv[1, 1])]})
    return out


def display_frame(source: Any, after: int = 0) -> dict[str, Any]:
    """The reply to the loop operation ``fluoro_frame``: the newest exposure when it is newer than
    ``after`` (``views`` null when it is not, so an unchanged frame costs no copy)."""
    if not isinstance(source, FLUOROSCOPY_SOURCES):
        return {"ok": False, "error": "the loop's pose source is not fluoroscopy"}
    ex = source.last_exposure
    base = {"ok": True, "error": None, "frame_rate_hz": source.rate_hz, "detector_px": source.cams[0].width}
    if ex is None or ex.index <= after:
        return {**base, "index": ex.index if ex is not None else 0, "views": None}
    views = []
    for view, img, roi, ov in zip(source.cfg.views, ex.images, ex.rois, overlay_px(source, ex), strict=True):
        u8 = radiograph_u8(as_image(img))      # packed to 16 bits when the worker sent it
        views.append({"name": view.name, "roi": {"u0": roi.u0, "v0": roi.v0, "size": roi.size},
                      "shape": list(u8.shape), "pixels": u8.tobytes(), "overlay": ov})
    return {**base, "index": ex.index, "t_capture_s": ex.t_capture_s, "valid": bool(ex.fit.valid),
            "reason": ex.fit.reason, "reprojection_px": float(ex.fit.reprojection_px), "views": views}


__all__ = ["OPEN_GREY", "display_frame", "overlay_px", "radiograph_u8"]
