"""The instantaneous phase of a rhythm, tracked sample by sample from the measured motion
(docs/physiology.md, "A phase reference per breath"; docs/architecture.md §2, "Physiological
disturbance rejection").

The window estimator (``control.controllers.period_estimator``) gives the MEAN period over its
window: for breathing (20 s) it lags a drifting rate by 10 s.  A learner whose memory is indexed
by a phase integrated from that period slips against a disturbance that is a function of the
TRUE phase, ``d(t) = s(φ(t))``.  Here the phase comes from the motion itself:

- the (C,) signal is band-passed around the rhythm's fundamental (Butterworth: high-pass of
  order 2 at ``hp_hz``, low-pass of order 4 at ``lp_hz``; bilinear transform, pre-warped) and
  projected on its dominant axis ``u`` (a rigid rhythm moves the pivot along one axis: one
  power-iteration step a sample on the band-passed covariance, exponentially weighted over
  ``cov_s``; the sign of ``u`` is kept continuous);
- the projection ``y`` and its quadrature from the central difference,
  ``z[n−1] = y[n−1] − j (y[n] − y[n−2]) / (2 sin ω̂T_s)``, exact for a sinusoid at ω̂ (then
  ``z = A e^{jφ[n−1]}``), give the filtered phase ``arg z`` one sample back;
- the filter's own phase at the estimated frequency, ``∠H(e^{jω̂T_s})`` (its biquads evaluated
  in closed form), and that sample are added back: ``φ̂[n] = (arg z − ∠H(ω̂)) / 2π + f̂ T_s``;
- the frequency is the last cycle's: ``f̂(t) = 1 / (t − t(φ̂ − 1))``, the time since the
  unwrapped phase was one cycle less (linear interpolation in a history of the phase).  It
  lags the rate by half a cycle (2 s for breathing, against 10 s for the 20 s window), and a
  phase error that repeats every cycle (a harmonic of the waveform leaking through the
  band-pass) cancels in it.

What a learner indexed by φ̂ loses: an error of φ̂ that is a fixed function of the true phase
(the waveform's harmonics, a constant filter delay) maps the memory's bins onto the true phase
by a fixed monotone map, so the memory learns through it; only the part that changes from cycle
to cycle (the compensation ``∠H`` at a frequency error ``f̂ − f``, slope ``2π τ_g``, τ_g the
filter's group delay; noise and the other rhythm leaking through the band) is not learned.
"""

from __future__ import annotations

import math

import numpy as np


def lowpass_sections(cutoff_hz: float, dt_s: float) -> np.ndarray:
    """4th-order Butterworth low-pass as two biquads (bilinear, pre-warped); rows
    (b0, b1, b2, a1, a2) as ``period_estimator.highpass_sections``."""
    k = math.tan(math.pi * cutoff_hz * dt_s)
    rows = []
    for q in (1.0 / (2.0 * math.cos(math.pi / 8)), 1.0 / (2.0 * math.cos(3 * math.pi / 8))):
        norm = 1.0 / (1.0 + k / q + k * k)
        rows.append((k * k * norm, 2.0 * k * k * norm, k * k * norm, 2.0 * (k * k - 1.0) * norm,
                     (1.0 - k / q + k * k) * norm))
    return np.array(rows)


def highpass2_section(cutoff_hz: float, dt_s: float) -> np.ndarray:
    """2nd-order Butterworth high-pass as one biquad (bilinear, pre-warped), shape (1, 5)."""
    k = math.tan(math.pi * cutoff_hz * dt_s)
    q = 1.0 / math.sqrt(2.0)
    norm = 1.0 / (1.0 + k / q + k * k)
    return np.array([(norm, -2.0 * norm, norm, 2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm)])


def sections_response(sections: np.ndarray, freq_hz: float | np.ndarray, dt_s: float) -> np.ndarray:
    """``H(e^{j2πf T_s})`` of a cascade of biquads (rows b0, b1, b2, a1, a2)."""
    zi = np.exp(-2j * np.pi * np.asarray(freq_hz, dtype=float) * dt_s)
    h = np.ones_like(zi)
    for b0, b1, b2, a1, a2 in sections:
        h = h * (b0 + b1 * zi + b2 * zi * zi) / (1.0 + a1 * zi + a2 * zi * zi)
    return h


def band_sections(hp_hz: float, lp_hz: float, dt_s: float) -> np.ndarray:
    """The tracker's band-pass: 2nd-order high-pass at ``hp_hz``, 4th-order low-pass at ``lp_hz``."""
    if not (0.0 < hp_hz < lp_hz < 0.5 / dt_s):
        raise ValueError(f"band edges must satisfy 0 < hp ({hp_hz}) < lp ({lp_hz}) < Nyquist ({0.5 / dt_s}) Hz")
    return np.vstack([highpass2_section(hp_hz, dt_s), lowpass_sections(lp_hz, dt_s)])


def group_delay_s(sections: np.ndarray, freq_hz: float, dt_s: float, rel_step: float = 1e-4) -> float:
    """The cascade's group delay ``−d∠H / dω`` (s) at ``freq_hz`` (central difference)."""
    df = rel_step * freq_hz
    h1, h0 = sections_response(sections, np.array([freq_hz + df, freq_hz - df]), dt_s)
    return -float(np.angle(h1 * np.conj(h0))) / (2.0 * np.pi * 2.0 * df)


def tracker_band_hz(period_min_s: float, period_max_s: float) -> tuple[float, float]:
    """The band for rhythms of periods in [min, max]: high-pass at half the slowest rate, low-pass
    at 1.25 × the fastest (below the fastest rate's second harmonic, which would bend the phase)."""
    return 0.5 / period_max_s, 1.25 / period_min_s


class PhaseTracker:
    """Sample-by-sample phase (cycles, unwrapped) and frequency of a rhythm (module docstring);
    ``push`` one (C,) sample a tick.  ``period_s``: the last cycle's period extrapolated by the
    change from the cycle before (``1 / (1.5 f̂(t) − 0.5 f̂(t − T̂))``: f̂ is the mean over the
    last cycle, half a cycle old), for display; the phase uses f̂."""

    def __init__(self, dt_s: float, period_min_s: float, period_max_s: float, n_channels: int = 3,
                 cov_s: float | None = None) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        if not 0.0 < period_min_s < period_max_s:
            raise ValueError(f"need 0 < period_min_s < period_max_s, got {period_min_s}, {period_max_s}")
        self.dt_s = float(dt_s)
        self.period_min_s, self.period_max_s = float(period_min_s), float(period_max_s)
        hp, lp = tracker_band_hz(period_min_s, period_max_s)
        self.sections = band_sections(hp, min(lp, 0.45 / dt_s), dt_s)
        self.n_channels = int(n_channels)
        self._cov_a = min(1.0, dt_s / (cov_s if cov_s is not None else 2.0 * period_max_s))
        self._hist_n = math.ceil(1.5 * period_max_s / dt_s) + 2
        self.reset()

    def reset(self) -> None:
        """Forget everything (filter state, axis, phase, frequency)."""
        self._z = np.zeros((self.sections.shape[0], 4, self.n_channels))
        self._x0: np.ndarray | None = None
        self._cov = np.zeros((self.n_channels, self.n_channels))
        self._u = np.ones(self.n_channels) / math.sqrt(self.n_channels)
        self._y = [0.0, 0.0]              # y[n−1], y[n−2]
        self._angle: float | None = None  # arg z of the last sample (rad)
        self.phase = 0.0                  # φ̂ (cycles, unwrapped)
        # seeded with the range's geometric mean: φ̂ hardly depends on f̂ (only through ∠H), and
        # after one cycle f̂ is the tracked cycle's
        self.frequency_hz: float = 1.0 / math.sqrt(self.period_min_s * self.period_max_s)
        self.cycle_period_s: float | None = None    # 1 / f̂ from a full cycle of φ̂ (None before one)
        self._t = 0.0
        self._hist_t = np.full(self._hist_n, np.nan)
        self._hist_phi = np.full(self._hist_n, np.nan)
        self._hist_f = np.full(self._hist_n, np.nan)
        self.period_s: float | None = None          # the extrapolated period (s)
        self._i = 0
        self.samples = 0

    def _band(self, x: np.ndarray) -> np.ndarray:
        for (b0, b1, b2, a1, a2), z in zip(self.sections, self._z, strict=True):
            y = b0 * x + b1 * z[0] + b2 * z[1] - a1 * z[2] - a2 * z[3]
            z[1], z[0], z[3], z[2] = z[0], x, z[2], y
            x = y
        return x

    def push(self, x: np.ndarray) -> None:
        """One sample (C,) of the signal; updates ``phase``, ``frequency_hz`` and the periods."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_channels,) or not np.all(np.isfinite(x)):
            return
        if self._x0 is None:
            self._x0 = x.copy()
        yb = self._band(x - self._x0)
        self._cov += self._cov_a * (np.outer(yb, yb) - self._cov)
        v = self._cov @ self._u
        nv = float(np.linalg.norm(v))
        if nv > 0.0:
            self._u = v / nv
        y = float(self._u @ yb)
        y1, y2 = self._y
        self._y = [y, y1]
        self._t += self.dt_s
        self.samples += 1
        if self.samples < 3:
            return
        w = 2.0 * math.pi * self.frequency_hz * self.dt_s
        angle = math.atan2(-(y - y2) / (2.0 * math.sin(w)), y1)
        ang_h = float(np.angle(sections_response(self.sections, self.frequency_hz, self.dt_s)))
        angle = angle - ang_h + w       # the filter's phase at f̂ and the sample of the central difference
        if self._angle is None:
            self.phase = angle / (2.0 * math.pi)
        else:
            d = (angle - self._angle + math.pi) % (2.0 * math.pi) - math.pi
            self.phase += d / (2.0 * math.pi)
        self._angle = angle
        self._record()

    def _record(self) -> None:
        k = self._i % self._hist_n
        self._hist_t[k], self._hist_phi[k] = self._t, self.phase
        self._i += 1
        n = min(self._i, self._hist_n)
        order = (np.arange(self._i - n, self._i)) % self._hist_n
        phi = np.maximum.accumulate(self._hist_phi[order])
        target = self.phase - 1.0
        if phi[0] > target:
            return                      # not a full cycle in the history yet
        t_then = float(np.interp(target, phi, self._hist_t[order]))
        period = self._t - t_then
        if period > 0.0:
            self.cycle_period_s = float(np.clip(period, self.period_min_s, self.period_max_s))
            self.frequency_hz = 1.0 / self.cycle_period_s
            self._hist_f[k] = self.frequency_hz
            f_then = float(np.interp(self._t - period, self._hist_t[order], self._hist_f[order]))
            f_now = self.frequency_hz if not math.isfinite(f_then) else 1.5 * self.frequency_hz - 0.5 * f_then
            self.period_s = float(np.clip(1.0 / max(f_now, 1e-9), self.period_min_s, self.period_max_s))


__all__ = ["PhaseTracker", "band_sections", "group_delay_s", "highpass2_section", "lowpass_sections",
           "sections_response", "tracker_band_hz"]
