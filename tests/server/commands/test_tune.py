"""``emns tune``: gains from a params.json, the overlay it writes, and its refusals."""

from __future__ import annotations

import json

import pytest
import yaml

from control.config import load_config
from control.controllers.design import Loop, Plant, design_controller
from control.controllers.resolve import resolve_design
from server.cli import main

WATER = {"env": "water", "K_rad_per_nm": 8.3e5, "K_rad_per_nm_se": 1.0e4, "f0_hz": 2.9, "f0_hz_se": 0.02,
         "damping": 0.40, "damping_se": 0.01, "delay_s": 0.015, "delay_s_se": 0.0005, "sigma_ratio_median": 1.1}


# the pose latency emns tune takes from the configured plant of the same environment
WATER_POSE_LATENCY_S = load_config().controllers.plants["water"].pose_latency_s


def _params(tmp_path, **over):
    p = tmp_path / "params.json"
    p.write_text(json.dumps({**WATER, **over}))
    return p


def test_tune_prints_the_design_and_writes_an_overlay(tmp_path, capsys):
    out = tmp_path / "overlay.yaml"
    assert main(["tune", "--params", str(_params(tmp_path)), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    want = design_controller(Plant(8.3e5, 2.9, 0.40, 0.015, WATER_POSE_LATENCY_S), Loop(pose_rate_hz=100.0))
    assert f"k_p = {want.attitude.kp_nm_per_rad:.4g}" in text
    assert "gain margin" in text and "closed-loop bandwidth" in text
    overlay = yaml.safe_load(out.read_text())
    assert overlay["controllers"]["plant"] == "water"
    cfg = resolve_design(load_config([out]), "vessel")      # the overlay's plant wins over the preset
    assert cfg.controllers.attitude.kp_nm_per_rad == pytest.approx(want.attitude.kp_nm_per_rad, rel=1e-3)
    assert cfg.controllers.repetitive.window == want.repetitive.window
    # the integral term, with the margins of the loop that has it
    assert want.integral is not None
    assert f"k_i = {want.integral.ki_nm_per_rad_s:.4g} N m/(rad s)" in text and "static error decays with 1 s" in text
    assert overlay["controllers"]["integral"]["ki_nm_per_rad_s"] == pytest.approx(want.integral.ki_nm_per_rad_s,
                                                                                   rel=1e-3)
    assert cfg.controllers.integral.ki_nm_per_rad_s == pytest.approx(want.integral.ki_nm_per_rad_s, rel=1e-3)
    assert f"gain margin {want.attitude.gain_margin_db:.2f} dB" in text


def test_tune_at_15hz_designs_for_the_slower_pose(tmp_path, capsys):
    assert main(["tune", "--params", str(_params(tmp_path)), "--pose-rate-hz", "15"]) == 0
    text = capsys.readouterr().out
    want = design_controller(Plant(8.3e5, 2.9, 0.40, 0.015, WATER_POSE_LATENCY_S), Loop(pose_rate_hz=15.0))
    assert "pose 15 Hz" in text and f"k_p = {want.attitude.kp_nm_per_rad:.4g}" in text


def test_tune_refuses_a_poor_fit(tmp_path, capsys):
    out = tmp_path / "overlay.yaml"
    assert main(["tune", "--params", str(_params(tmp_path, f0_hz_se=1.0)), "--out", str(out)]) == 3
    assert "poor fit: f0_hz" in capsys.readouterr().err
    assert not out.exists()


def test_tune_rejects_an_unreadable_params_file(tmp_path, capsys):
    p = tmp_path / "params.json"
    p.write_text(json.dumps({"K_rad_per_nm": 1.0}))
    assert main(["tune", "--params", str(p)]) == 2
    assert "cannot read the plant" in capsys.readouterr().err
