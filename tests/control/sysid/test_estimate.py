"""BLA, σ_n and σ_nl: exact FRF of a known FIR plant, the formulas against a brute-force
evaluation, and the linear / nonlinear diagnosis on the paper's plants."""

from __future__ import annotations

import numpy as np
import pytest

from control.sysid.estimate import estimate_frf
from control.sysid.experiment import run_identification
from control.sysid.multisine import SysidConfig, excited_lines
from tests.control.sysid.plants import AIR, WATER, second_order_delay_plant


def test_noise_free_fir_plant_gives_its_exact_frf() -> None:
    cfg = SysidConfig(period_s=2.0, realisations=3, periods=4, transient_periods=1, amplitude_nm=1.0)
    h = np.array([0.0, 0.5, 0.3, -0.2, 0.1])            # impulse response, one-sample delay

    def plant(u: np.ndarray) -> np.ndarray:
        return np.convolve(u, h)[: u.size]

    u, y = run_identification(plant, cfg, progress=False)
    k = excited_lines(cfg)
    est = estimate_frf(u, y, k, cfg.dt_s)
    z = np.exp(-2j * np.pi * k / cfg.samples_per_period)
    g_true = sum(c * z**i for i, c in enumerate(h))
    np.testing.assert_allclose(est.g_bla, g_true, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.freq_hz, k / cfg.period_s)
    assert est.sigma_n.max() < 1e-12 and est.sigma_nl.max() < 1e-12


def test_variances_follow_the_documented_formulas() -> None:
    rng = np.random.default_rng(3)
    m, p, n = 5, 4, 64
    lines = np.array([1, 2, 5, 9])
    u = rng.standard_normal((m, 1, n)).repeat(p, axis=1)
    y = rng.standard_normal((m, p, n))
    est = estimate_frf(u, y, lines, 0.01)
    # Brute force, line by line, with explicit DFT sums and np.var(ddof=1).
    t = np.arange(n)
    for j, k in enumerate(lines):
        e = np.exp(-2j * np.pi * k * t / n)
        U = np.array([[np.sum(u[a, b] * e) for b in range(p)] for a in range(m)]).mean(axis=1)
        G = np.array([[np.sum(y[a, b] * e) / U[a] for b in range(p)] for a in range(m)])
        Gm = G.mean(axis=1)
        var_n = np.mean([np.var(G[a], ddof=1) for a in range(m)]) / (p * m)
        var_nl = np.var(Gm, ddof=1) / m
        np.testing.assert_allclose(est.g_periods[:, :, j], G, rtol=1e-10)
        assert est.g_bla[j] == pytest.approx(Gm.mean(), rel=1e-10)
        assert est.sigma_n[j] ** 2 == pytest.approx(var_n, rel=1e-10)
        assert est.sigma_nl[j] ** 2 == pytest.approx(var_nl, rel=1e-10)
        assert est.sigma_s[j] ** 2 == pytest.approx(max(m * (var_nl - var_n), 0.0), rel=1e-9, abs=1e-300)


@pytest.mark.parametrize("plant", [AIR, WATER], ids=["air", "water"])
def test_linear_plant_has_sigma_nl_close_to_sigma_n(plant: dict) -> None:
    cfg = SysidConfig()
    apply = second_order_delay_plant(**plant, dt_s=cfg.dt_s, noise_rad=1e-3, seed=7)
    u, y = run_identification(apply, cfg, progress=False)
    est = estimate_frf(u, y, excited_lines(cfg), cfg.dt_s)
    assert 0.7 < est.sigma_ratio_median < 1.5


def test_input_saturation_makes_sigma_nl_exceed_sigma_n() -> None:
    cfg = SysidConfig(realisations=6, periods=4, transient_periods=1)
    lim = 1.5 * cfg.amplitude_nm

    def saturate(u: np.ndarray) -> np.ndarray:
        return lim * np.tanh(u / lim)

    apply = second_order_delay_plant(**WATER, dt_s=cfg.dt_s, noise_rad=1e-4, seed=7, input_map=saturate)
    u, y = run_identification(apply, cfg, progress=False)
    est = estimate_frf(u, y, excited_lines(cfg), cfg.dt_s)
    assert est.sigma_ratio_median > 2.0


def test_cubic_input_nonlinearity_is_flagged() -> None:
    cfg = SysidConfig(realisations=6, periods=4, transient_periods=1)
    c = 0.3 / cfg.amplitude_nm**2                      # 30 % cubic term at 1 RMS

    def cubic(u: np.ndarray) -> np.ndarray:
        return u + c * u**3

    apply = second_order_delay_plant(**WATER, dt_s=cfg.dt_s, noise_rad=1e-4, seed=8, input_map=cubic)
    u, y = run_identification(apply, cfg, progress=False)
    assert estimate_frf(u, y, excited_lines(cfg), cfg.dt_s).sigma_ratio_median > 2.0


def test_bad_input_is_rejected() -> None:
    u = np.ones((3, 2, 16))
    with pytest.raises(ValueError, match="M, P, N"):
        estimate_frf(u, np.ones((3, 2, 15)), np.array([1]), 0.01)
    with pytest.raises(ValueError, match="2 realisations"):
        estimate_frf(u[:1], u[:1], np.array([1]), 0.01)
    with pytest.raises(ValueError, match="excited_lines"):
        estimate_frf(u, u, np.array([8]), 0.01)
    with pytest.raises(ValueError, match="no power"):
        estimate_frf(u, u, np.array([2]), 0.01)           # constant input: nothing on line 2
    y = u.copy()
    y[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        estimate_frf(u, y, np.array([1]), 0.01)
