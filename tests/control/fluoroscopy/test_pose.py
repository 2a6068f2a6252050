"""Fluoroscopy pose: registration recovers the C-arm placement, the reconstruction recovers known
poses at the default dose (position ≤ 0.3 mm, direction ≤ 0.5°), accuracy falls with dose, and the
pose source delivers on the frame grid after its latency; the config refuses a pose-loss limit
shorter than the pose's own age."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import ConfigError, config_from_dict, load_config_dict
from control.fluoroscopy.accuracy import angle_sweep, direction_noise_rad, measured_direction_noise_rad, pose_errors
from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, perturbed_placement
from control.fluoroscopy.reconstruct import fit_axis_profile, reconstruct, register_from_exposure, segment_magnet
from control.fluoroscopy.render import Scene, render, roi_around
from control.frames import RigidTransform
from control.tracking.triangulation import triangulate_axis


def test_registration_recovers_the_carm_placement() -> None:
    cfg = FluoroscopyConfig()
    cams = biplane(cfg)
    rng = np.random.default_rng(4)
    truth = perturbed_placement(cfg, rng)
    reg = register_from_exposure(cfg, cams, truth, rng)
    ang = np.degrees(np.arccos(np.clip((np.trace(reg.world_from_carm.rotation.T @ truth.rotation) - 1) / 2, -1, 1)))
    assert reg.n_beads == 5
    assert ang < 0.05
    iso = np.asarray(cfg.isocentre_w_m)
    assert np.linalg.norm(reg.world_from_carm.apply(iso) - truth.apply(iso)) < 1e-4
    assert np.linalg.norm(truth.translation_m) > 1e-3          # there was a placement error to remove


def test_reconstruction_accuracy_at_the_default_dose() -> None:
    pos_mm, dir_deg = pose_errors(FluoroscopyConfig(), n_poses=25, seed=5)
    assert np.percentile(pos_mm, 95) <= 0.3
    assert np.percentile(dir_deg, 95) <= 0.5


def test_accuracy_degrades_at_low_dose() -> None:
    lo_pos, lo_dir = pose_errors(FluoroscopyConfig(dose_ngy_per_frame=1.0), n_poses=25, seed=6)
    hi_pos, hi_dir = pose_errors(FluoroscopyConfig(dose_ngy_per_frame=100.0), n_poses=25, seed=6)
    assert np.median(lo_dir) > 1.5 * np.median(hi_dir)
    assert np.median(lo_pos) > 1.5 * np.median(hi_pos)


def test_pose_loss_limit_must_cover_the_fluoroscopy_pose_age() -> None:
    d = load_config_dict()
    d["loop"]["pose_source"] = "fluoroscopy"
    d.setdefault("safety", {})["pose_loss_ms"] = 100.0
    with pytest.raises(ConfigError, match="pose_loss_ms"):
        config_from_dict(d)
    d["safety"]["pose_loss_ms"] = 200.0
    assert config_from_dict(d).loop.pose_source == "fluoroscopy"


def test_pose_source_delivers_on_the_frame_grid_after_its_latency() -> None:
    from control.backend import build_backend

    d = load_config_dict()
    d["loop"]["pose_source"] = "fluoroscopy"
    d.setdefault("safety", {})["pose_loss_ms"] = 200.0
    cfg = config_from_dict(d)
    be = build_backend(cfg, seed=2, realtime=False, preset="water")
    fl = cfg.fluoroscopy
    got = []
    for k in range(60):
        be.clock.sleep_until(k * 0.01)
        m = be.pose.poll(be.clock.now())
        if m is not None:
            got.append((be.clock.now(), m))
    be.close()
    assert len(got) >= 7
    for t_rx, m in got:
        assert m.valid, m.reason
        k = round(m.t_capture_s * fl.frame_rate_hz)
        assert m.t_capture_s == pytest.approx(k / fl.frame_rate_hz)
        assert fl.latency_s - 1e-9 <= t_rx - m.t_capture_s < fl.latency_s + 0.0101   # next period after


def _axis_w(alpha_deg: float, beta_deg: float) -> np.ndarray:
    """A magnet direction near W's x (the holder axis of the default set-up): α about z_W, β about y_W."""
    a, b = np.radians(alpha_deg), np.radians(beta_deg)
    return np.array([np.cos(b) * np.cos(a), np.cos(b) * np.sin(a), np.sin(b)])


@pytest.mark.parametrize("alpha_deg", [-10.0, 0.0, 10.0])
def test_known_poses_are_recovered_without_noise(alpha_deg: float) -> None:
    """The oracle: a known pose rendered noise-free (magnet and the wire behind it, the C-arm at a
    perturbed placement that the beads register) comes back to ≪ 0.1° over the workspace's angles;
    the thresholded region's moments alone are off by up to ~0.4° (the test can fail)."""
    cfg = FluoroscopyConfig()
    cams = biplane(cfg)
    rng = np.random.default_rng(3)
    truth = perturbed_placement(cfg, rng)
    reg = register_from_exposure(cfg, cams, truth, None)
    iso = np.asarray(cfg.isocentre_w_m)
    worst_fit = worst_blob = 0.0
    for beta_deg in (-10.0, -5.0, 0.0, 5.0, 10.0):
        n = _axis_w(alpha_deg, beta_deg)
        p = iso + np.array([-0.003, 0.002, -0.004])
        back = p - 0.0045 * n
        scene = Scene(p, n, 0.009, 0.0006, np.array([back, back - 0.012 * n, back - 0.04 * n + [0, 0.004, 0]]),
                      np.zeros((0, 3)))
        to_c = reg.world_from_carm.inverse()
        rois = tuple(roi_around(cam, to_c.apply(p), cfg.roi_px) for cam in cams)
        imgs = tuple(render(cfg, cam, truth, scene, roi, None) for cam, roi in zip(cams, rois, strict=True))
        fp = reconstruct(cams, imgs, rois, reg, cfg.magnet_threshold, 0.009, np.array([1.0, 0.0, 0.0]))
        assert fp.valid
        worst_fit = max(worst_fit, float(np.degrees(np.arccos(np.clip(fp.n_w @ n, -1.0, 1.0)))))
        assert np.linalg.norm(fp.p_w_m - p) < 0.2e-3
        blobs = [segment_magnet(img, roi, cfg.magnet_threshold)[0] for img, roi in zip(imgs, rois, strict=True)]
        est = triangulate_axis(cams[0], cams[1], blobs[0], blobs[1], 0.009)
        n_blob = reg.world_from_carm.apply_vector(est.n_h)
        worst_blob = max(worst_blob, float(np.degrees(np.arccos(min(abs(float(n_blob @ n)), 1.0)))))
    print(f"alpha {alpha_deg:+.0f} deg: worst direction error {worst_fit:.4f} deg (moments {worst_blob:.3f})")
    assert worst_fit < 0.03, worst_fit
    assert worst_blob > 2 * worst_fit


def test_profile_fit_has_no_pixel_locking() -> None:
    """A magnet whose lateral image lies ~0.5° off a pixel column, moved by quarter pixels: the
    fitted image axis stays on the true projected axis (the two projected endpoints: a closed
    form of the geometry) whatever the sub-pixel phase; the tapered centroid line is not enough."""
    cfg = FluoroscopyConfig()
    cam = biplane(cfg)[1]
    iso = np.asarray(cfg.isocentre_w_m)
    n = np.array([1.0, np.radians(0.4), 0.0])
    n /= np.linalg.norm(n)
    errs = []
    for dy in np.linspace(0.0, 0.2e-3, 5):                   # ~1 px at the detector over the sweep
        p = iso + np.array([0.0, dy, 0.0])
        ends = cam.project(np.array([p - 0.0045 * n, p + 0.0045 * n]))
        true_dir = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
        roi = roi_around(cam, p, cfg.roi_px)
        img = render(cfg, cam, RigidTransform.identity(), Scene(p, n, 0.009, 0.0006, np.zeros((0, 3)),
                                                                  np.zeros((0, 3))), roi, None)
        blob, _ = segment_magnet(img, roi, cfg.magnet_threshold)
        fit = fit_axis_profile(img, roi, blob)
        errs.append([abs(float(np.degrees(np.arcsin(true_dir[0] * b.axis[1] - true_dir[1] * b.axis[0]))))
                     for b in (blob, fit)])
    errs = np.array(errs)
    assert errs[:, 1].max() < 0.02, errs                  # 0.0075° here
    assert errs[:, 0].max() > 0.1, errs                   # 0.48°


def test_measurement_noise_is_the_measured_accuracy_and_falls_as_quantum_noise() -> None:
    """R of the filter is measured, not configured: quantum-limited between 3 and 30 nGy it falls
    as 1/√dose (Poisson: σ ∝ 1/√N, a factor √10 ≈ 3.16); a configured figure wins."""
    lo = measured_direction_noise_rad(FluoroscopyConfig(dose_ngy_per_frame=3.0))
    hi = measured_direction_noise_rad(FluoroscopyConfig(dose_ngy_per_frame=30.0))
    assert 2.4 < lo / hi < 4.0, (lo, hi)
    assert np.degrees(hi) < 0.15
    assert direction_noise_rad(FluoroscopyConfig(measurement_noise_rad=0.004)) == 0.004


def test_the_design_and_the_filter_use_the_fluoroscopy_noise() -> None:
    from control.controllers.resolve import loop_of, resolve_design

    d = load_config_dict()
    d["loop"]["pose_source"] = "fluoroscopy"
    d.setdefault("safety", {})["pose_loss_ms"] = 200.0
    cfg = config_from_dict(d)
    r = direction_noise_rad(cfg.fluoroscopy, cfg.tip.magnet_length_m, cfg.tip.magnet_diameter_m)
    assert r != cfg.estimator.measurement_noise_rad
    assert loop_of(cfg).measurement_noise_rad == r
    assert resolve_design(cfg, "vessel").estimator.measurement_noise_rad == r
    d["loop"]["pose_source"] = "twin_pose"
    cams = config_from_dict(d)
    assert loop_of(cams).measurement_noise_rad == cams.estimator.measurement_noise_rad


def test_fluoroscopy_design_keeps_the_less_biased_filter() -> None:
    """With fluoroscopy the design does not choose constant velocity (resolve.FLUOROSCOPY_MODELS):
    at 60 ms its closed-loop estimate is further off the true angle than the chosen model's."""
    from control.controllers.design import design_attitude, estimate_bias, lifted
    from control.controllers.resolve import FLUOROSCOPY_MODELS, design_for, loop_of, plant_of

    d = load_config_dict()
    d["loop"]["pose_source"] = "fluoroscopy"
    d.setdefault("safety", {})["pose_loss_ms"] = 200.0
    cfg = config_from_dict(d)
    att = design_for(cfg, "vessel").attitude
    assert att.estimator_model in FLUOROSCOPY_MODELS and att.targets_met
    plant, loop = plant_of(cfg, "vessel"), loop_of(cfg)
    cv = design_attitude(plant, loop, 45.0, 6.0, ("constant_velocity",))
    bias = {m: estimate_bias(lifted(plant, loop, m), a.kp_nm_per_rad, a.kd_nms_per_rad)
            for m, a in ((att.estimator_model, att), ("constant_velocity", cv))}
    assert bias["constant_velocity"] > 1.2 * bias[att.estimator_model], bias


def test_angle_sweep_reports_no_bias_over_the_workspace() -> None:
    """The error-vs-angle table of docs/fluoroscopy.md: noise-free, every (α, β) comes back with
    signed per-axis errors ≪ 0.1° (a wrong angle convention would show 2 × the angle)."""
    grid = (-10.0, 0.0, 10.0)
    r = angle_sweep(FluoroscopyConfig(), grid, grid, noisy=False)
    assert np.nanmax(np.abs(r["alpha_deg"])) < 0.03 and np.nanmax(np.abs(r["beta_deg"])) < 0.03, r
    assert np.nanmax(r["position_mm"]) < 0.2 and not np.isnan(r["direction_rms_deg"]).any()
