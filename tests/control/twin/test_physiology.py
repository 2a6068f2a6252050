"""Physiological disturbances (control.twin.physiology) against independent oracles: the
spectrum of the motion (FFT lines at the configured rates and harmonics with the configured
amplitudes), the heart period under drift (cycle lengths from the waveform's zero crossings
against the configured heart-rate law), the flow torque's closed form, and the twin's tip
following a rotating vessel as the preset's second-order plant predicts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import Config, config_from_dict, deep_merge
from control.twin.physiology import PhysioClock, PhysiologyConfig, RhythmMotion, flow_torque_h, trajectory
from control.twin.system import TwinSystem

DT = 0.01


def _series(cfg: PhysiologyConfig, duration_s: float, seed: int = 0) -> tuple[np.ndarray, list]:
    t = np.arange(round(duration_s / DT)) * DT
    return t, trajectory(cfg, seed, t)


def _line(x: np.ndarray, t: np.ndarray, f_hz: float) -> float:
    """Amplitude of the line at ``f_hz`` (rectangular window over whole cycles)."""
    return float(abs(2.0 * np.mean(x * np.exp(-2j * np.pi * f_hz * t))))


def test_spectrum_has_the_configured_lines() -> None:
    cfg = PhysiologyConfig(enabled=True, hr_walk_bpm=0.0)   # 72 bpm, 15 /min, no drift
    t, s = _series(cfg, 20.0)                                # 24 heartbeats, 5 breaths
    z = np.array([x.vessel_translation_h_m[2] for x in s])
    fc, fr = 72 / 60, 15 / 60
    for k, a in enumerate(cfg.cardiac.harmonics, start=1):
        assert _line(z, t, k * fc) == pytest.approx(1e-3 * cfg.cardiac.vessel_translation_mm * a, rel=2e-3)
    for k, a in enumerate(cfg.respiratory.harmonics, start=1):
        assert _line(z, t, k * fr) == pytest.approx(1e-3 * cfg.respiratory.vessel_translation_mm * a, rel=2e-3)
    spec = np.abs(np.fft.rfft(z)) * 2 / z.size
    f = np.fft.rfftfreq(z.size, DT)
    lines = {round(k * fc, 3) for k in range(1, 4)} | {round(k * fr, 3) for k in range(1, 3)}
    others = [a for fi, a in zip(f, spec, strict=True) if round(fi, 3) not in lines]
    assert max(others) < 1e-3 * spec.max()                    # nothing else in the spectrum
    rot = np.array([np.linalg.norm(x.vessel_rotation_h_rad) for x in s]) * np.sign(
        [x.vessel_rotation_h_rad[0] for x in s])
    assert _line(rot, t, fc) == pytest.approx(math.radians(cfg.cardiac.vessel_rotation_deg), rel=2e-3)
    flow = np.array([x.flow_m_s for x in s])
    assert flow.mean() == pytest.approx(cfg.flow_mean_m_s, rel=1e-3)
    assert (flow.max() - flow.min()) / flow.mean() == pytest.approx(cfg.flow_pulsatility_index, rel=0.01)


def _cycle_lengths(cfg: PhysiologyConfig, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Heart cycles measured on a fundamental-only waveform: upward zero crossings (linear
    interpolation) → (cycle mid-times, lengths)."""
    one = cfg.model_copy(update={"cardiac": RhythmMotion(vessel_translation_mm=1.0), "respiratory": RhythmMotion()})
    t = np.arange(round(duration_s / 1e-3)) * 1e-3
    x = np.array([s.vessel_translation_h_m[2] for s in trajectory(one, 0, t)])
    i = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    tc = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
    return 0.5 * (tc[1:] + tc[:-1]), np.diff(tc)


def test_heart_rate_ramp_changes_the_period_as_configured() -> None:
    cfg = PhysiologyConfig(enabled=True, hr_walk_bpm=0.0, hr_ramp_bpm_per_min=18.0)   # 72 → 90 bpm in 60 s
    mid, length = _cycle_lengths(cfg, 60.0)
    # a cycle of a linearly rising rate lasts 1 / (its mean rate) to first order: 60 / HR(mid)
    expected = 60.0 / (72.0 + 18.0 * mid / 60.0)
    assert np.max(np.abs(length / expected - 1.0)) < 2e-3
    assert length[0] == pytest.approx(60 / 72, rel=0.01) and length[-1] == pytest.approx(60 / 90, rel=0.01)


def test_sinusoidal_hrv_modulates_the_period_as_configured() -> None:
    cfg = PhysiologyConfig(enabled=True, hr_walk_bpm=0.0, hrv_amplitude_bpm=6.0, hrv_period_s=10.0)
    mid, length = _cycle_lengths(cfg, 40.0)
    expected = 60.0 / (72.0 + 6.0 * np.sin(2 * np.pi * mid / 10.0))
    assert np.max(np.abs(length / expected - 1.0)) < 5e-3
    assert 60 / length.min() == pytest.approx(78.0, abs=0.5) and 60 / length.max() == pytest.approx(66.0, abs=0.5)


def test_heart_rate_walk_has_the_configured_spread_and_is_seeded() -> None:
    cfg = PhysiologyConfig(enabled=True, hr_walk_bpm=3.0, hr_walk_correlation_s=2.0)
    t = np.arange(0, 600.0, 0.1)
    hr = np.array([s.heart_rate_bpm for s in trajectory(cfg, 5, t)])
    assert np.std(hr) == pytest.approx(3.0, rel=0.15)          # 300 correlation times
    assert np.mean(hr) == pytest.approx(72.0, abs=0.6)
    again = np.array([s.heart_rate_bpm for s in trajectory(cfg, 5, t[:100])])
    assert np.array_equal(again, hr[:100])
    clk = PhysioClock(cfg, 5)
    clk.sample(5.0)
    with pytest.raises(ValueError):
        clk.sample(0.0)                                         # time never runs backwards


def test_flow_torque_closed_form() -> None:
    psi = math.radians(7.0)
    n = np.array([math.sin(psi), 0.0, math.cos(psi)])          # tip 7 deg off the flow (+z)
    tau = flow_torque_h(n, np.array([0.0, 0.0, 1.0]), 0.5, 0.012, 6e-4, 9e-3, 1060.0, 1.2)
    # |F| = ½ ρ C_d d L (v sin ψ)², perpendicular to n, in the n–t plane; τ = ℓ n × F pulls n to t
    f = 0.5 * 1060 * 1.2 * 6e-4 * 9e-3 * (0.5 * math.sin(psi)) ** 2
    assert np.linalg.norm(tau) == pytest.approx(0.012 * f, rel=1e-12)
    assert tau[1] < 0 and abs(tau[0]) < 1e-20 and abs(tau[2]) < 1e-20   # −y: turns n towards +z
    aligned = flow_torque_h(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), 0.5, 0.012, 6e-4, 9e-3, 1060, 1.2)
    assert np.allclose(aligned, 0.0)


def test_config_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        PhysiologyConfig(heart_rate_bpm=500)
    with pytest.raises(ValueError, match="rrv_amplitude_per_min"):
        PhysiologyConfig(respiration_per_min=6.0, rrv_amplitude_per_min=6.0)   # the rate would reach 0
    with pytest.raises(ValueError):
        RhythmMotion(harmonics=[0.5, 1.0])                      # the fundamental's weight is 1
    with pytest.raises(ValueError):
        RhythmMotion(vessel_rotation_axis_h=(0.0, 0.0, 0.0))
    assert RhythmMotion(vessel_rotation_axis_h=(0.0, 2.0, 0.0)).vessel_rotation_axis_h == (0.0, 1.0, 0.0)


def _ideal_with(ideal_config: Config, physio: dict) -> Config:
    data = ideal_config.model_dump(mode="json")
    return config_from_dict(deep_merge(data, {"twin": {"physiology": physio}}))


def test_twin_tip_follows_the_rotating_vessel_like_the_plant(ideal_config: Config) -> None:
    """No currents: the rest direction turns by θ(t) about e_Hy, so α is θ through the preset's
    ω0² / (s² + 2Dω0 s + ω0²) (no delay: no command in the path), line by line."""
    still = {"enabled": True, "hr_walk_bpm": 0.0, "flow_mean_m_s": 0.0,
             "respiratory": {"vessel_translation_mm": 0.0, "vessel_rotation_deg": 0.0, "holder_translation_mm": 0.0},
             "cardiac": {"vessel_translation_mm": 0.0, "vessel_rotation_deg": 0.5, "vessel_rotation_axis_h": [0, 1, 0],
                         "harmonics": [1.0, 0.5, 0.25], "holder_translation_mm": 0.0}}
    moving = TwinSystem(_ideal_with(ideal_config, still), seed=0, preset="water")
    base = TwinSystem(ideal_config, seed=0, preset="water")
    t = np.arange(round(30.0 / DT)) * DT
    a = np.empty(t.size)
    for k, tk in enumerate(t):
        moving.sync(tk)
        base.sync(tk)
        a[k] = moving.true_tip_angles_rad()[0] - base.true_tip_angles_rad()[0]
    p = moving.preset
    keep = t >= 10.0                                             # transient (D = 0.4 at 2.9 Hz) gone
    for k, rel in ((1, 1.0), (2, 0.5), (3, 0.25)):
        f = 1.2 * k
        r = f / p.f0_hz
        gain = 1.0 / abs(1 - r * r + 2j * p.damping * r)
        assert _line(a[keep], t[keep], f) == pytest.approx(math.radians(0.5) * rel * gain, rel=0.03)


def test_twin_moves_the_holder_and_is_unchanged_when_off(config: Config) -> None:
    on = config_from_dict(deep_merge(config.model_dump(mode="json"), {"twin": {"physiology": {
        "enabled": True, "hr_walk_bpm": 0.0,
        "respiratory": {"holder_translation_mm": 2.0, "harmonics": [1.0]}}}}))
    twin = TwinSystem(on, seed=0)
    off = TwinSystem(config, seed=0)
    t = np.arange(0, 8.0, 0.05)
    z = []
    for tk in t:
        twin.sync(tk)
        off.sync(tk)
        z.append(twin.markers_w()[0, 2] - off.markers_w()[0, 2])
    assert _line(np.array(z), t, 0.25) == pytest.approx(2e-3, rel=0.02)
    assert off.physio_now is None and off.world_from_holder is off.world_from_holder


def test_respiratory_rate_variability_phase_is_the_integral_of_the_rate() -> None:
    """15 ± 3 /min over 30 s: the twin's respiratory phase against the trapezoid integral of the
    configured rate, and the breathing periods it makes (12–18 /min)."""
    from control.twin.physiology import respiratory_period_s

    cfg = PhysiologyConfig(enabled=True, hr_walk_bpm=0.0, rrv_amplitude_per_min=3.0, rrv_period_s=30.0)
    t = np.arange(0.0, 90.0, 0.01)
    phase = np.array([s.respiratory_phase for s in trajectory(cfg, 0, t)])
    rate_hz = (15.0 + 3.0 * np.sin(2 * np.pi * t / 30.0)) / 60.0
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (rate_hz[1:] + rate_hz[:-1]) * 0.01)])
    assert np.max(np.abs(phase - integral)) < 1e-6
    periods = np.array([respiratory_period_s(float(x), cfg) for x in t])
    assert periods.min() == pytest.approx(60 / 18, rel=1e-3) and periods.max() == pytest.approx(60 / 12, rel=1e-3)
    still = PhysiologyConfig(enabled=True, hr_walk_bpm=0.0)
    assert trajectory(still, 0, np.array([40.0]))[0].respiratory_phase == pytest.approx(10.0, rel=1e-12)
