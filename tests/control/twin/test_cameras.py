"""The twin's stereo cameras: silhouette geometry against the camera model (sub-pixel), image
format, determinism, and the device's capture/delivery timing and faults."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from control.config import Config
from control.devices import StereoFrame
from control.tracking.camera_model import StereoCalibration
from control.tracking.segmentation import segment
from control.tracking.triangulation import silhouette_centroid_px
from control.twin.cameras import (
    StereoRenderer,
    TwinStereoCamera,
    clip_window,
    magnet_coverage,
    magnet_image,
    resolve_render,
)
from control.twin.faults import FaultKnobs

L, D = 0.009, 0.0006


def _unit(v: list[float]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


POSES = [(np.array([0.0, 0.0, 0.01]), _unit([0.0, 0.0, 1.0])),
         (np.array([0.004, -0.006, 0.012]), _unit([0.5, -0.3, 1.0])),
         (np.array([-0.01, 0.008, 0.0]), _unit([-0.7, 0.6, 1.0]))]


@pytest.fixture(scope="module")
def calib(config: Config) -> StereoCalibration:
    return StereoCalibration.from_config(config.cameras)


@pytest.mark.parametrize("pose", POSES)
def test_silhouette_ends_land_where_the_camera_model_says(calib: StereoCalibration, pose) -> None:  # type: ignore[no-untyped-def]
    p, n = pose
    for cam in (calib.left, calib.right):
        m = magnet_image(cam, p, n, L, D)
        np.testing.assert_allclose(m.a_px, cam.project(p - 0.5 * L * n)[0], atol=1e-9)
        a = (m.b_px - m.a_px) / np.linalg.norm(m.b_px - m.a_px)
        x0, y0 = (np.floor(np.minimum(m.a_px, m.b_px)) - 12).astype(int)
        w, h = (np.ceil(np.abs(m.b_px - m.a_px)) + 25).astype(int)
        cov = magnet_coverage(m, x0, y0, w, h)
        # the 0.5 coverage crossing along the axis, beyond each end by the cap semi-axis
        for end, sgn, e in ((m.b_px, 1.0, m.e_b_px), (m.a_px, -1.0, m.e_a_px)):
            s = np.linspace(-3.0, 3.0, 601) + e
            pts = (end[None, :] + sgn * s[:, None] * a[None, :] - [x0, y0]).astype(np.float32)
            vals = cv2.remap(cov, pts[:, 0:1], pts[:, 1:2], cv2.INTER_LINEAR).ravel()
            cross = s[np.argmin(np.abs(vals - 0.5))]
            assert abs(cross - e) < 0.1
        # area of the anti-aliased silhouette = band + two half ellipses
        area = np.linalg.norm(m.b_px - m.a_px) * (m.r_a_px + m.r_b_px) + 0.5 * np.pi * (
            m.r_a_px * m.e_a_px + m.r_b_px * m.e_b_px)
        assert abs(cov.sum() / area - 1.0) < 0.01


@pytest.mark.parametrize("pose", POSES)
def test_noise_free_rendering_pca_matches_projection(config: Config, calib: StereoCalibration, pose) -> None:  # type: ignore[no-untyped-def]
    clean = config.cameras.render.model_copy(update={"read_noise_dn": 0.0, "shot_noise_gain_dn": 0.0,
                                                     "bubble_prob": 0.0, "refraction_prob": 0.0})
    r = StereoRenderer(calib, clean, seed=0)
    p, n = pose
    imgs = r.render(0, p, n)
    # against the cameras that formed the images (the tracker's calibration differs by the knob)
    for cam, img, bg in zip((r.cameras.left, r.cameras.right), imgs, r.background(), strict=True):
        assert img.shape == (1080, 1440) and img.dtype == np.uint8
        blob = segment(img, bg, config.tracking).blob
        assert blob is not None
        # sub-pixel (8-bit quantisation and the thin-cylinder centroid model leave ≲ 0.15 px)
        np.testing.assert_allclose(blob.centroid_px, silhouette_centroid_px(cam, p, n, L), atol=0.2)
        ends = cam.project(np.array([p - 0.5 * L * n, p + 0.5 * L * n]))
        axis = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
        assert np.degrees(np.arccos(min(abs(axis @ blob.axis), 1.0))) < 0.1
        # PCA endpoints (equivalent bar) straddle the projected ends within the cap and blur extent
        pe = blob.endpoints_px
        if pe[0] @ axis > pe[1] @ axis:
            pe = pe[::-1]
        assert np.all(np.linalg.norm(pe - ends, axis=1) < 2.5)


def test_frames_are_deterministic_and_noisy(config: Config, calib: StereoCalibration) -> None:
    r1 = StereoRenderer(calib, config.cameras.render, seed=4)
    r2 = StereoRenderer(calib, config.cameras.render, seed=4)
    p, n = POSES[1]
    a, b = r1.render(5, p, n), r2.render(5, p, n)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    c = r1.render(6, p, n)
    assert not np.array_equal(a[0], c[0])
    # the noise has the configured level on the backlight (σ² = read² + gain · level)
    bg = r1._clean[0]
    diff = a[0][:200, :200].astype(float) - bg[:200, :200]
    rc = config.cameras.render
    sigma = np.sqrt(rc.read_noise_dn ** 2 + rc.shot_noise_gain_dn * bg[:200, :200].mean())
    assert abs(diff.std() / sigma - 1.0) < 0.1
    # consecutive frames never share a noise-bank entry
    for k in range(40):
        assert not np.array_equal(r1.render_background(k)[0][::16], r1.render_background(k + 1)[0][::16])


def test_device_timing_latency_and_faults(config: Config) -> None:
    calls: list[float] = []

    def pose(t: float) -> tuple[np.ndarray, np.ndarray]:
        calls.append(t)
        return np.array([0.0, 0.0, 0.01]), _unit([0.1, 0.0, 1.0])

    faults = FaultKnobs()
    cam = TwinStereoCamera(config.cameras, config.cameras.render, pose, faults, seed=1, rate_hz=15.0,
                           latency_s=0.03)
    assert cam.connect().ok
    assert cam.grab(0.029) is None                     # frame 0 not delivered yet
    f0 = cam.grab(0.031)
    assert isinstance(f0, StereoFrame) and f0.index == 0 and f0.t_capture_s == 0.0 and calls == [0.0]
    assert cam.grab(0.05) is None                      # already returned, next not delivered
    f = cam.grab(3 / 15 + 0.03 + 1e-6)                 # frames 1, 2 skipped: the newest is returned
    assert f is not None and f.index == 3 and f.t_capture_s == pytest.approx(0.2)
    assert calls[-1] == pytest.approx(0.2)
    bl, br = cam.background()
    assert bl.shape == (1080, 1440) and br.dtype == np.uint8
    faults.set(camera_freeze=True)
    g = cam.grab(4 / 15 + 0.03 + 1e-6)
    assert g is not None and g.index == 4 and np.array_equal(g.left, f.left)
    faults.set(camera_freeze=False, camera_dropout=True)
    assert cam.grab(5 / 15 + 0.031) is None and not cam.status().ok
    faults.clear()
    assert cam.grab(5 / 15 + 0.031 + 0.001) is None    # frame 5 was lost during the dropout
    h = cam.grab(6 / 15 + 0.031)
    assert h is not None and h.index == 6 and cam.status().ok
    with pytest.raises(ValueError, match="pose_source"):
        TwinStereoCamera(config.cameras)


def test_registered_as_the_twin_camera_driver(config: Config) -> None:
    from control.devices import make_device

    cam = make_device("cameras", "twin", cameras_cfg=config.cameras,
                      pose_source=lambda t: (np.zeros(3), np.array([0.0, 0.0, 1.0])))
    assert isinstance(cam, TwinStereoCamera)
    assert cam.rate_hz == config.cameras.rate_hz and cam.latency_s == config.cameras.latency_s


# --- area of interest -------------------------------------------------------------------------

def test_window_render_is_the_crop_of_the_full_render(config: Config, calib: StereoCalibration) -> None:
    busy = config.cameras.render.model_copy(update={"bubble_prob": 1.0, "refraction_prob": 1.0,
                                                    "artefact_on_magnet_prob": 1.0})
    r = StereoRenderer(calib, busy, seed=3)
    p, n = POSES[1]
    for k in range(6):
        full = r.render(k, p, n)
        wins = ((600 + 7 * k, 400, 230, 170), (-20, 1000, 300, 200))   # the second one is clipped
        part = r.render(k, p, n, windows=wins)
        for c in range(2):
            x0, y0, x1, y1 = clip_window(wins[c], 1440, 1080)
            assert part[c].shape == (y1 - y0, x1 - x0)
            assert np.array_equal(part[c], full[c][y0:y1, x0:x1])


def test_device_reads_out_the_area_of_interest(config: Config) -> None:
    cam = TwinStereoCamera(config.cameras, config.cameras.render, lambda t: POSES[0], seed=1, latency_s=0.0)
    cam.connect()
    cam.set_windows(((700, 500, 120, 90), None))
    f = cam.grab(0.0)
    assert f is not None and f.left.shape == (90, 120) and f.origin_left_px == (700, 500)
    assert f.right.shape == (1080, 1440) and f.origin_right_px == (0, 0)
    cam.set_windows(None)
    g = cam.grab(0.01)
    assert g is not None and g.left.shape == (1080, 1440)


# --- realism knobs (measured: tracking error against each) -----------------------------------

def _tracking_errors(config: Config, render_cfg, n_poses: int = 24,  # type: ignore[no-untyped-def]
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray, int]:
    """Position (mm) and direction (deg) errors of the tracker (the shipped calibration) on images
    formed with ``render_cfg``; random poses within ±25° and ±5 mm, each tracked from scratch."""
    from control.frames import n_from_angles, rotation_angle_deg
    from control.tracking.tracker import StereoTracker

    calib = StereoCalibration.from_config(config.cameras)
    r = StereoRenderer(calib, render_cfg, seed=seed)
    tr = StereoTracker(calib, config.tracking)
    tr.set_background(*r.background())
    rng = np.random.default_rng(11)
    e_p, e_n, invalid = [], [], 0
    for k in range(n_poses):
        a, b = np.radians(rng.uniform(-25.0, 25.0, 2))
        nn = n_from_angles(a, b, np.eye(3))
        p = 0.010 * nn + rng.uniform(-0.005, 0.005, 3)
        tr.reset()
        m = tr.track(StereoFrame(*r.render(k, p, nn), 0.01 * k, k))
        if not m.valid:
            invalid += 1
            continue
        e_p.append(np.linalg.norm(m.p_h_m - p) * 1e3)
        e_n.append(rotation_angle_deg(m.n_h, nn))
    return np.array(e_p), np.array(e_n), invalid


def _ideal(config: Config, **update):  # type: ignore[no-untyped-def]
    base = {"calibration_error_px": 0.0, "artefact_on_magnet_prob": 0.0, "bubble_prob": 0.0,
            "refraction_prob": 0.0}
    return config.cameras.render.model_copy(update={**base, **update})


def test_calibration_error_displaces_the_image_by_the_knob(config: Config, calib: StereoCalibration) -> None:
    from control.twin.optics import perturbed_calibration, workspace_points_h

    pts = workspace_points_h(7)          # a finer grid than the one the scale was set on
    for err in (0.1, 0.3, 1.0):
        pert = perturbed_calibration(calib, err, seed=5)
        for a, b in ((calib.left, pert.left), (calib.right, pert.right)):
            d = np.linalg.norm(a.project(pts) - b.project(pts), axis=1)
            assert np.sqrt(np.mean(d ** 2)) == pytest.approx(err, rel=0.03)
    assert perturbed_calibration(calib, 0.0, seed=5) is calib


def test_calibration_error_raises_the_tracking_error(config: Config) -> None:
    rms = {}
    for err in (0.0, 0.3, 1.5):
        e_p, e_n, invalid = _tracking_errors(config, _ideal(config, calibration_error_px=err))
        assert invalid == 0
        rms[err] = (float(np.sqrt(np.mean(e_p ** 2))), float(np.sqrt(np.mean(e_n ** 2))))
    # measured: 0 px → ≈ 0.01 mm / 0.02°; 0.3 px → ≈ 0.03 mm; 1.5 px → ≈ 0.15 mm (and the angle)
    assert rms[0.0][0] < rms[0.3][0] < rms[1.5][0]
    assert rms[1.5][0] > 3 * rms[0.0][0] and rms[1.5][1] > rms[0.0][1]


def test_refraction_obeys_snell_and_biases_the_pinhole_tracker(config: Config, calib: StereoCalibration) -> None:
    from control.tracking.config import RefractionConfig
    from control.twin.optics import apparent_points_h, interface_depth_m

    refr = RefractionConfig(enabled=True, index=1.333, water_path_m=0.02)
    cam = calib.left
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.012, 0.012, (20, 3)) + np.array([0.0, 0.0, 0.01])
    app = apparent_points_h(cam, pts, refr)
    d = interface_depth_m(cam, refr)
    for p, q in zip(cam.to_camera(pts), cam.to_camera(app), strict=True):
        # the seen ray (camera centre → apparent point) meets the interface at s; the true point
        # lies on the refracted continuation: sin θ_air = n sin θ_water in the plane of incidence
        s = q * d / q[2]
        sin_air = np.linalg.norm(s[:2]) / np.linalg.norm(s)
        w = p - s
        sin_water = np.linalg.norm(np.cross(w, [0.0, 0.0, 1.0])) / np.linalg.norm(w)
        # (to 1e-8: the shipped R is orthonormal to ~1e-9 and the test goes H → camera again)
        assert sin_air == pytest.approx(1.333 * sin_water, abs=1e-8)
        # coplanar with the optical axis and the true point; at the paraxial apparent depth
        assert abs(np.linalg.det(np.vstack([p, q, [0.0, 0.0, 1.0]]))) < 1e-10
        assert q[2] == pytest.approx(d + (p[2] - d) / 1.333, abs=1e-9)
    e_off, _, _ = _tracking_errors(config, _ideal(config, refraction=RefractionConfig(enabled=False)), 12)
    e_on, _, inv = _tracking_errors(config, _ideal(config, refraction=refr), 12)
    assert inv == 0
    # measured: ≈ 0.01 mm without, ≈ 0.3 mm with 20 mm of water (the pinhole tracker sees it nearer)
    assert np.median(e_on) > 5 * np.median(e_off) and np.median(e_on) > 0.05


def test_artefacts_over_the_magnet_disturb_the_measurement(config: Config) -> None:
    busy = {"bubble_prob": 1.0, "refraction_prob": 1.0}
    e_away, _, inv_away = _tracking_errors(config, _ideal(config, **busy, artefact_on_magnet_prob=0.0), 30)
    e_on, _, inv_on = _tracking_errors(config, _ideal(config, **busy, artefact_on_magnet_prob=1.0), 30)
    # away from the magnet the artefacts are gated; over it they merge with the silhouette: some
    # frames are lost or measured wrongly (the paper's occasional artefacts)
    bad_away = inv_away + int(np.sum(e_away > 0.1))
    bad_on = inv_on + int(np.sum(e_on > 0.1))
    assert bad_away == 0 and bad_on >= 3


def test_refraction_follows_the_medium_of_the_preset(config: Config) -> None:
    from control.devices import make_device
    from control.twin.system import TwinSystem

    for preset, in_water in (("air", False), ("water", True), ("vessel", True)):
        cam = make_device("cameras", "twin", twin=TwinSystem(config, seed=0, preset=preset))
        assert cam.inner.render_cfg.refraction.enabled is in_water
    forced = config.cameras.render.model_copy(update={"refraction": config.cameras.render.refraction.model_copy(
        update={"enabled": False})})
    assert resolve_render(forced, in_water=True).refraction.enabled is False


def test_magnet_window_noise_is_fresh_each_frame_at_the_configured_level(config: Config,
                                                                         calib: StereoCalibration) -> None:
    """On the magnet (where the window's noise is drawn, from the pool), frames of one pose differ
    by independent noise of the configured level: (a − b) / (√2 σ(level)) has unit spread and
    successive frames' noise is uncorrelated (the noise-free render gives the level)."""
    rc = config.cameras.render.model_copy(update={"bubble_prob": 0.0, "refraction_prob": 0.0})
    clean_cfg = rc.model_copy(update={"read_noise_dn": 0.0, "shot_noise_gain_dn": 0.0})
    p, n = POSES[1]
    level = StereoRenderer(calib, clean_cfg, seed=4).render(0, p, n)[0].astype(float)
    r = StereoRenderer(calib, rc, seed=4)
    on = level < r._clean[0] - 30.0                     # inside the silhouette
    assert on.sum() > 500
    sigma = np.sqrt(rc.read_noise_dn ** 2 + rc.shot_noise_gain_dn * level[on])
    noise = [(r.render(k, p, n)[0][on].astype(float) - level[on]) / sigma for k in range(5, 25)]
    for a, b in itertools.pairwise(noise):
        assert abs(np.std(a - b) / np.sqrt(2.0) - 1.0) < 0.1
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.1
