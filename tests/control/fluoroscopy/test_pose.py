"""Fluoroscopy pose: registration recovers the C-arm placement, the reconstruction recovers known
poses at the default dose (position ≤ 0.3 mm, direction ≤ 0.5°), accuracy falls with dose, and the
pose source delivers on the frame grid after its latency; the config refuses a pose-loss limit
shorter than the pose's own age."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import ConfigError, config_from_dict, load_config_dict
from control.fluoroscopy.accuracy import pose_errors
from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, perturbed_placement
from control.fluoroscopy.reconstruct import register_from_exposure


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
