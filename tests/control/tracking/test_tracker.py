"""Stereo tracker on rendered twin images with known ground truth: accuracy over random poses,
artefact rejection, and the invalid cases (hidden, truncated, frozen, stale, jump)."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config
from control.devices import StereoFrame
from control.frames import angles_from_n, n_from_angles, rotation_angle_deg
from control.tracking.camera_model import StereoCalibration
from control.tracking.segmentation import segment
from control.tracking.tracker import StereoTracker
from control.twin.cameras import StereoRenderer, TwinStereoCamera
from control.twin.faults import FaultKnobs

from .conftest import unit


def _pose(rng: np.random.Generator, max_deg: float = 45.0) -> tuple[np.ndarray, np.ndarray, float, float]:
    a, b = np.radians(rng.uniform(-max_deg, max_deg, 2))
    n = n_from_angles(a, b, np.eye(3))
    return 0.010 * n + rng.uniform(-0.01, 0.01, 3), n, a, b


def test_accuracy_over_random_poses(tracker: StereoTracker, renderer: StereoRenderer) -> None:
    rng = np.random.default_rng(3)
    e_p, e_n, e_a, e_b = [], [], [], []
    for k in range(40):
        p, n, a, b = _pose(rng)
        left, right = renderer.render(k, p, n)
        tracker.reset()
        m = tracker.track(StereoFrame(left, right, 0.01 * k, k))
        assert m.valid, m.reason
        assert m.n_h @ n > 0, "wrong-sign direction"
        assert m.reprojection_px < 0.5
        assert abs(m.length_m / 0.009 - 1) < 0.2
        e_p.append(np.linalg.norm(m.p_h_m - p))
        e_n.append(rotation_angle_deg(m.n_h, n))
        am, bm = angles_from_n(m.n_h, np.eye(3))
        e_a.append(np.degrees(am - a))
        e_b.append(np.degrees(bm - b))

    def rms(x: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    assert rms(e_p) <= 0.1e-3
    assert rms(e_n) <= 0.1
    assert rms(e_a) <= 0.1 and rms(e_b) <= 0.1


def test_artefacts_are_rejected_without_losing_the_magnet(config: Config, calib: StereoCalibration,
                                                          tracker: StereoTracker) -> None:
    noisy = config.cameras.render.model_copy(update={"bubble_prob": 1.0, "refraction_prob": 1.0,
                                                     "calibration_error_px": 0.0, "artefact_on_magnet_prob": 0.0})
    r = StereoRenderer(calib, noisy, seed=11)
    tracker.set_background(*r.background())
    rng = np.random.default_rng(5)
    for k in range(12):
        p, n, _, _ = _pose(rng, 35.0)
        left, right = r.render(k, p, n)
        # the artefacts are really there: more than one dark region in the frame
        bg_l = r.background()[0]
        assert np.count_nonzero(bg_l.astype(int) - left > 40) > 0
        tracker.reset()
        m = tracker.track(StereoFrame(left, right, 0.01 * k, k))
        assert m.valid, m.reason
        assert np.linalg.norm(m.p_h_m - p) < 0.1e-3
        assert rotation_angle_deg(m.n_h, n) < 0.2


def test_bubble_and_smudge_alone_are_not_a_magnet(config: Config, renderer: StereoRenderer) -> None:
    bg, _ = renderer.background()
    img = renderer.render_background(3)[0].copy()
    yy, xx = np.mgrid[0:1080, 0:1440]
    ring = np.abs(np.hypot(xx - 300, yy - 300) - 10.0) < 1.5              # bubble ring
    img[ring] = 90
    disc = np.hypot(xx - 900, yy - 700) < 5.0                             # small bubble
    img[disc] = 80
    u, v = (xx - 600) * 0.8 + (yy - 500) * 0.6, -(xx - 600) * 0.6 + (yy - 500) * 0.8
    smudge = np.exp(-0.5 * ((u / 40.0) ** 2 + (v / 4.0) ** 2)) * 55.0     # faint elongated smudge
    img = np.clip(img.astype(float) - smudge, 0, 255).astype(np.uint8)
    seg = segment(img, bg, config.tracking)
    assert seg.blob is None
    assert "not elongated" in seg.reason


def test_hidden_magnet_is_invalid_with_the_view_named(tracker: StereoTracker, renderer: StereoRenderer,
                                                      calib: StereoCalibration) -> None:
    n = unit([0.1, 0.0, 1.0])
    p_out = np.array([0.0, 0.0, 0.09])       # 9 cm along z_H: below both frames
    left, right = renderer.render(1, p_out, n)
    m = tracker.track(StereoFrame(left, right, 0.01, 1))
    assert not m.valid and "not found" in m.reason and "left" in m.reason and "right" in m.reason
    assert np.all(np.isnan(m.p_h_m))
    # occluded in the right view only
    p = np.array([0.001, 0.0, 0.01])
    left, right = renderer.render(2, p, n)
    right = renderer.render_background(2)[1]
    m = tracker.track(StereoFrame(left, right, 0.02, 2))
    assert not m.valid and "not found in right view" in m.reason
    # cut by the left image's side edge (x_H → depth of the right view, which still sees it whole)
    cam = calib.left
    n = unit([1.0, 0.0, 1.0])
    for dx in np.linspace(0.05, 0.09, 81):
        q = np.array([dx, 0.0, 0.01])
        uv = cam.project(np.array([q - 0.0045 * n, q + 0.0045 * n]))
        if uv[:, 0].min() < 0 < uv[:, 0].max():
            break
    else:
        pytest.fail("no border-crossing pose found")
    left, right = renderer.render(3, q, n)
    m = tracker.track(StereoFrame(left, right, 0.03, 3))
    assert not m.valid and "truncated" in m.reason and "left view" in m.reason and "right:" not in m.reason


def test_frozen_and_stale_frames_are_invalid(tracker: StereoTracker, renderer: StereoRenderer) -> None:
    p, n = np.array([0.0, 0.001, 0.01]), unit([0.2, -0.1, 1.0])
    left, right = renderer.render(10, p, n)
    assert tracker.track(StereoFrame(left, right, 0.10, 10)).valid
    m = tracker.track(StereoFrame(left.copy(), right.copy(), 0.11, 11))
    assert not m.valid and "frozen" in m.reason
    m = tracker.track(StereoFrame(*renderer.render(9, p, n), 0.09, 9))
    assert not m.valid and "stale" in m.reason
    m = tracker.track(StereoFrame(*renderer.render(12, p, n), 0.12, 12))
    assert m.valid, m.reason


def test_jump_is_invalid_then_accepted_as_new_reference(config: Config, calib: StereoCalibration,
                                                        renderer: StereoRenderer) -> None:
    tr = StereoTracker(calib, config.tracking.model_copy(update={"jump_reset_frames": 3}))
    tr.set_background(*renderer.background())
    n = unit([0.1, 0.1, 1.0])
    p0 = np.array([0.0, 0.0, 0.01])
    assert tr.track(StereoFrame(*renderer.render(0, p0, n), 0.0, 0)).valid
    far = p0 + np.array([0.012, 0.0, 0.0])
    for k in (1, 2):
        m = tr.track(StereoFrame(*renderer.render(k, far, n), 0.01 * k, k))
        assert not m.valid and "jump" in m.reason
        np.testing.assert_allclose(m.p_h_m, far, atol=2e-4)       # the rejected estimate is reported
    assert tr.track(StereoFrame(*renderer.render(3, far, n), 0.03, 3)).valid


def test_outlier_fault_of_the_twin_camera_is_caught(config: Config) -> None:
    faults = FaultKnobs()
    n = unit([0.0, 0.2, 1.0])
    cam = TwinStereoCamera(config.cameras, config.cameras.render, lambda t: (np.array([0.0, 0.0, 0.01]), n),
                           faults, seed=2, rate_hz=100.0, latency_s=0.0)
    cam.connect()
    tr = StereoTracker(StereoCalibration.from_config(config.cameras), config.tracking)
    tr.set_background(*cam.background())
    assert tr.track(cam.grab(0.0)).valid
    faults.set(pose_outlier_prob=1.0, pose_outlier_offset_m=0.01)
    frame = cam.grab(0.01)
    assert cam.last_truth is not None and cam.last_truth[3]
    m = tr.track(frame)
    assert not m.valid and "jump" in m.reason


def test_direction_sign_is_continuous_through_the_prior_boundary(config: Config, calib: StereoCalibration,
                                                                 renderer: StereoRenderer) -> None:
    """Sweep the axis through 90° from the sign prior (here e_x; a horizontal axis is degenerate for
    this rig, whose baseline is horizontal): continuity keeps the sign; a fresh tracker follows the
    prior and so flips past 90°, as documented."""
    cfg = config.tracking.model_copy(update={"distal_prior_h": (1.0, 0.0, 0.0)})
    tracker = StereoTracker(calib, cfg)
    tracker.set_background(*renderer.background())
    flips_fresh = 0
    for k, th in enumerate(np.radians(np.arange(60.0, 122.0, 3.0))):
        n = np.array([np.cos(th), 0.0, np.sin(th)])
        frame = StereoFrame(*renderer.render(k, 0.01 * n, n), 0.01 * k, k)
        m = tracker.track(frame)
        assert m.valid, m.reason
        assert m.n_h @ n > 0.99
        fresh = StereoTracker(calib, cfg)
        fresh.set_background(*renderer.background())
        mf = fresh.track(frame)
        assert mf.valid
        flips_fresh += int(mf.n_h @ n < 0)
    assert flips_fresh > 0


def test_roi_tracking_follows_a_moving_tip_and_matches_full_search(config: Config, calib: StereoCalibration,
                                                                    renderer: StereoRenderer) -> None:
    roi = StereoTracker(calib, config.tracking)
    full = StereoTracker(calib, config.tracking.model_copy(update={"use_roi": False}))
    for tr in (roi, full):
        tr.set_background(*renderer.background())
    for k in range(30):
        t = k / 100.0
        n = n_from_angles(0.5 * np.sin(2 * np.pi * 1.5 * t), 0.4 * np.cos(2 * np.pi * 1.1 * t), np.eye(3))
        p = 0.01 * n
        frame = StereoFrame(*renderer.render(100 + k, p, n), t, k)
        a, b = roi.track(frame), full.track(frame)
        assert a.valid and b.valid
        np.testing.assert_allclose(a.p_h_m, b.p_h_m, atol=1e-9)
        assert np.linalg.norm(a.p_h_m - p) < 0.1e-3


def test_bad_input_is_refused(tracker: StereoTracker) -> None:
    with pytest.raises(ValueError, match="uint8"):
        tracker.set_background(np.zeros((1080, 1440)), np.zeros((1080, 1440), np.uint8))
    with pytest.raises(ValueError, match="calibration says"):
        tracker.set_background(np.zeros((100, 100), np.uint8), np.zeros((100, 100), np.uint8))
    with pytest.raises(ValueError, match="image must be"):
        tracker.track(StereoFrame(np.zeros((6, 6), np.uint8), np.zeros((6, 6), np.uint8), 1.0, 1))
    with pytest.raises(ValueError, match="window of it"):     # an area of interest outside the frame
        tracker.track(StereoFrame(np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint8), 1.0, 1, (1435, 0)))
    fresh = StereoTracker(tracker.cameras, tracker.cfg)
    img = np.zeros((1080, 1440), np.uint8)
    assert fresh.track(StereoFrame(img, img, 0.0, 0)).reason == "no background reference"


def test_area_of_interest_tracking_equals_full_frame_and_reacquires(config: Config, calib: StereoCalibration) -> None:
    ideal = config.cameras.render.model_copy(update={"calibration_error_px": 0.0, "artefact_on_magnet_prob": 0.0})
    n = unit([0.2, -0.1, 1.0])
    pose = {"p": 0.01 * n}
    cams = [TwinStereoCamera(config.cameras, ideal, lambda t: (pose["p"], n), seed=4, latency_s=0.0) for _ in range(2)]
    trackers = [StereoTracker(calib, config.tracking) for _ in range(2)]
    for c, tr in zip(cams, trackers, strict=True):
        c.connect()
        tr.set_background(*c.background())
    for k in range(4):                 # cams[0] reads out the tracker's windows, cams[1] full frames
        f0, f1 = cams[0].grab(0.01 * k), cams[1].grab(0.01 * k)
        assert f0 is not None and f1 is not None
        m0, m1 = trackers[0].track(f0), trackers[1].track(f1)
        cams[0].set_windows(trackers[0].next_windows())
        assert m0.valid and m1.valid
        np.testing.assert_allclose(m0.p_h_m, m1.p_h_m, atol=1e-12)
        np.testing.assert_allclose(m0.n_h, m1.n_h, atol=1e-12)
        if k > 0:
            assert f0.left.size < f1.left.size / 50          # a small window, not the frame
    pose["p"] = 0.01 * n + np.array([0.006, 0.006, 0.0])    # the tip leaves the window
    lost = trackers[0].track(cams[0].grab(0.04))
    assert not lost.valid and "not found" in lost.reason
    cams[0].set_windows(trackers[0].next_windows())
    assert trackers[0].next_windows() is None                 # full frame to re-acquire
    found = trackers[0].track(cams[0].grab(0.07))            # (late enough for the jump gate)
    assert found.valid and np.linalg.norm(found.p_h_m - pose["p"]) < 1e-4


# The live image step's wrong pose (docs/architecture.md §5): the default configuration's camera seed
# (twin seed 0), frame 627, the tip held at α = 4.82°: a bubble drawn against the magnet's side in the
# left view merges with its blob, whose axis tilts; the pose came out α = 1.86° with a 1.58 px
# reprojection error and its length within tolerance (accepted), and the filter followed it.
LIVE_CAMERA_SEED = 3685993406
MERGED_K = 627
MERGED_POSE_H = (np.array([0.0010088, -0.0000128, -0.0000425]), unit([0.0840683, -0.00106700, 0.9964594]))


def test_a_blob_merged_with_a_bubble_is_not_taken_for_the_magnet(config: Config, calib: StereoCalibration) -> None:
    from control.twin.cameras import resolve_render

    cams = TwinStereoCamera(config.cameras, resolve_render(config.cameras.render, in_water=True),
                            lambda t: MERGED_POSE_H, FaultKnobs(), LIVE_CAMERA_SEED, 100.0, 0.004, -0.004)
    cams.connect()
    tr = StereoTracker(calib, config.tracking)
    tr.set_background(*cams.background())
    p, n = MERGED_POSE_H
    out = {}
    for k in range(MERGED_K - 6, MERGED_K + 3):      # tracked frame by frame on the areas of interest
        out[k] = tr.track(cams.capture(k, p, n))
        cams.set_windows(tr.next_windows())
    m = out.pop(MERGED_K)
    assert not m.valid and "merged with an artefact" in m.reason, (m.reason, rotation_angle_deg(m.n_h, n))
    for k, good in out.items():                       # the frames around it: valid and accurate
        assert good.valid, (k, good.reason)
        assert rotation_angle_deg(good.n_h, n) < 0.5, k
