"""Model fit: closed-form bandwidth, exact recovery on model data, calibrated standard errors,
recovery of the paper's plants through the ZOH, seed invariance."""

from __future__ import annotations

import numpy as np
import pytest

from control.sysid.estimate import FrfEstimate
from control.sysid.experiment import identify, run_identification
from control.sysid.fit import bandwidth_hz, fit_model, model_frf, zoh_corrected_delay_s
from control.sysid.multisine import SysidConfig
from tests.control.sysid.plants import AIR, WATER, second_order_delay_plant


def _closed_form_bandwidth(f0: float, d: float) -> float:
    a = 1.0 - 2.0 * d * d
    return f0 * np.sqrt(a + np.sqrt(a * a + 1.0))


@pytest.mark.parametrize("d", [0.01, 0.035, 0.4, 0.7071, 1.0, 2.5])
def test_bandwidth_matches_the_closed_form(d: float) -> None:
    assert bandwidth_hz(3.0, d) == pytest.approx(_closed_form_bandwidth(3.0, d), rel=1e-9)
    bw = bandwidth_hz(3.0, d)
    assert abs(model_frf(np.array([bw]), 7.0, 3.0, d, 0.05)[0]) == pytest.approx(7.0 / np.sqrt(2), rel=1e-9)


def test_water_bandwidth_is_the_papers_4_hz() -> None:
    assert bandwidth_hz(WATER["f0_hz"], WATER["damping"]) == pytest.approx(4.0, abs=0.05)


def _synthetic(g: np.ndarray, freq: np.ndarray, sigma: np.ndarray) -> FrfEstimate:
    m = 10
    return FrfEstimate(freq_hz=freq, lines=np.arange(1, freq.size + 1), g_bla=g, sigma_n=sigma,
                       sigma_nl=sigma, sigma_s=np.zeros_like(sigma), g_realisations=np.tile(g, (m, 1)),
                       g_periods=np.tile(g, (m, 6, 1)),
                       u_lines=np.ones((m, freq.size), complex), n_realisations=m, n_periods=6)


@pytest.mark.parametrize("true", [(9.8e5, 4.8, 0.035, 0.048), (8.3e5, 2.9, 0.40, 0.015),
                                  (-5e5, 1.3, 1.2, 0.1)])
def test_exact_model_data_is_recovered(true: tuple[float, float, float, float]) -> None:
    freq = np.arange(1, 101) * 0.1
    est = _synthetic(model_frf(freq, *true), freq, np.full(freq.size, 1.0))
    fit = fit_model(est)
    np.testing.assert_allclose([fit.k_rad_per_nm, fit.f0_hz, fit.damping, fit.delay_s], true, rtol=1e-6)
    assert fit.bandwidth_hz == pytest.approx(_closed_form_bandwidth(true[1], true[2]), rel=1e-6)


def test_standard_errors_match_the_monte_carlo_spread() -> None:
    rng = np.random.default_rng(11)
    freq = np.arange(1, 101) * 0.1
    true = (8.3e5, 2.9, 0.40, 0.015)
    g0 = model_frf(freq, *true)
    sigma = np.full(freq.size, 0.02 * np.abs(g0).mean())
    est_params, ses = [], []
    for _ in range(40):
        noise = sigma * (rng.standard_normal(freq.size) + 1j * rng.standard_normal(freq.size)) / np.sqrt(2)
        fit = fit_model(_synthetic(g0 + noise, freq, sigma))
        est_params.append([fit.k_rad_per_nm, fit.f0_hz, fit.damping, fit.delay_s])
        ses.append([fit.k_rad_per_nm_se, fit.f0_hz_se, fit.damping_se, fit.delay_s_se])
    spread = np.std(est_params, axis=0, ddof=1)
    ratio = spread / np.mean(ses, axis=0)
    assert np.all((ratio > 0.65) & (ratio < 1.5)), ratio
    np.testing.assert_allclose(np.mean(est_params, axis=0), true, rtol=2e-3)


@pytest.mark.parametrize("name,plant", [("air", AIR), ("water", WATER)])
def test_paper_plants_are_recovered_through_the_zoh(name: str, plant: dict) -> None:
    cfg = SysidConfig()                                  # the paper's 10 × 10 periods, drop 4
    apply = second_order_delay_plant(**plant, dt_s=cfg.dt_s, noise_rad=1e-3, seed=5)
    u, y = run_identification(apply, cfg, progress=False)
    est, fit = identify(u, y, cfg)
    assert fit.k_rad_per_nm == pytest.approx(plant["k"], rel=0.05)
    assert fit.f0_hz == pytest.approx(plant["f0_hz"], rel=0.05)
    assert fit.damping == pytest.approx(plant["damping"], rel=0.05)
    # The fitted effective delay includes the ZOH's half sample; corrected it is the plant's.
    assert fit.delay_s == pytest.approx(plant["delay_s"] + cfg.dt_s / 2, rel=0.05)
    assert zoh_corrected_delay_s(fit.delay_s, cfg.dt_s) == pytest.approx(plant["delay_s"], rel=0.05)
    assert fit.bandwidth_hz == pytest.approx(bandwidth_hz(plant["f0_hz"], plant["damping"]), rel=0.05)
    assert est.sigma_ratio_median < 1.5


def test_fit_is_invariant_to_the_excitation_seed() -> None:
    fits = []
    for seed in (0, 1):
        cfg = SysidConfig(seed=seed)
        apply = second_order_delay_plant(**WATER, dt_s=cfg.dt_s, noise_rad=2e-3, seed=100 + seed)
        fits.append(identify(*run_identification(apply, cfg, progress=False), cfg)[1])
    a, b = fits
    for name in ("k_rad_per_nm", "f0_hz", "damping", "delay_s", "bandwidth_hz"):
        diff = abs(getattr(a, name) - getattr(b, name))
        comb = np.hypot(getattr(a, name + "_se"), getattr(b, name + "_se"))
        assert comb > 0 and diff < 3.0 * comb, (name, diff, comb)


def test_too_few_lines_is_an_error() -> None:
    freq = np.array([0.1, 0.2])
    with pytest.raises(ValueError, match="3 lines"):
        fit_model(_synthetic(model_frf(freq, 1.0, 1.0, 0.5, 0.0), freq, np.ones(2)))
