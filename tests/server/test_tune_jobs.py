"""The refusal rules of a run's proposal (``server.tune_jobs``) on made-up responses: a static gain
that is not positive and a response buried in noise are refused, a clean one is not."""

from __future__ import annotations

import numpy as np

from server.tune_jobs import MIN_SNR, response_problems

F = np.arange(1.0, 26.0)
G = 4e4 / (1 + 1j * F / 12.0)


def _frf(g: np.ndarray, sigma: np.ndarray) -> dict[str, list[float]]:
    return {"g_re": g.real.tolist(), "g_im": g.imag.tolist(), "sigma_nl": sigma.tolist()}


def test_a_clean_response_passes() -> None:
    assert response_problems({"K_rad_per_nm": 4e4}, _frf(G, np.abs(G) / (2 * MIN_SNR))) == []


def test_a_negative_gain_and_a_noisy_response_are_refused() -> None:
    (p,) = response_problems({"K_rad_per_nm": -5e4}, _frf(G, np.abs(G) / (2 * MIN_SNR)))
    assert "is not positive" in p
    (p,) = response_problems({"K_rad_per_nm": 4e4}, _frf(G, np.abs(G) / (0.5 * MIN_SNR)))
    assert "mostly noise" in p and "5" in p
