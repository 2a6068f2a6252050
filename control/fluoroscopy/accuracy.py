"""Accuracy of the fluoroscopy pose against the twin's truth, and the dose–accuracy table.

Random magnet poses around the isocentre (±30 mm, directions within ~17° of the holder axis) are
rendered in both views with a perturbed C-arm placement, registered through the beads and
reconstructed; the errors are against the exact pose that was rendered (the oracle).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, perturbed_placement
from control.fluoroscopy.reconstruct import reconstruct, register_from_exposure
from control.fluoroscopy.render import SUPERSAMPLE, Scene, exposure, line_integral, pixel_transmission, roi_around


def _exposed_errors(cfg: FluoroscopyConfig, cams, truth, reg, p: np.ndarray, n: np.ndarray, magnet_length_m: float,
                    magnet_diameter_m: float, fwd: np.ndarray, rng: np.random.Generator | None,
                    draws: int) -> list[tuple[float, np.ndarray]]:
    """The magnet at ``p`` along ``n`` (W) with 40 mm of wire behind it, rendered once, exposed
    ``draws`` times (``rng=None``: once, noise-free) and reconstructed: (position error mm,
    reconstructed direction or None) per exposure."""
    back = p - 0.5 * magnet_length_m * n
    scene = Scene(p, n, magnet_length_m, magnet_diameter_m, np.array([back, back - 0.04 * n]), np.zeros((0, 3)))
    rois = tuple(roi_around(cam, reg.world_from_carm.inverse().apply(p), cfg.roi_px) for cam in cams)
    trans = [pixel_transmission(line_integral(cfg, cam, truth, scene, roi), roi.size, SUPERSAMPLE)
             for cam, roi in zip(cams, rois, strict=True)]
    out = []
    for _ in range(draws if rng is not None else 1):
        imgs = (exposure(cfg, trans[0], rng), exposure(cfg, trans[1], rng))
        fp = reconstruct(cams, imgs, rois, reg, cfg.magnet_threshold, magnet_length_m, fwd)
        out.append((1e3 * float(np.linalg.norm(fp.p_w_m - p)), fp.n_w) if fp.valid else (np.inf, None))
    return out


def pose_errors(cfg: FluoroscopyConfig, n_poses: int = 30, seed: int = 0, magnet_length_m: float = 0.009,
                magnet_diameter_m: float = 0.0006,
                axis_w: tuple[float, float, float] = (1.0, 0.0, 0.0), draws: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Position errors (mm) and direction errors (deg) of ``n_poses`` reconstructed poses, each
    exposed ``draws`` times (independent quantum noise on the same scene)."""
    rng = np.random.default_rng(seed)
    cams = biplane(cfg)
    truth = perturbed_placement(cfg, rng)
    reg = register_from_exposure(cfg, cams, truth, rng)
    iso = np.asarray(cfg.isocentre_w_m)
    fwd = np.asarray(axis_w, dtype=float)
    pos, ang = [], []
    for _ in range(n_poses):
        p = iso + rng.uniform(-0.03, 0.03, 3)
        n = fwd + rng.uniform(-0.3, 0.3, 3)
        n /= np.linalg.norm(n)
        for pos_mm, n_fit in _exposed_errors(cfg, cams, truth, reg, p, n, magnet_length_m, magnet_diameter_m, fwd,
                                             rng, draws):
            pos.append(pos_mm)
            ang.append(np.inf if n_fit is None else float(np.degrees(np.arccos(np.clip(n_fit @ n, -1.0, 1.0)))))
    return np.asarray(pos), np.asarray(ang)


def axis_from_angles_w(alpha_deg: float, beta_deg: float) -> np.ndarray:
    """A magnet direction near W's x (the holder axis of the default set-up): α about z_W, then β
    towards z_W: ``(cos β cos α, cos β sin α, sin β)``."""
    a, b = math.radians(alpha_deg), math.radians(beta_deg)
    return np.array([math.cos(b) * math.cos(a), math.cos(b) * math.sin(a), math.sin(b)])


def angle_sweep(cfg: FluoroscopyConfig, alphas_deg: tuple[float, ...], betas_deg: tuple[float, ...],
                noisy: bool, draws: int = 4, seed: int = 0) -> dict[str, np.ndarray]:
    """Reconstruction error against the direction of the magnet over a grid of (α, β) (the
    definition of ``axis_from_angles_w``), the magnet 3 mm off the isocentre, the C-arm at a
    perturbed placement registered through the beads.  ``noisy``: each pose exposed ``draws``
    times at ``cfg``'s dose, else once noise-free.  Returns (len(betas), len(alphas)) arrays: the
    mean signed errors ``alpha_deg``, ``beta_deg`` (the bias), the RMS direction error
    ``direction_rms_deg`` and the mean position error ``position_mm``."""
    rng = np.random.default_rng(seed)
    cams = biplane(cfg)
    truth = perturbed_placement(cfg, rng)
    reg = register_from_exposure(cfg, cams, truth, rng if noisy else None)
    p = np.asarray(cfg.isocentre_w_m) + np.array([-0.003, 0.002, -0.004])
    fwd = np.array([1.0, 0.0, 0.0])
    shape = (len(betas_deg), len(alphas_deg))
    out = {k: np.full(shape, np.nan) for k in ("alpha_deg", "beta_deg", "direction_rms_deg", "position_mm")}
    for i, b in enumerate(betas_deg):
        for j, a in enumerate(alphas_deg):
            n = axis_from_angles_w(a, b)
            got = _exposed_errors(cfg, cams, truth, reg, p, n, 0.009, 0.0006, fwd, rng if noisy else None, draws)
            fits = [f for _pos, f in got if f is not None]
            if not fits:
                continue
            da = [math.degrees(math.atan2(f[1], f[0])) - a for f in fits]
            db = [math.degrees(math.asin(float(np.clip(f[2], -1.0, 1.0)))) - b for f in fits]
            th = [math.degrees(math.acos(float(np.clip(f @ n, -1.0, 1.0)))) for f in fits]
            out["alpha_deg"][i, j], out["beta_deg"][i, j] = float(np.mean(da)), float(np.mean(db))
            out["direction_rms_deg"][i, j] = float(np.sqrt(np.mean(np.square(th))))
            out["position_mm"][i, j] = float(np.mean([pos for pos, f in got if f is not None]))
    return out


def dose_table(doses_ngy: tuple[float, ...] = (3.0, 10.0, 30.0, 100.0), n_poses: int = 30,
               seed: int = 0) -> list[dict[str, float]]:
    """Median and 95th-percentile errors per dose (nGy per frame at the detector), and the
    per-axis noise the filter assumes at that dose (``filter_noise_deg``, ``direction_noise_rad``)."""
    rows = []
    for dose in doses_ngy:
        cfg = FluoroscopyConfig(dose_ngy_per_frame=dose)
        pos, ang = pose_errors(cfg, n_poses, seed)
        rows.append({"dose_ngy_per_frame": dose, "position_mm_median": float(np.median(pos)),
                     "position_mm_p95": float(np.percentile(pos, 95)), "direction_deg_median": float(np.median(ang)),
                     "direction_deg_p95": float(np.percentile(ang, 95)),
                     "filter_noise_deg": math.degrees(direction_noise_rad(cfg))})
    return rows


NOISE_POSES, NOISE_DRAWS = 8, 4
"""Poses, and exposures of each, the filter's measurement noise is measured on
(``measured_direction_noise_rad``)."""


@functools.lru_cache(maxsize=32)
def measured_direction_noise_rad(cfg: FluoroscopyConfig, magnet_length_m: float = 0.009,
                                 magnet_diameter_m: float = 0.0006) -> float:
    """The reconstruction's tip-angle noise at ``cfg``'s dose and geometry (1σ per axis, rad):
    ``sqrt(mean θ² / 2)`` of the direction errors θ (two axes ⟂ the magnet share θ²) of
    ``NOISE_POSES`` random poses exposed ``NOISE_DRAWS`` times each, against the rendered pose
    (``pose_errors``, seed 0: the same configuration always gets the same figure; ~0.2 s, once per
    configuration and process)."""
    _pos, ang = pose_errors(cfg, NOISE_POSES, 0, magnet_length_m, magnet_diameter_m, draws=NOISE_DRAWS)
    n = NOISE_POSES * NOISE_DRAWS
    ang = ang[np.isfinite(ang)]
    if ang.size < n // 2:
        raise ValueError(f"fluoroscopy reconstruction failed on {n - ang.size} of {n} exposures "
                         f"at {cfg.dose_ngy_per_frame:g} nGy/frame: no measurement noise to design with")
    return math.radians(float(np.sqrt(np.mean(ang**2) / 2.0)))


def direction_noise_rad(cfg: FluoroscopyConfig, magnet_length_m: float = 0.009,
                        magnet_diameter_m: float = 0.0006) -> float:
    """The measurement noise (1σ per axis, rad) of a fluoroscopy pose: the configured
    ``measurement_noise_rad``, else the measured one (``measured_direction_noise_rad``)."""
    if cfg.measurement_noise_rad is not None:
        return float(cfg.measurement_noise_rad)
    return measured_direction_noise_rad(cfg, magnet_length_m, magnet_diameter_m)


__all__ = ["NOISE_DRAWS", "NOISE_POSES", "angle_sweep", "axis_from_angles_w", "direction_noise_rad", "dose_table",
           "measured_direction_noise_rad", "pose_errors"]
