"""Current-amplifier model of the twin: closed current loop, voltage-limited slew, field gain
saturation (docs/architecture.md §3; paper Sec. Electromagnetic Navigation System: −3 dB at 24.5 Hz for 5 A).

Per coil the state is the current ``i`` and its rate ``w = di/dt``, discretised exactly for a
zero-order-held setpoint ``u``.  ``order = 1`` (default): a PI current loop whose zero cancels
the coil's L/R pole closes to first order, ``di/dt = ωc (u − i)``, −3 dB at ωc; ``w`` is then
``ωc (u − i)`` after each step.  ``order = 2``: ``ẇ = ωn² (u − i) − 2ζ ωn w`` (ζ = 1/√2:
Butterworth, −3 dB exactly at ωn).  The coil, ``L di/dt = v − R i`` with ``|v| ≤ V_bus``, bounds
the rate: ``(−V_bus − R i)/L ≤ w ≤ (V_bus − R i)/L``; where this binds the step falls back to a
trapezoidal update with the limited rate (the bandwidth then drops with the amplitude).
Low-frequency equivalent delay: ``1/ωc`` (6.5 ms at 24.5 Hz) for order 1, ``2ζ/ωn`` (9.2 ms) for
order 2.  Why order 1 by default: the paper's identified T_d (15 ms in water) holds the command
hold (5 ms), the amplifier and the camera's latency; a 9.2 ms amplifier would leave the camera
about 1 ms, less than any USB3 camera delivers in (docs/architecture.md §3, delays).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm


def loop_discretisation(bandwidth_hz: float, damping_ratio: float, dt_s: float,
                        order: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation ``x⁺ = Φ x + Γ u`` of the loop, x = [i, di/dt]: (Φ (2, 2), Γ (2,))."""
    wn = 2.0 * math.pi * bandwidth_hz
    if order == 1:
        # i⁺ = a i + (1 − a) u, w⁺ = ωc (u − i⁺) = ωc a (u − i), a = exp(−ωc dt)
        a1 = math.exp(-wn * dt_s)
        return np.array([[a1, 0.0], [-wn * a1, 0.0]]), np.array([1.0 - a1, wn * a1])
    if order != 2:
        raise ValueError(f"amplifier loop order must be 1 or 2, got {order}")
    a = np.array([[0.0, 1.0], [-(wn**2), -2.0 * damping_ratio * wn]])
    b = np.array([0.0, wn**2])
    m = np.zeros((3, 3))
    m[:2, :2] = a * dt_s
    m[:2, 2] = b * dt_s
    e = expm(m)
    return e[:2, :2], e[:2, 2]


def loop_response(f_hz: np.ndarray, bandwidth_hz: float, damping_ratio: float, order: int = 2) -> np.ndarray:
    """Small-signal commanded → actual current response at f (complex): ωc / (s + ωc) (order 1),
    ωn² / (s² + 2ζωn s + ωn²) (order 2)."""
    wn = 2.0 * math.pi * bandwidth_hz
    s = 2j * math.pi * np.asarray(f_hz, dtype=float)
    if order == 1:
        return wn / (s + wn)
    return wn**2 / (s**2 + 2.0 * damping_ratio * wn * s + wn**2)


def loop_equivalent_delay_s(bandwidth_hz: float, damping_ratio: float, order: int = 2) -> float:
    """Low-frequency group delay of the loop (s): ``1/ωc`` (order 1), ``2ζ/ωn`` (order 2)."""
    if order == 1:
        return 1.0 / (2.0 * math.pi * bandwidth_hz)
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
