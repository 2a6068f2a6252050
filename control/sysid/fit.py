"""Second-order-plus-delay model fitted to a measured FRF (paper Eq. guidewire_identified_model).

    G(s) = e^{−s T_d} K ω0² / (s² + 2 D ω0 s + ω0²),   ω0 = 2π f0

K static gain (rad/(N m) for torque → angle), f0 undamped natural frequency (Hz), D damping
ratio, T_d effective delay (s).  The fit is a weighted complex nonlinear least-squares
problem, ``min Σ_k |G(j ω_k; θ) − Ĝ_BLA(k)|² / σ̂_nl(k)²`` solved with
``scipy.optimize.least_squares`` on the stacked real and imaginary parts.  Parameter standard
errors come from the Jacobian at the solution, ``cov = s² (JᵀJ)⁻¹`` with the residual
variance ``s² = Σ r² / (2F − 4)`` (so they stay honest when σ̂_nl is mis-scaled).

**Zero-order hold.**  Measurements of a sampled loop (torque held constant over each period
dt, angle sampled at the period instants) see the continuous plant through the ZOH,
``G_d(e^{jωdt}) ≈ G(jω) · e^{−jω dt/2} · sinc(ω dt / 2)``: the hold adds half a sample of delay
(and a droop of 1.6 % at 10 Hz for dt = 10 ms).  The fitted ``delay_s`` is the *effective* delay
of the sampled loop and therefore **includes** the ZOH's dt/2 — this is how the paper's T_d is
defined (continuous model fitted to discrete-time measurements).  The delay of the continuous
plant alone is ``zoh_corrected_delay_s(delay_s, dt_s) = delay_s − dt_s / 2``.

The −3 dB bandwidth is relative to the static gain: the lowest frequency above the resonance
peak (or above 0 when there is none) where ``|G(jω)| = K / √2``, solved numerically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, least_squares

from control.sysid.estimate import FrfEstimate


def model_frf(freq_hz: np.ndarray, k: float, f0_hz: float, damping: float, delay_s: float) -> np.ndarray:
    """``G(j 2π f)`` of the second-order-plus-delay model (complex, same shape as freq_hz)."""
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    w0 = 2.0 * np.pi * f0_hz
    return np.exp(-1j * w * delay_s) * k * w0**2 / (w0**2 - w**2 + 2j * damping * w0 * w)


def zoh_corrected_delay_s(delay_s: float, dt_s: float) -> float:
    """The continuous plant's own delay: the fitted effective delay minus the ZOH's dt/2."""
    return delay_s - 0.5 * dt_s


def bandwidth_hz(f0_hz: float, damping: float) -> float:
    """−3 dB bandwidth of the model relative to its static gain, |G(j2πf)| = K/√2 (the delay
    and K do not change it).  Lightly damped plants: the first crossing above the resonance."""
    if not (f0_hz > 0 and damping > 0):
        raise ValueError(f"need f0_hz > 0 and damping > 0 (got {f0_hz}, {damping})")

    def excess(f: float) -> float:
        r = f / f0_hz
        return 1.0 / np.hypot(1.0 - r * r, 2.0 * damping * r) - 1.0 / np.sqrt(2.0)

    # |H| rises to its peak (at f0 √(1 − 2D²) when D < 1/√2) and then falls monotonically.
    f_peak = f0_hz * np.sqrt(1.0 - 2.0 * damping**2) if damping**2 < 0.5 else 0.0
    lo, hi = f_peak, max(f_peak, f0_hz)
    while excess(hi) > 0.0:
        hi *= 2.0
    return float(brentq(excess, lo, hi, xtol=1e-12 * f0_hz, rtol=1e-12))


@dataclass(frozen=True)
class ModelFit:
    """Fitted parameters and their standard errors (``*_se``); ``delay_s`` includes the ZOH's
    half sample (see the module docstring)."""

    k_rad_per_nm: float
    f0_hz: float
    damping: float
    delay_s: float
    k_rad_per_nm_se: float
    f0_hz_se: float
    damping_se: float
    delay_s_se: float
    bandwidth_hz: float
    bandwidth_hz_se: float
    residual_variance: float     # s², Σ r² / (2F − 4) of the weighted residuals
    covariance: np.ndarray       # (4, 4) of (K, f0, D, T_d)

    def frf(self, freq_hz: np.ndarray) -> np.ndarray:
        return model_frf(freq_hz, self.k_rad_per_nm, self.f0_hz, self.damping, self.delay_s)

    def as_dict(self) -> dict[str, float]:
        return {
            "K_rad_per_nm": self.k_rad_per_nm, "K_rad_per_nm_se": self.k_rad_per_nm_se,
            "f0_hz": self.f0_hz, "f0_hz_se": self.f0_hz_se,
            "damping": self.damping, "damping_se": self.damping_se,
            "delay_s": self.delay_s, "delay_s_se": self.delay_s_se,
            "bandwidth_hz": self.bandwidth_hz, "bandwidth_hz_se": self.bandwidth_hz_se,
            "residual_variance": self.residual_variance,
        }


def fit_weights(sigma: np.ndarray, g: np.ndarray) -> np.ndarray:
    """1/σ weights, σ floored at 1e-3 of its median; when σ is all zero (noise-free data),
    relative weights 1/|G|."""
    sigma = np.asarray(sigma, dtype=float)
    med = float(np.median(sigma))
    if med <= 0.0:
        return 1.0 / np.maximum(np.abs(g), 1e-300)
    return 1.0 / np.maximum(sigma, 1e-3 * med)


def initial_guess(freq_hz: np.ndarray, g: np.ndarray, weights: np.ndarray) -> tuple[float, float, float, float]:
    """Starting values (K, f0, D, T_d) from the data.

    K: mean |G| over the lowest (up to 3) lines, with the sign of their real part.
    Resonance: if the peak |G|/K exceeds 1.05, f0 at the peak and D from the peak height
    ``|G|_max / K = 1 / (2D √(1 − D²))``; else
    D = 0.7 and f0 where |G| first falls to K/√2 (the bandwidth of D = 1/√2).  T_d: minus the
    weighted slope (through the origin) of the unwrapped phase left after dividing out the
    delay-free model, then refined on a 1-D grid of the weighted cost."""
    mag = np.abs(g)
    low = slice(0, min(3, mag.size))
    sign = -1.0 if np.real(np.mean(g[low])) < 0.0 else 1.0   # a reversed sense of rotation
    k0 = sign * float(np.mean(mag[low]))
    r = mag / abs(k0)
    i_pk = int(np.argmax(r))
    if r[i_pk] > 1.05:
        f0 = float(freq_hz[i_pk])
        rp = float(r[i_pk])
        d0 = float(np.sqrt(max((1.0 - np.sqrt(max(1.0 - 1.0 / rp**2, 0.0))) / 2.0, 1e-6)))
    else:
        d0 = 0.7
        below = np.nonzero(r < 1.0 / np.sqrt(2.0))[0]
        f0 = float(freq_hz[below[0]] if below.size else 2.0 * freq_hz[-1])
    h0 = model_frf(freq_hz, k0, f0, d0, 0.0)
    w = 2.0 * np.pi * freq_hz
    ph = np.unwrap(np.angle(g / h0))
    ph -= 2.0 * np.pi * np.round(ph[0] / (2.0 * np.pi))
    snr = weights * mag
    td = float(max(-np.sum(snr * w * ph) / np.sum(snr * w * w), 0.0))

    def cost(t: float) -> float:
        return float(np.sum((weights * np.abs(model_frf(freq_hz, k0, f0, d0, t) - g)) ** 2))

    grid = np.concatenate([np.linspace(0.0, 0.5, 501), td + np.linspace(-0.02, 0.02, 41)])
    costs = [cost(t) for t in grid[grid >= 0.0]]
    td = float(grid[grid >= 0.0][int(np.argmin(costs))])
    return k0, f0, d0, td


def fit_model(est: FrfEstimate, f_max_hz: float | None = None) -> ModelFit:
    """Weighted (1/σ̂_nl) fit of the second-order-plus-delay model to ``est.g_bla`` (lines up
    to ``f_max_hz``, all by default); a few restarts around the heuristic start (D × ½, 1, 2)
    and the lowest cost wins."""
    sel = np.ones(est.freq_hz.shape, dtype=bool) if f_max_hz is None else est.freq_hz <= f_max_hz
    freq, g = est.freq_hz[sel], est.g_bla[sel]
    if freq.size < 3:
        raise ValueError(f"need ≥ 3 lines to fit 4 real parameters to complex data (got {freq.size})")
    wts = fit_weights(est.sigma_nl[sel], g)
    k0, f00, d00, td0 = initial_guess(freq, g, wts)

    def resid(x: np.ndarray) -> np.ndarray:
        e = wts * (model_frf(freq, k0 * x[0], x[1], x[2], x[3]) - g)
        return np.concatenate([e.real, e.imag])

    lb = [1e-6, 1e-6 * freq[0], 1e-4, -1.0]
    ub = [1e6, 1e3 * freq[-1], 20.0, 1.0]
    best = None
    for d_start in (d00, 0.5 * d00, min(2.0 * d00, 10.0)):
        x_start = np.clip([1.0, f00, d_start, td0], np.array(lb) * 1.0001, np.array(ub) * 0.9999)
        sol = least_squares(resid, x_start, bounds=(lb, ub), x_scale="jac", xtol=1e-12, ftol=1e-12,
                            gtol=1e-12, max_nfev=2000)
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    x = best.x
    dof = max(2 * freq.size - 4, 1)
    s2 = 2.0 * best.cost / dof
    J = best.jac
    cov_x = s2 * np.linalg.pinv(J.T @ J)
    scale = np.array([k0, 1.0, 1.0, 1.0])
    cov = cov_x * np.outer(scale, scale)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    k, f0, dmp, td = float(k0 * x[0]), float(x[1]), float(x[2]), float(x[3])
    bw = bandwidth_hz(f0, dmp)
    # Delta method for the bandwidth (a function of f0 and D only).
    hf, hd = 1e-6 * f0, 1e-6 * max(dmp, 1e-3)
    grad = np.array([
        (bandwidth_hz(f0 + hf, dmp) - bandwidth_hz(f0 - hf, dmp)) / (2 * hf),
        (bandwidth_hz(f0, dmp + hd) - bandwidth_hz(f0, dmp - hd)) / (2 * hd),
    ])
    bw_se = float(np.sqrt(max(grad @ cov[1:3, 1:3] @ grad, 0.0)))
    return ModelFit(
        k_rad_per_nm=k, f0_hz=f0, damping=dmp, delay_s=td,
        k_rad_per_nm_se=float(se[0]), f0_hz_se=float(se[1]), damping_se=float(se[2]), delay_s_se=float(se[3]),
        bandwidth_hz=bw, bandwidth_hz_se=bw_se, residual_variance=float(s2), covariance=cov,
    )
