"""The rhythm phase tracker (control.controllers.phase_tracker) against independent oracles:
scipy's Butterworth designs for its filters, and signals whose phase is known in closed form
(a constant-rate sinusoid; a breath whose rate drifts sinusoidally, with a harmonic, a cardiac
rhythm and noise on it).  And the test that fails on the window estimate: on the drifting
breath the learner's phase from the 20 s window and the phase-locked loop slips by a fifth of
a cycle, the tracked one stays within a few hundredths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from control.controllers.adaptive_repetitive import RhythmChannel
from control.controllers.config import RespiratoryConfig
from control.controllers.phase_tracker import (
    PhaseTracker,
    band_sections,
    group_delay_s,
    highpass2_section,
    lowpass_sections,
    sections_response,
)

DT = 0.01
RESP = RespiratoryConfig().estimate          # breathing: 2.5–7.5 s
AXIS = np.array([0.6, -0.3, 0.74])           # a rigid motion along one axis (signs mixed)
RR, RRV, RRV_PERIOD = 15.0, 2.0, 30.0         # breaths/min, ± /min, s (config/trials/physio_breathing_drift.yaml)


def _breath_phase(t: np.ndarray) -> np.ndarray:
    """∫ (RR + RRV sin(2π t / P)) / 60 dt, cycles (closed form)."""
    return (RR * t + RRV * RRV_PERIOD * (1.0 - np.cos(2.0 * np.pi * t / RRV_PERIOD)) / (2.0 * np.pi)) / 60.0


def _breath_rate_hz(t: np.ndarray) -> np.ndarray:
    return (RR + RRV * np.sin(2.0 * np.pi * t / RRV_PERIOD)) / 60.0


def _drifting_breath(duration_s: float, seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, phase cycles, signal (N, 3) m): 1 mm breath with a second harmonic 0.2 at 90°, a 72 bpm
    heartbeat of 0.2 mm with two harmonics, 30 µm white noise per channel."""
    t = np.arange(round(duration_s / DT)) * DT
    ph = _breath_phase(t)
    s = np.sin(2 * np.pi * ph) + 0.2 * np.sin(4 * np.pi * ph + math.pi / 2)
    c = 0.2 * (np.sin(2 * np.pi * 1.2 * t) + 0.5 * np.sin(4 * np.pi * 1.2 * t - 0.7))
    rng = np.random.default_rng(seed)
    x = 1e-3 * (s + c)[:, None] * AXIS[None, :] + 30e-6 * rng.standard_normal((t.size, 3))
    return t, ph, x


def _non_periodic(err: np.ndarray, phase: np.ndarray, harmonics: int = 4) -> np.ndarray:
    """``err`` less its least-squares fit by a constant and the first harmonics of ``phase``: the
    part of a phase error that is not a fixed function of the true phase."""
    cols = [np.ones_like(phase)] + [f(2 * np.pi * k * phase) for k in range(1, harmonics + 1) for f in (np.cos, np.sin)]
    a = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(a, err, rcond=None)
    return err - a @ coef


def test_filters_are_scipys_butterworth_designs() -> None:
    f = np.geomspace(0.01, 45.0, 400)
    for mine, (order, fc, kind) in ((lowpass_sections(0.5, DT), (4, 0.5, "lowpass")),
                                    (highpass2_section(0.067, DT), (2, 0.067, "highpass"))):
        sos = signal.butter(order, fc, kind, fs=1.0 / DT, output="sos")
        _, h = signal.sosfreqz(sos, worN=f, fs=1.0 / DT)
        assert np.allclose(sections_response(mine, f, DT), h, rtol=1e-7, atol=1e-10)
    band = band_sections(0.067, 0.5, DT)
    sos = np.vstack([signal.butter(2, 0.067, "highpass", fs=1 / DT, output="sos"),
                     signal.butter(4, 0.5, "lowpass", fs=1 / DT, output="sos")])
    w, h = signal.sosfreqz(sos, worN=np.array([0.2, 0.25, 0.3]), fs=1.0 / DT)
    gd = -np.gradient(np.unwrap(np.angle(h)), 2 * np.pi * w)
    assert group_delay_s(band, 0.25, DT) == pytest.approx(gd[1], rel=0.02)
    with pytest.raises(ValueError, match="band edges"):
        band_sections(0.5, 0.2, DT)


def test_phase_and_period_of_a_constant_rate_sinusoid() -> None:
    f0 = 0.27
    t = np.arange(round(70.0 / DT)) * DT
    ph = f0 * t + 0.13
    x = 1e-3 * np.cos(2 * np.pi * ph)[:, None] * AXIS[None, :]
    tr = PhaseTracker(DT, RESP.period_min_s, RESP.period_max_s, 3)
    got = np.empty(t.size)
    for i in range(t.size):
        tr.push(x[i])
        got[i] = tr.phase
    # the start (filters from rest, the frequency seeded at 4.3 s) rings down slowly (≈ 0.75 a
    # cycle: a phase error moves the last cycle's period, which moves ∠H(f̂)): 0.003 at 40 s
    keep = t >= 50.0
    err = got[keep] - ph[keep]
    assert np.ptp(err) < 2e-3                       # cycles: the phase is the signal's, less a constant
    assert tr.cycle_period_s == pytest.approx(1.0 / f0, rel=2e-3)
    assert tr.period_s == pytest.approx(1.0 / f0, rel=2e-3)


def test_drifting_breath_phase_and_period_against_the_closed_form() -> None:
    """15 ± 2 /min over 30 s: the tracked phase's error that is not a fixed function of the true
    phase stays below 0.04 cycle (the window estimate's learner slips 0.2–0.3 cycle, below); the
    last cycle's period is the closed form's ``t − φ⁻¹(φ(t) − 1)`` within 2 % (median) and within
    twice that phase bound (8 %: the phase errors at both ends of the cycle); the extrapolated
    period is the instantaneous ``1 / f(t)`` within 4 % (median)."""
    t, ph, x = _drifting_breath(90.0)
    tr = PhaseTracker(DT, RESP.period_min_s, RESP.period_max_s, 3)
    got, cyc, per = (np.full(t.size, np.nan) for _ in range(3))
    for i in range(t.size):
        tr.push(x[i])
        got[i] = tr.phase
        cyc[i] = tr.cycle_period_s or np.nan
        per[i] = tr.period_s or np.nan
    keep = t >= 20.0
    rest = _non_periodic(got[keep] - ph[keep], ph[keep])
    assert np.abs(rest).max() < 0.04, np.abs(rest).max()
    cycle_true = t[keep] - np.interp(ph[keep] - 1.0, ph, t)       # the phase is monotone: invert it
    rel = np.abs(cyc[keep] / cycle_true - 1.0)
    assert np.median(rel) < 0.02 and rel.max() < 0.08, (np.median(rel), rel.max())
    assert np.median(np.abs(per[keep] * _breath_rate_hz(t[keep]) - 1.0)) < 0.04


def _learner_phase(tracked: bool, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The respiratory channel's learner phase (cycles, unwrapped; NaN before it is made) fed
    with the signal, learning nothing."""
    ch = RhythmChannel(RESP, DT, 3, 0.01, 21, 2, tracked=tracked)
    out = np.full(t.size, np.nan)
    for i in range(t.size):
        ch.correction(np.zeros(2), 0.0, True)
        ch.push(x[i])
        if ch.learner is not None:
            out[i] = ch.learner.cycle_index + ch.learner.phase
    return out


@pytest.mark.parametrize("tracked", [False, True])
def test_learner_phase_follows_a_drifting_breath_only_when_tracked(tracked: bool) -> None:
    """What the learner's memory is indexed by, against the closed-form phase (30–90 s): the
    window estimate (mean over 20 s, 10 s behind) with the phase-locked loop slips by more than
    0.1 cycle (non-periodic part); the tracked phase stays within 0.03."""
    t, ph, x = _drifting_breath(90.0)
    got = _learner_phase(tracked, t, x)
    keep = t >= 30.0
    assert np.all(np.isfinite(got[keep]))            # locked and learning
    rest = np.abs(_non_periodic(got[keep] - ph[keep], ph[keep]))
    if tracked:
        assert rest.max() < 0.03, rest.max()
    else:
        assert rest.max() > 0.1, rest.max()
