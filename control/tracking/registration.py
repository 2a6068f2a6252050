"""Holder → world registration from motion-capture markers (paper Sec. Tracking): the rigid
transform that best maps the markers' holder-frame model positions onto their measured world
positions (Kabsch / Umeyama without scale, least squares), and a small stateful wrapper that
refits only when the markers move.  World pose: ``p_W = T.apply(p_H)``, ``n_W = T.apply_vector(n_H)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.frames import RigidTransform
from control.tracking.tracker import TipMeasurement


def kabsch(markers_model_h: np.ndarray, markers_measured_w: np.ndarray,
           min_spread_m: float = 1e-4) -> tuple[RigidTransform, float]:
    """``world_from_holder`` minimising Σ |R m_k + t − w_k|² and the residual RMS (m).

    Needs ≥ 3 markers (K, 3) not all on one line (second principal extent ≥ ``min_spread_m``);
    non-finite rows are an error (drop occluded markers before calling)."""
    m = np.asarray(markers_model_h, dtype=float)
    w = np.asarray(markers_measured_w, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3 or m.shape != w.shape:
        raise ValueError(f"markers must be matching (K, 3) arrays, got {m.shape} and {w.shape}")
    if m.shape[0] < 3:
        raise ValueError(f"registration needs at least 3 markers, got {m.shape[0]}")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(w))):
        raise ValueError("marker positions must be finite")
    mc, wc = m.mean(axis=0), w.mean(axis=0)
    a, b = m - mc, w - wc
    sv = np.linalg.svd(a, compute_uv=False) / np.sqrt(m.shape[0])
    if sv[1] < min_spread_m:
        raise ValueError(f"degenerate marker layout (collinear or coincident: spread {sv[1]:.2e} m)")
    u, _, vt = np.linalg.svd(b.T @ a)          # cross-covariance (world × model)
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ s @ vt
    t = wc - r @ mc
    resid = w - (m @ r.T + t)
    return RigidTransform(r, t), float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))


@dataclass(frozen=True)
class WorldTipPose:
    """A tip measurement expressed in the world frame W."""

    p_w_m: np.ndarray
    n_w: np.ndarray
    valid: bool
    reason: str
    t_capture_s: float
    index: int


def to_world(p_h_m: np.ndarray, n_h: np.ndarray, world_from_holder: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
    """Position and direction from H to W."""
    return world_from_holder.apply(np.asarray(p_h_m)), world_from_holder.apply_vector(np.asarray(n_h))


class HolderRegistration:
    """The current ``world_from_holder``; refitted from the markers when any moved by more than
    ``refresh_threshold_m`` since the last fit (occluded markers: NaN rows, skipped)."""

    def __init__(self, markers_model_h: np.ndarray, refresh_threshold_m: float = 2e-4,
                 max_residual_m: float = 2e-3, initial: RigidTransform | None = None) -> None:
        self.markers_model_h = np.asarray(markers_model_h, dtype=float)
        if self.markers_model_h.ndim != 2 or self.markers_model_h.shape[1] != 3:
            raise ValueError("markers_model_h must be (K, 3)")
        self.refresh_threshold_m = float(refresh_threshold_m)
        self.max_residual_m = float(max_residual_m)
        self.transform: RigidTransform | None = initial
        self.residual_m: float = float("nan")
        self.n_fits = 0
        self.reason = "" if initial is not None else "not registered yet"
        self._fitted_w: np.ndarray | None = None

    def update(self, markers_measured_w: np.ndarray) -> RigidTransform | None:
        """Feed a marker reading (K, 3) in W; returns the transform in force."""
        w = np.asarray(markers_measured_w, dtype=float)
        if w.shape != self.markers_model_h.shape:
            raise ValueError(f"expected {self.markers_model_h.shape} marker positions, got {w.shape}")
        seen = np.all(np.isfinite(w), axis=1)
        if self._fitted_w is not None:
            both = seen & np.all(np.isfinite(self._fitted_w), axis=1)
            moved_m = np.linalg.norm(w[both] - self._fitted_w[both], axis=1)
            if both.any() and np.max(moved_m) <= self.refresh_threshold_m:
                return self.transform
        try:
            t, res = kabsch(self.markers_model_h[seen], w[seen])
        except ValueError as exc:
            self.reason = str(exc)
            return self.transform
        if res > self.max_residual_m:
            self.reason = f"registration residual {res * 1e3:.2f} mm too large (markers swapped or moved?)"
            return self.transform
        self.transform, self.residual_m, self.reason = t, res, ""
        self._fitted_w = w.copy()
        self.n_fits += 1
        return self.transform

    def world_pose(self, meas: TipMeasurement) -> WorldTipPose:
        """A tip measurement in W (invalid if there is no registration yet)."""
        if self.transform is None:
            nan = np.full(3, np.nan)
            return WorldTipPose(nan, nan, False, "holder not registered", meas.t_capture_s, meas.index)
        p_w, n_w = to_world(meas.p_h_m, meas.n_h, self.transform)
        return WorldTipPose(p_w, n_w, meas.valid, meas.reason, meas.t_capture_s, meas.index)
