"""Current-amplifier model of the twin: closed current loop, voltage-limited slew, field gain
saturation (docs/architecture.md §3; paper Sec. Electromagnetic Navigation System: −3 dB at 24.5 Hz for 5 A).

Per coil the closed loop is second order in the current ``i`` and its rate ``w = di/dt``,
``ẇ = ωn² (u − i) − 2ζ ωn w`` (ζ = 1/√2: Butterworth, −3 dB exactly at ωn), discretised
exactly for a zero-order-held setpoint ``u``.  The coil, ``L di/dt = v − R i`` with
``|v| ≤ V_bus``, bounds the rate: ``(−V_bus − R i)/L ≤ w ≤ (V_bus − R i)/L``; where this binds the
step falls back to a trapezoidal update with the limited rate (the bandwidth then drops with
the amplitude).  Low-frequency equivalent delay of the loop: ``2ζ/ωn`` (9.2 ms at 24.5 Hz).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm


def loop_discretisation(bandwidth_hz: float, damping_ratio: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation ``x⁺ = Φ x + Γ u`` of the loop, x = [i, di/dt]: (Φ (2, 2), Γ (2,))."""
    wn = 2.0 * math.pi * bandwidth_hz
    a = np.array([[0.0, 1.0], [-(wn**2), -2.0 * damping_ratio * wn]])
    b = np.array([0.0, wn**2])
    m = np.zeros((3, 3))
    m[:2, :2] = a * dt_s
    m[:2, 2] = b * dt_s
    e = expm(m)
    return e[:2, :2], e[:2, 2]


def loop_response(f_hz: np.ndarray, bandwidth_hz: float, damping_ratio: float) -> np.ndarray:
    """Small-signal commanded → actual current response ωn² / (s² + 2ζωn s + ωn²) at f (complex)."""
    wn = 2.0 * math.pi * bandwidth_hz
    s = 2j * math.pi * np.asarray(f_hz, dtype=float)
    return wn**2 / (s**2 + 2.0 * damping_ratio * wn * s + wn**2)


def loop_equivalent_delay_s(bandwidth_hz: float, damping_ratio: float) -> float:
    """Low-frequency group delay of the loop, ``2ζ/ωn`` (s)."""
    return 2.0 * damping_ratio / (2.0 * math.pi * bandwidth_hz)


def effective_current_a(currents_a: np.ndarray, knee_a: float, width_a: float) -> np.ndarray:
    """Gain saturation: the current the field "sees" (A), per coil.

    Identity for ``|i| ≤ knee``; beyond, ``sign(i) (knee + w tanh((|i| − knee)/w))`` — smooth
    (C², the tanh matches value, slope 1 and curvature 0 at the knee), strictly monotonic and
    bounded.  With knee 40 A and w = 4.5 A the field at 45 A is that of 43.6 A (−3.1 %).
    """
    i = np.asarray(currents_a, dtype=float)
    mag = np.abs(i)
    over = np.maximum(mag - knee_a, 0.0)
    sat = np.where(mag > knee_a, knee_a + width_a * np.tanh(over / width_a), mag)
    return np.sign(i) * sat
