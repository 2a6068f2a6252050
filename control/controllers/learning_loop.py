"""Two repetitive learners on one loop, cardiac and respiratory (docs/architecture.md §2,
"Physiological disturbance rejection"): their frequency-domain model, the combined loop's
contraction and the second learner's design rule.

Each learner ``i`` (``control.controllers.adaptive_repetitive.PhaseLearner``) learns
``u[(b − d) mod M] += g k_p ẽ[b]`` on the error less its running mean over a period,
``ẽ = H_i e``, ``H_i(z) = 1 − a / (1 − (1 − a) z⁻¹)``, ``a = T_s / T_i``, and applies the
zero-phase moving average ``Q_i`` once a cycle.  As a linear time-invariant model (the paper's
repetitive law, lead ``d`` samples, memory ``M = T_i / T_s``)::

    R_i(z) = g_i k_p Q_i z^{d_i} H_i z^{−M_i} / (1 − Q_i z^{−M_i})        (N m / rad)

With ``T(jω)`` the closed feedback loop from a torque added at the tick to the estimate the
learners see (``design.learning_frf``), the error is ``e = e₀ / (1 + T (R_c + R_r))`` and the
characteristic factor splits exactly::

    1 + T (R_c + R_r) = (1 + T R_c) (1 + T_c R_r),      T_c = T / (1 + T R_c).

So the combined loop is stable when the cardiac learner's loop is (per-cycle contraction
``ρ_c = |Q_c (1 − g_c k_p H_c T e^{jωd_c T_s})| < 1`` at every ω, the paper's condition) and
the respiratory learner contracts on the loop the cardiac learner has closed,
``ρ_r = |Q_r (1 − g_r k_p H_r T_c e^{jωd_r T_s})| < 1``.  ``T_c`` depends on the cardiac
period through ``z^{−M_c} = e^{−jθ}``; taking the worst over every ``θ ∈ [0, 2π)`` makes the
condition hold whatever the heart period (and however it drifts slowly).  Both are checked,
like the single learner's rule, for the plant gain scaled by 0.5, 1 and 1.5
(``design.GAIN_SCALES``).

The respiratory rule (``design_second_learner``): lead as the cardiac learner's (the same
loop's group delay); ``(N_q, g)`` with ``|Q_r| ≥ 0.9`` up to the second harmonic of the fastest
breathing and worst ``ρ_r ≤ 0.95`` (over ω ≥ 0.05 Hz, θ, scales) minimising the worst error left
after 10 cycles over the respiratory harmonics 1–2, ``ρ_r¹⁰ + |1 − Q_r| / |1 − Q_r (1 − g_r
k_p H_r T_c e^{jωd})|`` (as ``design.design_repetitive``).  The learning gain margin
(``learning_gain_margin_db``) is the largest factor on the plant gain for which both learners
still contract (ρ < 1 at every ω, θ).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from control.controllers.adaptive_repetitive import RhythmLearning
from control.controllers.config import RespiratoryConfig
from control.controllers.design import GAIN_SCALES, EstimatorModel, Loop, Plant, learning_frf, q_response

N_PERIODS = 32          # cardiac periods the second learner's condition is checked over
MIN_HZ = 0.05
RHO_LIMIT = 0.95
SECOND_PASSES = 2       # the respiratory Q: the moving average twice (triangular, sidelobes ≤ 0.05)


def mean_removal_frf(freq_hz: np.ndarray, period_s: float | np.ndarray, t_s: float) -> np.ndarray:
    """``H(e^{jωT_s}) = 1 − a / (1 − (1 − a) e^{−jωT_s})``, ``a = min(1, T_s / period)``: the error
    less its running mean (the learner's input); an array of periods broadcasts to (P, ω)."""
    a = np.minimum(1.0, t_s / np.asarray(period_s, dtype=float))[..., None]
    zi = np.exp(-2j * np.pi * np.asarray(freq_hz, dtype=float) * t_s)
    out = 1.0 - a / (1.0 - (1.0 - a) * zi)
    return out if np.ndim(period_s) else out[0]


def learner_frf(freq_hz: np.ndarray, gain_kp_nm_per_rad: float, lead_s: float, window: int,
                period_s: float | np.ndarray, t_s: float, passes: int = 1) -> np.ndarray:
    """``R(e^{jωT_s})`` of the module docstring (N m/rad), the memory ``z^{−M} = e^{−jωT}`` one
    period long (the phase learner's bins stretch to the period); an array of periods
    broadcasts to (P, ω)."""
    f = np.asarray(freq_hz, dtype=float)
    w = 2.0 * np.pi * f
    zm = np.exp(-1j * np.asarray(period_s, dtype=float)[..., None] * w)
    zm = zm if np.ndim(period_s) else zm[0]
    q = q_response(f, window, t_s) ** passes
    lead = np.exp(1j * w * round(lead_s / t_s) * t_s)
    return gain_kp_nm_per_rad * q * lead * mean_removal_frf(f, period_s, t_s) * zm / (1.0 - q * zm)


def contraction(freq_hz: np.ndarray, t_frf: np.ndarray, gain_kp_nm_per_rad: float, lead_s: float, window: int,
                period_s: float, t_s: float, passes: int = 1) -> np.ndarray:
    """Per-cycle contraction ``|Q (1 − g k_p H T e^{jωd T_s})|`` of a learner on the loop ``T``
    (broadcasts over leading axes of ``t_frf``)."""
    f = np.asarray(freq_hz, dtype=float)
    comp = np.exp(2j * np.pi * f * round(lead_s / t_s) * t_s) * mean_removal_frf(f, period_s, t_s)
    return np.abs(q_response(f, window, t_s)) ** passes * np.abs(1.0 - gain_kp_nm_per_rad * comp * t_frf)


@dataclass(frozen=True)
class Learner:
    """One learner's parameters: gain (× k_p), lead (s), Q window (odd), and the range of
    periods it may lock to (s; nominal: their geometric mean)."""

    gain: float
    lead_s: float
    window: int
    period_min_s: float
    period_max_s: float
    passes: int = 1       # the Q-filter applied this many times (2: a triangular average)

    @property
    def period_s(self) -> float:
        return math.sqrt(self.period_min_s * self.period_max_s)

    def periods(self) -> np.ndarray:
        return np.linspace(self.period_min_s, self.period_max_s, N_PERIODS)


def closed_by(freq_hz: np.ndarray, t_frf: np.ndarray, kp_nm_per_rad: float, first: Learner, t_s: float
              ) -> np.ndarray:
    """``T_c = T / (1 + T R_c)`` for every period in the first learner's range: shape (P, ω)."""
    periods = first.periods()
    r = learner_frf(freq_hz, first.gain * kp_nm_per_rad, first.lead_s, first.window, periods, t_s, first.passes)
    return t_frf / (1.0 + t_frf * r)


@dataclass(frozen=True)
class CombinedContraction:
    """Worst per-cycle contraction of each learner (ω ≥ ``MIN_HZ``, every scale in
    ``GAIN_SCALES``; the second's also over every cardiac phase θ) and the learning gain
    margin (dB): the largest plant-gain factor for which both still contract."""

    rho_first: float
    rho_second: float
    learning_gain_margin_db: float


def _grid(loop: Loop) -> np.ndarray:
    return np.geomspace(MIN_HZ, 0.499 * loop.loop_rate_hz, 500)


@functools.lru_cache(maxsize=32)
def _t_frf(plant: Plant, loop: Loop, kp: float, kd: float, model: EstimatorModel) -> np.ndarray:
    return learning_frf(_grid(loop), plant, loop, kp, kd, model)


def _rhos(f: np.ndarray, t: np.ndarray, kp: float, first: Learner, second: Learner, t_s: float, scale: float
          ) -> tuple[float, float]:
    rc = contraction(f, scale * t, first.gain * kp, first.lead_s, first.window, first.period_s, t_s, first.passes)
    tc = closed_by(f, scale * t, kp, first, t_s)
    rr = contraction(f, tc, second.gain * kp, second.lead_s, second.window, second.period_s, t_s, second.passes)
    return float(rc.max()), float(rr.max())


def combined_contraction(plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                         model: EstimatorModel, first: Learner, second: Learner) -> CombinedContraction:
    """The combined loop's figures (module docstring) on the design's loop model."""
    f = _grid(loop)
    t = _t_frf(plant, loop, kp_nm_per_rad, kd_nms_per_rad, model)
    worst = [_rhos(f, t, kp_nm_per_rad, first, second, loop.t_s, s) for s in GAIN_SCALES]
    margin = 0.0
    for k in np.geomspace(1.0, 10.0, 61):
        if max(_rhos(f, t, kp_nm_per_rad, first, second, loop.t_s, float(k))) >= 1.0:
            break
        margin = 20.0 * math.log10(float(k))
    return CombinedContraction(max(w[0] for w in worst), max(w[1] for w in worst), margin)


@dataclass(frozen=True)
class SecondLearnerDesign:
    """The respiratory learner: gain (× k_p), lead (ms), Q window, and what they give."""

    gain: float
    lead_ms: float
    window: int
    rho_max: float        # worst ρ_r (ω ≥ 0.05 Hz, θ, scales)
    rho_band: float       # worst error left after 10 cycles over the respiratory harmonics 1–2


@functools.lru_cache(maxsize=32)
def design_second_learner(plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                          model: EstimatorModel, first: Learner, period_min_s: float, period_max_s: float
                          ) -> SecondLearnerDesign:
    """The respiratory rule of the module docstring for breathing periods in
    [``period_min_s``, ``period_max_s``] (nominal period their geometric mean)."""
    f = _grid(loop)
    t_s = loop.t_s
    period = math.sqrt(period_min_s * period_max_s)
    t = _t_frf(plant, loop, kp_nm_per_rad, kd_nms_per_rad, model)
    band = (f >= 1.0 / period_max_s) & (f <= 2.0 / period_min_s)
    f_top = 2.0 / period_min_s
    comp = np.exp(2j * np.pi * f * round(first.lead_s / t_s) * t_s) * mean_removal_frf(f, period, t_s)
    tcs, scs = [], []          # k_p H T_c e^{jωd} and the cardiac loop's |1 / (1 + T R_c)| in the band
    for s in GAIN_SCALES:
        tc = closed_by(f, s * t, kp_nm_per_rad, first, t_s)
        tcs.append(comp * kp_nm_per_rad * tc)
        scs.append(np.abs(tc[:, band] / (s * t[band])))
    gains = np.geomspace(0.05, 20.0, 41)
    best: tuple | None = None
    for n_q in range(3, 102, 2):
        q = np.abs(q_response(f, n_q, t_s)) ** SECOND_PASSES
        if q[f <= f_top].min() < 0.9:
            break
        allowed = np.maximum(RHO_LIMIT, 0.5 * (1.0 + q))
        worst = np.full(gains.size, -np.inf)
        left = np.zeros(gains.size)
        for a, sc in zip(tcs, scs, strict=True):        # (P, ω)
            one = 1.0 - gains[:, None, None] * a[None]  # (g, P, ω)
            rho = q * np.abs(one)
            worst = np.maximum(worst, (rho - allowed).max(axis=(1, 2)))
            resid = np.abs(1.0 - q[band]) / np.abs(1.0 - q[band] * one[..., band])
            left = np.maximum(left, (sc * (rho[..., band] ** 10 + resid)).max(axis=(1, 2)))
        score = np.where(worst <= 0.0, left, np.inf)
        j = int(np.argmin(score))
        if np.isfinite(score[j]) and (best is None or score[j] < best[4] - 1e-3):
            best = (float(gains[j]), 1e3 * first.lead_s, n_q, float(worst[j] + RHO_LIMIT), float(score[j]))
    if best is None:
        raise ValueError("no respiratory learner gain contracts on this loop")
    return SecondLearnerDesign(*best)


def respiratory_learning(plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                         model: EstimatorModel, cardiac: Learner, cfg: RespiratoryConfig) -> RhythmLearning | None:
    """The respiratory learner of the configuration (None when disabled): its gain and window
    as configured, or designed (``design_second_learner``) where ``None``; the cardiac lead."""
    if not cfg.enabled:
        return None
    gain, window = cfg.gain, cfg.window
    if gain is None or window is None:
        d = design_second_learner(plant, loop, kp_nm_per_rad, kd_nms_per_rad, model, cardiac,
                                  cfg.estimate.period_min_s, cfg.estimate.period_max_s)
        gain = d.gain if gain is None else gain
        window = d.window if window is None else window
    return RhythmLearning(float(gain), cardiac.lead_s, int(window), cfg.estimate, SECOND_PASSES,
                          tracked=cfg.phase == "tracked")


__all__ = ["CombinedContraction", "Learner", "SecondLearnerDesign", "closed_by", "combined_contraction",
           "contraction", "design_second_learner", "learner_frf", "mean_removal_frf", "respiratory_learning"]
