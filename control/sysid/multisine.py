"""Random-phase multisine excitation (paper Sec. "Identification of the Guidewire Dynamics").

A multisine of one period of ``N = period_s / dt_s`` samples puts equal amplitudes on chosen
DFT lines ``k`` (frequencies ``k / period_s``) in ``(f_min_hz, f_max_hz]`` and random phases,
independent per realisation::

    u[n] = A Σ_k cos(2π k n / N + φ_k),   φ_k ~ U[0, 2π),   n = 0 … N−1

``amplitude_nm`` is the RMS of the whole multisine, so each line's sine amplitude is
``A = amplitude_nm · √(2 / F)`` for ``F`` excited lines (the RMS stays put when the line
selection changes).  Each realisation is applied for ``periods`` consecutive periods, the first
``transient_periods`` are dropped (paper: 10 realisations × 10 periods, drop 4).

Default amplitude: the tip must stay in its small-angle regime (a few degrees).  The free
wire's static gain is ~9e5 rad/(N m), but in air the lightly damped resonance (D = 0.035)
magnifies it by 1/(2D) ≈ 14 on the lines next to f0, and those lines dominate the response.
With 1e-8 N m RMS on the 100 lines of 0.1–10 Hz (sine amplitude 1.4e-9 N m per line), the
paper's plants answer with ≈ 1.8° RMS / ≈ 6° peak in air and ≈ 0.4° RMS / ≈ 1.3° peak in
water (3e-8 N m would drive the air wire to ≈ 19° peak).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class SysidConfig(BaseModel):
    """Multisine identification experiment (defaults as in the paper; units in the names).

    (Same strictness as ``control.config.Strict``: unknown keys and non-finite numbers are
    errors; defined here so that ``control.config`` can import it without a cycle.)
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    dt_s: float = Field(0.01, gt=0.0, description="sample period (the 100 Hz control period)")
    period_s: float = Field(10.0, gt=0.0, description="multisine period; resolution 1/period_s Hz")
    f_min_hz: float = Field(0.0, ge=0.0, description="lines strictly above this frequency")
    f_max_hz: float = Field(10.0, gt=0.0, description="lines up to and including this frequency")
    line_spacing: int = Field(1, ge=1, description="excite every k-th DFT line (1 = all)")
    amplitude_nm: float = Field(1e-8, gt=0.0, description="RMS torque of the multisine, N m")
    operating_point_nm: float = Field(0.0, description="constant torque added to the multisine, N m")
    realisations: int = Field(10, ge=2, description="independent random-phase realisations M")
    periods: int = Field(10, ge=2, description="consecutive periods applied per realisation")
    transient_periods: int = Field(4, ge=0, description="leading periods dropped per realisation")
    seed: int = Field(0, ge=0, description="seed of the random phases")
    axis: Literal["alpha", "beta"] = Field("beta", description="tip angle identified (β ← τ_x, α ← τ_y)")

    @model_validator(mode="after")
    def _check(self) -> SysidConfig:
        n = self.period_s / self.dt_s
        if abs(n - round(n)) > 1e-6 * max(n, 1.0) or round(n) < 4:
            raise ValueError(f"period_s / dt_s must be an integer ≥ 4 samples (got {n:g})")
        if self.f_max_hz >= 0.5 / self.dt_s:
            raise ValueError(f"f_max_hz = {self.f_max_hz} must lie below the Nyquist frequency "
                             f"{0.5 / self.dt_s:g} Hz")
        if self.f_min_hz >= self.f_max_hz:
            raise ValueError("f_min_hz must be below f_max_hz")
        if self.periods - self.transient_periods < 2:
            raise ValueError("need at least 2 kept periods (periods − transient_periods ≥ 2) "
                             "to estimate the noise variance σ_n")
        if excited_lines(self).size == 0:
            raise ValueError(f"no DFT line in ({self.f_min_hz}, {self.f_max_hz}] Hz with spacing "
                             f"{self.line_spacing} at resolution {1.0 / self.period_s:g} Hz")
        return self

    @property
    def samples_per_period(self) -> int:
        return round(self.period_s / self.dt_s)

    @property
    def kept_periods(self) -> int:
        return self.periods - self.transient_periods


def excited_lines(cfg: SysidConfig) -> np.ndarray:
    """DFT line indices k (frequency k / period_s) excited by ``cfg``: every ``line_spacing``-th
    line in (f_min_hz, f_max_hz], DC never."""
    k_max = int(np.floor(cfg.f_max_hz * cfg.period_s + 1e-9))
    k = np.arange(cfg.line_spacing, k_max + 1, cfg.line_spacing)
    return k[k / cfg.period_s > cfg.f_min_hz + 1e-12]


def multisine_period(n_samples: int, lines: np.ndarray, phases_rad: np.ndarray, rms: float) -> np.ndarray:
    """One period (``n_samples``) of ``A Σ_k cos(2π k n / N + φ_k)`` with ``A = rms √(2/F)``.

    ``phases_rad`` is (..., F) for F = len(lines); returns (..., n_samples).  Lines must lie in
    1 … N/2 − 1 (no DC, no Nyquist line, where a cosine's RMS differs)."""
    lines = np.asarray(lines, dtype=int)
    phases_rad = np.asarray(phases_rad, dtype=float)
    if lines.ndim != 1 or lines.size == 0:
        raise ValueError("lines must be a non-empty 1-D array of DFT indices")
    if lines.min() < 1 or 2 * lines.max() >= n_samples or np.unique(lines).size != lines.size:
        raise ValueError(f"lines must be distinct and in 1 … {(n_samples - 1) // 2} for N = {n_samples}")
    if phases_rad.shape[-1] != lines.size:
        raise ValueError(f"phases_rad has {phases_rad.shape[-1]} columns for {lines.size} lines")
    amp = rms * np.sqrt(2.0 / lines.size)
    spec = np.zeros((*phases_rad.shape[:-1], n_samples // 2 + 1), dtype=complex)
    spec[..., lines] = 0.5 * n_samples * amp * np.exp(1j * phases_rad)
    return np.fft.irfft(spec, n=n_samples, axis=-1)


def multisine_realisations(cfg: SysidConfig) -> np.ndarray:
    """The M random-phase realisations, one period each, (M, N) in N m (no operating point)."""
    lines = excited_lines(cfg)
    rng = np.random.default_rng(cfg.seed)
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(cfg.realisations, lines.size))
    return multisine_period(cfg.samples_per_period, lines, phases, cfg.amplitude_nm)


def crest_factor(u: np.ndarray) -> np.ndarray:
    """Crest factor ``max|u − ū| / rms(u − ū)`` along the last axis (one period of a periodic
    signal; √2 for a single sine sampled at its peak)."""
    u = np.asarray(u, dtype=float)
    d = u - u.mean(axis=-1, keepdims=True)
    rms = np.sqrt(np.mean(d**2, axis=-1))
    if np.any(rms == 0.0):
        raise ValueError("crest factor of a constant signal is undefined")
    return np.max(np.abs(d), axis=-1) / rms
