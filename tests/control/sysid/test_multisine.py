"""Multisine excitation: line placement, flat amplitude spectrum, RMS, crest factor."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from control.sysid.multisine import (
    SysidConfig,
    crest_factor,
    excited_lines,
    multisine_period,
    multisine_realisations,
)


def test_crest_factor_single_sine_is_sqrt2() -> None:
    n = 1000
    u = multisine_period(n, np.array([7]), np.array([0.0]), rms=1.0)
    np.testing.assert_allclose(u, np.sqrt(2.0) * np.cos(2 * np.pi * 7 * np.arange(n) / n), atol=1e-12)
    assert crest_factor(u) == pytest.approx(np.sqrt(2.0), rel=1e-12)


def test_crest_factor_closed_forms() -> None:
    n = 400
    t = np.arange(n) / n
    # Two in-phase equal cosines: peak 2, RMS 1 → 2.  A square wave: 1.  Offset is removed.
    assert crest_factor(np.cos(2 * np.pi * 3 * t) + np.cos(2 * np.pi * 5 * t)) == pytest.approx(2.0)
    assert crest_factor(5.0 + np.sign(np.sin(2 * np.pi * 4 * t + 0.1))) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="constant"):
        crest_factor(np.ones(10))


def test_default_lines_match_the_paper_band() -> None:
    cfg = SysidConfig()
    k = excited_lines(cfg)
    assert cfg.samples_per_period == 1000 and cfg.kept_periods == 6
    np.testing.assert_array_equal(k, np.arange(1, 101))          # 0.1 … 10 Hz, every line
    np.testing.assert_array_equal(excited_lines(SysidConfig(line_spacing=3, f_min_hz=1.0)),
                                  np.arange(12, 101, 3))


def test_realisations_have_equal_flat_amplitudes_random_phases_and_the_rms() -> None:
    cfg = SysidConfig(amplitude_nm=2e-8, realisations=4, line_spacing=2)
    u = multisine_realisations(cfg)
    assert u.shape == (4, 1000)
    np.testing.assert_allclose(np.sqrt(np.mean(u**2, axis=1)), 2e-8, rtol=1e-12)
    spec = np.abs(np.fft.rfft(u, axis=1)) * 2 / 1000
    k = excited_lines(cfg)
    np.testing.assert_allclose(spec[:, k], 2e-8 * np.sqrt(2 / k.size), rtol=1e-9)
    off = np.setdiff1d(np.arange(spec.shape[1]), k)
    assert spec[:, off].max() < 1e-12 * spec[:, k].max()
    phases = np.angle(np.fft.rfft(u, axis=1)[:, k])
    assert np.all(np.abs(np.diff(phases, axis=0)) > 0)            # independent per realisation
    np.testing.assert_array_equal(u, multisine_realisations(cfg))   # seeded, deterministic
    assert not np.allclose(u, multisine_realisations(cfg.model_copy(update={"seed": 1})))


@pytest.mark.parametrize("bad", [
    {"period_s": 10.005},                # not an integer number of samples
    {"f_max_hz": 50.0},                  # Nyquist
    {"periods": 5, "transient_periods": 4},
    {"f_min_hz": 10.0},
    {"realisations": 1},
    {"amplitude_nm": 0.0},
    {"amplitude": 1e-8},                 # unknown key
    {"period_s": 1.0, "f_max_hz": 0.5},  # no line in (0, 0.5] at 1 Hz resolution
])
def test_bad_configs_are_rejected(bad: dict) -> None:
    with pytest.raises(ValidationError):
        SysidConfig(**bad)


def test_multisine_period_rejects_bad_lines() -> None:
    with pytest.raises(ValueError, match="lines"):
        multisine_period(100, np.array([0, 3]), np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="lines"):
        multisine_period(100, np.array([50]), np.zeros(1), 1.0)
    with pytest.raises(ValueError, match="phases"):
        multisine_period(100, np.array([3, 4]), np.zeros(3), 1.0)
