"""Identification on the batch twin: the air and water presets are recovered within 10 %
(the twin's tip dynamics, amplifiers, delays and allocation path in the loop)."""

from __future__ import annotations

import pytest

from control.sysid.experiment import identify, run_identification
from control.sysid.multisine import SysidConfig
from control.trials import make_sysid_plant

PAPER = {"air": (9.8e5, 4.8, 0.035, 0.048), "water": (8.3e5, 2.9, 0.40, 0.015)}


@pytest.mark.parametrize("env", ["water", "air"])
def test_twin_presets_are_recovered(config, env: str) -> None:
    s = SysidConfig(period_s=5.0, realisations=4, periods=6, transient_periods=2, axis="beta", seed=3,
                    amplitude_nm=config.sysid.amplitude_nm)
    plant = make_sysid_plant(config, env, "beta", seed=1)
    u, y = run_identification(plant, s, progress=False)
    est, fit = identify(u, y, s)
    k, f0, d, td = PAPER[env]
    assert fit.k_rad_per_nm == pytest.approx(k, rel=0.10)
    assert fit.f0_hz == pytest.approx(f0, rel=0.10)
    assert fit.damping == pytest.approx(d, rel=0.10)
    assert fit.delay_s == pytest.approx(td, rel=0.10, abs=0.002)
    assert est.sigma_ratio_median < 2.0  # the twin is linear at this amplitude
