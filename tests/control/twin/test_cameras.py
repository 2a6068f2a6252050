"""The twin's stereo cameras: silhouette geometry against the camera model (sub-pixel), image
format, determinism, and the device's capture/delivery timing and faults."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from control.config import Config
from control.devices import StereoFrame
from control.tracking.camera_model import StereoCalibration
from control.tracking.segmentation import segment
from control.tracking.triangulation import silhouette_centroid_px
from control.twin.cameras import StereoRenderer, TwinStereoCamera, magnet_coverage, magnet_image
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
    for cam, img, bg in zip((calib.left, calib.right), imgs, r.background(), strict=True):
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
