"""The period of an approximately periodic disturbance, estimated from the measured motion
(docs/architecture.md §2, "Physiological disturbance rejection").

``estimate_period`` is the normalised autocorrelation of a band-limited window (Wiener–
Khinchin: the power spectrum of the Hann-windowed, zero-padded window, kept in the band
[f_lo, f_hi] and summed over the channels, transformed back; divided by the window's own
autocorrelation so that a periodic signal scores 1 at every multiple of its period), searched
for its highest peak among lags in [period_min, period_max], refined by a parabola through the
peak and its neighbours.  A peak whose lag is an integer multiple of a shorter lag that scores
within 10 % of it yields the shorter lag (the fundamental, not a multiple of it).

``PeriodEstimator`` runs it on a sliding window of the signal it is fed every control period
and decides lock: locked once ``confirm`` successive estimates score ≥ ``lock_correlation``
and agree within ``agree_rel``; the period then follows every estimate that scores ≥
``hold_correlation`` (so it re-locks as the heart rate drifts); ``release`` successive poorer
ones lose the lock.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from control.schema import StrictModel


class PeriodEstimateConfig(StrictModel):
    """``controllers.repetitive.estimate``: the disturbance-period estimator (defaults: the
    cardiac rhythm, 40–150 bpm)."""

    period_min_s: float = Field(0.4, gt=0.0, le=30.0)
    period_max_s: float = Field(1.5, gt=0.0, le=60.0)
    band_hz: tuple[float, float] = (0.7, 8.0)
    window_s: float = Field(6.0, gt=0.0, le=120.0)
    update_s: float = Field(0.25, gt=0.0, le=10.0)
    lock_correlation: float = Field(0.6, gt=0.0, le=1.0)
    hold_correlation: float = Field(0.45, gt=0.0, le=1.0)
    agree_rel: float = Field(0.05, gt=0.0, le=0.5)
    confirm: int = Field(3, ge=1, le=20)
    release: int = Field(8, ge=1, le=100)
    # what the period is estimated from (control.controllers.adaptive_repetitive): the measured
    # centre of rotation of the tip (vessel motion) or the equivalent input disturbance torque
    signal: Literal["pivot", "disturbance"] = "pivot"

    @model_validator(mode="after")
    def _consistent(self) -> PeriodEstimateConfig:
        if not self.period_min_s < self.period_max_s:
            raise ValueError("period_min_s must be below period_max_s")
        if self.window_s < 2.0 * self.period_max_s:
            raise ValueError("window_s must hold at least two of the longest periods (2 period_max_s)")
        lo, hi = self.band_hz
        if not 0.0 <= lo < hi:
            raise ValueError("band_hz must be (low, high) with 0 <= low < high")
        if self.hold_correlation > self.lock_correlation:
            raise ValueError("hold_correlation must not exceed lock_correlation")
        return self


def autocorrelation(x: np.ndarray, dt_s: float, band_hz: tuple[float, float]) -> np.ndarray:
    """Normalised, band-limited autocorrelation ρ[lag] (lags 0 .. N−1 samples) of ``x`` (C, N)
    or (N,), summed over channels (module docstring)."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    n = x.shape[1]
    w = np.hanning(n)
    nfft = 1 << (2 * n - 1).bit_length()
    xw = (x - x.mean(axis=1, keepdims=True)) * w
    spec = np.fft.rfft(xw, nfft, axis=1)
    f = np.fft.rfftfreq(nfft, dt_s)
    keep = (f >= band_hz[0]) & (f <= band_hz[1])
    p = (np.abs(spec) ** 2 * keep).sum(axis=0)
    r = np.fft.irfft(p, nfft)[:n]
    cw = np.fft.irfft(np.abs(np.fft.rfft(w, nfft)) ** 2, nfft)[:n]   # the window's autocorrelation
    if r[0] <= 0.0:
        return np.zeros(n)
    out = np.zeros(n)
    good = cw > 1e-3 * cw[0]
    out[good] = (r[good] / cw[good]) / (r[0] / cw[0])
    return out


def estimate_period(x: np.ndarray, dt_s: float, period_min_s: float, period_max_s: float,
                    band_hz: tuple[float, float]) -> tuple[float, float]:
    """(period s, score) of ``x`` (C, N) sampled every ``dt_s``: the autocorrelation peak in
    [period_min_s, period_max_s] (module docstring); (nan, 0) when there is none."""
    rho = autocorrelation(x, dt_s, band_hz)
    lo = max(1, math.floor(period_min_s / dt_s))
    hi = min(rho.size - 2, math.ceil(period_max_s / dt_s))
    if hi <= lo:
        return float("nan"), 0.0
    seg = rho[lo:hi + 1]
    interior = (seg[1:-1] >= seg[:-2]) & (seg[1:-1] >= seg[2:])
    peaks = np.flatnonzero(interior) + lo + 1
    if peaks.size == 0:
        return float("nan"), 0.0
    best = int(peaks[np.argmax(rho[peaks])])
    for k in (3, 2):  # prefer the fundamental over a multiple of it
        cand = [p for p in peaks if abs(p * k - best) <= max(2, 0.03 * best)]
        if cand:
            c = max(cand, key=lambda p: rho[p])
            if rho[c] >= 0.9 * rho[best]:
                best = int(c)
                break
    y0, y1, y2 = rho[best - 1], rho[best], rho[best + 1]
    den = y0 - 2.0 * y1 + y2
    off = 0.5 * (y0 - y2) / den if den < 0.0 else 0.0
    return (best + max(-0.5, min(0.5, off))) * dt_s, float(y1)


def highpass_sections(cutoff_hz: float, dt_s: float) -> np.ndarray:
    """4th-order Butterworth high-pass as two biquads (bilinear transform, pre-warped): rows
    (b0, b1, b2, a1, a2), ``y = b0 x + b1 x₁ + b2 x₂ − a1 y₁ − a2 y₂``."""
    k = math.tan(math.pi * cutoff_hz * dt_s)
    rows = []
    for q in (1.0 / (2.0 * math.cos(math.pi / 8)), 1.0 / (2.0 * math.cos(3 * math.pi / 8))):
        norm = 1.0 / (1.0 + k / q + k * k)
        rows.append((norm, -2.0 * norm, norm, 2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm))
    return np.array(rows)


class PeriodEstimator:
    """Sliding-window period estimate and lock decision (module docstring).  ``push`` one
    sample of the (C,) signal per control period; it is high-passed at the band's lower edge
    (4th-order Butterworth) before it enters the window, so that a slower rhythm (respiration,
    several times the amplitude) does not leak into the band through the window's main lobe."""

    def __init__(self, cfg: PeriodEstimateConfig, dt_s: float, n_channels: int = 2) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        if cfg.band_hz[1] > 0.5 / dt_s:
            raise ValueError(f"band_hz upper edge {cfg.band_hz[1]} Hz is above the Nyquist frequency {0.5 / dt_s} Hz")
        self.cfg = cfg
        self.dt_s = float(dt_s)
        self.n = round(cfg.window_s / dt_s)
        self._buf = np.zeros((n_channels, self.n))
        self._every = max(1, round(cfg.update_s / dt_s))
        self._hp = highpass_sections(max(cfg.band_hz[0], 1e-3), dt_s)
        self._z = np.zeros((2, 4, n_channels))   # per section: x₁, x₂, y₁, y₂
        self.reset()

    def reset(self) -> None:
        """Forget the window and the lock."""
        self._buf[:] = 0.0
        self._z[:] = 0.0
        self._x0: np.ndarray | None = None
        self.last_filtered: np.ndarray | None = None   # the last high-passed sample (C,)
        self._count = 0
        self.period_s: float | None = None
        self.score = 0.0
        self.locked = False
        self.last_estimate_s = float("nan")
        self._recent: list[float] = []
        self._misses = 0
        self.updates = 0

    def push(self, x: np.ndarray) -> None:
        """Append one sample (C,); every ``update_s`` re-estimate (a full window first)."""
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            return
        if self._x0 is None:
            self._x0 = x.copy()   # the filter starts from rest at the first sample
        x = x - self._x0
        for (b0, b1, b2, a1, a2), z in zip(self._hp, self._z, strict=True):
            y = b0 * x + b1 * z[0] + b2 * z[1] - a1 * z[2] - a2 * z[3]
            z[1], z[0], z[3], z[2] = z[0], x, z[2], y
            x = y
        i = self._count % self.n
        self._buf[:, i] = x
        self.last_filtered = x
        self._count += 1
        if self._count >= self.n and self._count % self._every == 0:
            window = np.roll(self._buf, -(self._count % self.n), axis=1)
            # the high-pass did the lower edge; half of it in the spectrum keeps a fundamental near
            # the edge whole (the window's main lobe is ±2 / window_s wide)
            lo, hi = self.cfg.band_hz
            self._update(*estimate_period(window, self.dt_s, self.cfg.period_min_s, self.cfg.period_max_s,
                                          (0.5 * lo, hi)))

    def _update(self, period_s: float, score: float) -> None:
        c = self.cfg
        self.updates += 1
        self.last_estimate_s, self.score = period_s, score
        ok = math.isfinite(period_s)
        if self.locked:
            if ok and score >= c.hold_correlation:
                self.period_s, self._misses = period_s, 0
            else:
                self._misses += 1
                if self._misses >= c.release:
                    self.locked, self.period_s, self._recent = False, None, []
            return
        if ok and score >= c.lock_correlation:
            self._recent = [*self._recent, period_s][-c.confirm:]
        else:
            self._recent = []
        if len(self._recent) == c.confirm:
            med = float(np.median(self._recent))
            if all(abs(p / med - 1.0) <= c.agree_rel for p in self._recent):
                self.locked, self.period_s, self._misses = True, period_s, 0


__all__ = ["PeriodEstimateConfig", "PeriodEstimator", "autocorrelation", "estimate_period"]
