"""Best linear approximation and its noise / nonlinear-distortion levels from periodic data.

The robust method of Pintelon & Schoukens, *System Identification: A Frequency Domain
Approach*, 2nd ed. (2012), Sec. 4.3.1 (paper Sec. "Identification of the Guidewire Dynamics").
With M realisations of a random-phase multisine, P kept (steady-state) periods each, and the
DFT ``X^[m,p](k)`` of period p of realisation m at the excited lines k:

    U^[m]        = mean_p U^[m,p]                           (known, periodic excitation)
    G^[m,p]      = Y^[m,p] / U^[m]
    Ĝ^[m]        = mean_p G^[m,p]
    σ̂²_G^[m]     = Σ_p |G^[m,p] − Ĝ^[m]|² / (P (P − 1))     (noise variance of Ĝ^[m])
    Ĝ_BLA        = mean_m Ĝ^[m]
    σ̂²_n         = Σ_m σ̂²_G^[m] / M²  = mean_m var_p(G^[m,p]) / (P M)
                                                             (stochastic noise on Ĝ_BLA)
    σ̂²_nl        = Σ_m |Ĝ^[m] − Ĝ_BLA|² / (M (M − 1)) = var_m(Ĝ^[m]) / M
                                                             (total: noise + nonlinear distortion)
    σ̂²_s         = M (σ̂²_nl − σ̂²_n)                          (stochastic nonlinear distortion
                                                              of one realisation, ≥ 0)

(var with the unbiased 1/(n − 1) normalisation.)  For a linear time-invariant plant both
``σ̂_n`` and ``σ̂_nl`` estimate the same quantity and their ratio is ≈ 1; ``σ̂_nl ≫ σ̂_n``
flags nonlinear distortion (the realisations see different nonlinear contributions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrfEstimate:
    """The frequency response at the excited lines (F of them); G in output/input units
    (rad/(N m) for torque → angle).  σ's are standard deviations of the complex estimate
    (E|Ĝ − G|² = σ²)."""

    freq_hz: np.ndarray          # (F,)
    lines: np.ndarray            # (F,) DFT line indices of one period
    g_bla: np.ndarray            # (F,) complex, Ĝ_BLA
    sigma_n: np.ndarray          # (F,) σ̂_n, stochastic noise on Ĝ_BLA
    sigma_nl: np.ndarray         # (F,) σ̂_nl, total (noise + nonlinear distortion) on Ĝ_BLA
    sigma_s: np.ndarray          # (F,) σ̂_s, nonlinear distortion of one realisation's FRF
    g_realisations: np.ndarray   # (M, F) complex, Ĝ^[m]
    g_periods: np.ndarray        # (M, P, F) complex, G^[m,p]
    u_lines: np.ndarray          # (M, F) complex, U^[m] (DFT, scaled to sine amplitudes)
    n_realisations: int
    n_periods: int

    @property
    def sigma_ratio(self) -> np.ndarray:
        """σ̂_nl / σ̂_n per line (inf where σ̂_n = 0)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.sigma_n > 0, self.sigma_nl / np.where(self.sigma_n > 0, self.sigma_n, 1.0),
                            np.inf)

    @property
    def sigma_ratio_median(self) -> float:
        return float(np.median(self.sigma_ratio))


def line_spectra(x: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """DFT of each period (last axis, N samples) at ``lines``, scaled by 2/N so that a sine of
    amplitude a on line k has magnitude a.  (..., N) → (..., F)."""
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    return 2.0 / n * np.fft.rfft(x, axis=-1)[..., np.asarray(lines, dtype=int)]


def estimate_frf(u: np.ndarray, y: np.ndarray, excited_lines: np.ndarray, dt_s: float) -> FrfEstimate:
    """BLA, σ̂_n and σ̂_nl (module docstring formulas) from steady-state periodic data.

    ``u``, ``y``: (M, P, N) input (e.g. commanded torque, N m) and output (e.g. angle, rad),
    M ≥ 2 realisations, P ≥ 2 periods of N samples, transients already removed.
    ``excited_lines``: DFT indices (of one period) carrying the excitation.  ``dt_s``: sample
    period, so line k is at ``k / (N dt_s)`` Hz.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    lines = np.asarray(excited_lines, dtype=int)
    if u.ndim != 3 or u.shape != y.shape:
        raise ValueError(f"u and y must both be (M, P, N); got {u.shape} and {y.shape}")
    m, p, n = u.shape
    if m < 2 or p < 2:
        raise ValueError(f"need ≥ 2 realisations and ≥ 2 periods (got M = {m}, P = {p})")
    if lines.ndim != 1 or lines.size == 0 or lines.min() < 1 or 2 * lines.max() >= n:
        raise ValueError(f"excited_lines must be DFT indices in 1 … {(n - 1) // 2} for N = {n}")
    if not (dt_s > 0 and np.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive number (got {dt_s})")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise ValueError("u and y must be finite (NaN/inf in the data)")

    U = line_spectra(u, lines)                  # (M, P, F)
    Y = line_spectra(y, lines)
    U_m = U.mean(axis=1)                        # (M, F)
    if np.any(np.abs(U_m) <= 1e-12 * np.max(np.abs(U_m))):
        raise ValueError("the input has (numerically) no power on some excited lines: the line "
                         "selection does not match the excitation")
    G_mp = Y / U_m[:, None, :]                  # (M, P, F)
    G_m = G_mp.mean(axis=1)                     # (M, F)
    var_G_m = np.sum(np.abs(G_mp - G_m[:, None, :]) ** 2, axis=1) / (p * (p - 1))
    g_bla = G_m.mean(axis=0)
    var_n = var_G_m.sum(axis=0) / m**2
    var_nl = np.sum(np.abs(G_m - g_bla) ** 2, axis=0) / (m * (m - 1))
    var_s = np.maximum(m * (var_nl - var_n), 0.0)
    return FrfEstimate(
        freq_hz=lines / (n * dt_s),
        lines=lines.copy(),
        g_bla=g_bla,
        sigma_n=np.sqrt(var_n),
        sigma_nl=np.sqrt(var_nl),
        sigma_s=np.sqrt(var_s),
        g_realisations=G_m,
        g_periods=G_mp,
        u_lines=U_m,
        n_realisations=m,
        n_periods=p,
    )
