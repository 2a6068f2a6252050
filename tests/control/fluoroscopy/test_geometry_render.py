"""Cone-beam geometry and attenuation rendering against independent constructions: ray–plane
intersection with the detector, numerical line integrals, Poisson statistics."""

from __future__ import annotations

import numpy as np
import pytest

from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, magnification, source_direction
from control.fluoroscopy.render import Roi, Scene, cylinder_path, line_integral, open_counts, render, sphere_path
from control.frames import RigidTransform

CFG = FluoroscopyConfig()


def _detector_hit_px(cfg: FluoroscopyConfig, view_idx: int, x: np.ndarray) -> np.ndarray:
    """Independent cone-beam projection: intersect the ray source → x with the detector plane and
    express the hit in detector pixels (u along the detector's horizontal axis, v down)."""
    view = cfg.views[view_idx]
    iso = np.asarray(cfg.isocentre_w_m)
    d = source_direction(view)
    src = iso + cfg.source_isocentre_m * d
    det_c = src - cfg.source_detector_m * d                     # detector centre on the central ray
    down = np.array([0.0, 0.0, -1.0])
    v_ax = down - (down @ d) * d
    v_ax /= np.linalg.norm(v_ax)
    u_ax = np.cross(v_ax, -d)                                    # right-handed with the beam direction
    ray = x - src
    s = ((det_c - src) @ d) / (ray @ d)
    hit = src + s * ray
    c = 0.5 * (cfg.detector_px - 1)
    return np.array([(hit - det_c) @ u_ax / cfg.pixel_pitch_m + c, (hit - det_c) @ v_ax / cfg.pixel_pitch_m + c])


@pytest.mark.parametrize("view_idx", [0, 1])
def test_projection_matches_ray_plane_intersection(view_idx: int, rng: np.random.Generator) -> None:
    cam = biplane(CFG)[view_idx]
    pts = np.asarray(CFG.isocentre_w_m) + rng.uniform(-0.05, 0.05, size=(50, 3))
    uv = cam.project(pts)
    for p, got in zip(pts, uv, strict=True):
        assert np.allclose(got, _detector_hit_px(CFG, view_idx, p), atol=1e-6)


def test_magnification_at_the_isocentre() -> None:
    cam = biplane(CFG)[0]
    iso = np.asarray(CFG.isocentre_w_m)
    uv = cam.project(np.array([iso, iso + np.array([0.0, 0.0, 0.01])]))
    size_m = np.linalg.norm(uv[1] - uv[0]) * CFG.pixel_pitch_m
    assert size_m / 0.01 == pytest.approx(magnification(CFG), rel=1e-9)
    assert magnification(CFG) == pytest.approx(1.20 / 0.785)


def _numeric_path(o, d, inside, s_max=2.0, n=200001) -> float:
    s = np.linspace(0.0, s_max, n)
    pts = o + s[:, None] * d
    return float(inside(pts).mean() * s_max)


def test_cylinder_and_sphere_chords_against_sampling(rng: np.random.Generator) -> None:
    centre = np.array([0.01, -0.02, 0.5])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    r, h = 0.003, 0.02
    o = np.zeros(3)

    def in_cyl(p: np.ndarray) -> np.ndarray:
        w = p - centre
        a = w @ axis
        return (np.abs(a) <= h) & (np.linalg.norm(w - a[:, None] * axis, axis=1) <= r)

    def in_sph(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p - centre, axis=1) <= r

    hits = 0
    for _ in range(40):
        target = centre + rng.normal(scale=0.004, size=3) + axis * rng.uniform(-0.025, 0.025)
        d = (target - o) / np.linalg.norm(target - o)
        exact = float(cylinder_path(o, d[None, :], centre, axis, r, h)[0])
        assert exact == pytest.approx(_numeric_path(o, d, in_cyl), abs=2e-5)
        sph = float(sphere_path(o, d[None, :], centre, r)[0])
        assert sph == pytest.approx(_numeric_path(o, d, in_sph), abs=2e-5)
        hits += exact > 0
    assert hits > 10


def test_noise_is_poisson_and_the_expectation_is_beer_lambert() -> None:
    cam = biplane(CFG)[0]
    iso = np.asarray(CFG.isocentre_w_m)
    scene = Scene(iso, np.array([1.0, 0.0, 0.0]), 0.009, 0.0006, np.zeros((0, 3)), np.zeros((0, 3)))
    roi = Roi(0, 0, 64)                                           # a corner: nothing in the beam
    img = render(CFG, cam, RigidTransform.identity(), scene, roi, np.random.default_rng(3))
    counts = open_counts(CFG) * np.exp(-img)
    assert counts.mean() == pytest.approx(open_counts(CFG), rel=0.01)
    assert counts.var() == pytest.approx(open_counts(CFG), rel=0.05)    # Poisson: variance = mean
    # Σ μ L over the detector is μ × the magnet's volume × the magnification² (each detector area
    # element sees a ray; the rays through the small object are nearly parallel)
    c = 0.5 * (CFG.detector_px - 1)
    centre_roi = Roi(int(c) - 40, int(c) - 40, 80)
    ss = 4
    mu_l = line_integral(CFG, cam, RigidTransform.identity(), scene, centre_roi, ss)
    area_px_m2 = (CFG.pixel_pitch_m / ss) ** 2
    volume = np.pi * 0.0003**2 * 0.009
    assert mu_l.sum() * area_px_m2 == pytest.approx(CFG.mu_magnet_per_m * volume * magnification(CFG) ** 2, rel=0.01)
