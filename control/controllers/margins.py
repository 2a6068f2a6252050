"""Stability margins and closed-loop bandwidth from a sampled open-loop frequency response L(jω).

Used by the gain rule (``control.controllers.design``) and its tests; the response may come from
any loop model (continuous, sampled, with delays).  Frequencies in Hz, margins in dB and degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Margins:
    """Stability margins of a loop (``inf`` when no crossing exists)."""

    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float | None
    phase_crossover_hz: float | None



def stability_margins(freq_hz: np.ndarray, l_frf: np.ndarray) -> Margins:
    """Gain margin (dB, the smallest over all −180° crossings) and phase margin (deg, the
    smallest over all unit-gain crossings) from a densely sampled open-loop response."""
    f = np.asarray(freq_hz, dtype=float)
    mag = np.abs(l_frf)
    ph = np.unwrap(np.angle(l_frf))
    ph -= 2.0 * np.pi * np.round(ph[0] / (2.0 * np.pi))           # L(0) > 0: start near 0
    gm, f_pc = math.inf, None
    # −180° − k·360° crossings
    for k in range(0, 8):
        target = -np.pi - 2.0 * np.pi * k
        d = ph - target
        idx = np.nonzero((d[:-1] > 0) & (d[1:] <= 0))[0]
        for i in idx:
            t = d[i] / (d[i] - d[i + 1])
            m = mag[i] + t * (mag[i + 1] - mag[i])
            g = -20.0 * math.log10(max(m, 1e-300))
            if g < gm:
                gm, f_pc = g, float(f[i] + t * (f[i + 1] - f[i]))
    pm, f_c = math.inf, None
    lm = np.log(np.maximum(mag, 1e-300))
    idx = np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]
    for i in idx:
        t = lm[i] / (lm[i] - lm[i + 1])
        p = ph[i] + t * (ph[i + 1] - ph[i])
        pmi = math.degrees(((p + np.pi) + np.pi) % (2.0 * np.pi) - np.pi)
        if pmi < pm:
            pm, f_c = pmi, float(f[i] + t * (f[i + 1] - f[i]))
    return Margins(float(gm), float(pm), f_c, f_pc)


def closed_loop_bandwidth_hz(freq_hz: np.ndarray, l_frf: np.ndarray) -> float:
    """−3 dB bandwidth of T = L/(1+L) relative to its low-frequency value (the first frequency
    above the lowest grid point where |T| < |T(f_min)|/√2)."""
    t = np.abs(l_frf / (1.0 + l_frf))
    below = np.nonzero(t < t[0] / math.sqrt(2.0))[0]
    if below.size == 0:
        return float(freq_hz[-1])
    i = int(below[0])
    if i == 0:
        return float(freq_hz[0])
    x0, x1 = t[i - 1] - t[0] / math.sqrt(2.0), t[i] - t[0] / math.sqrt(2.0)
    return float(freq_hz[i - 1] + x0 / (x0 - x1) * (freq_hz[i] - freq_hz[i - 1]))


__all__ = ["Margins", "closed_loop_bandwidth_hz", "stability_margins"]
