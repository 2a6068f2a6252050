"""Known plants for the identification tests: the paper's G(s) under a zero-order hold.

The continuous plant ``e^{−s T_d} K ω0² / (s² + 2Dω0 s + ω0²)`` is discretised exactly (ZOH,
``scipy.signal.cont2discrete``) on a fine grid ``dt / FINE`` so that the delay is an integer
number of fine samples (48 ms = 48 × 1 ms); the torque is held for each coarse sample dt and the
angle sampled at the coarse instants — exactly the sampled continuous plant with a fractional
(in coarse samples) delay.  Output noise is white Gaussian on the sampled angle.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.signal import cont2discrete, lfilter

AIR = {"k": 9.8e5, "f0_hz": 4.8, "damping": 0.035, "delay_s": 0.048}
WATER = {"k": 8.3e5, "f0_hz": 2.9, "damping": 0.40, "delay_s": 0.015}

FINE = 10


def second_order_delay_plant(k: float, f0_hz: float, damping: float, delay_s: float, dt_s: float,
                             noise_rad: float, seed: int,
                             input_map: Callable[[np.ndarray], np.ndarray] | None = None
                             ) -> Callable[[np.ndarray], np.ndarray]:
    """``apply_torque(u) → angle`` for the sampled plant (state carried over between calls);
    ``input_map`` is an optional static nonlinearity on the torque (N m → N m)."""
    w0 = 2.0 * np.pi * f0_hz
    dt_f = dt_s / FINE
    n_delay = round(delay_s / dt_f)
    if abs(n_delay * dt_f - delay_s) > 1e-9:
        raise ValueError("delay must be a multiple of dt / FINE")
    b, a, *_ = cont2discrete(([k * w0**2], [1.0, 2.0 * damping * w0, w0**2]), dt_f, method="zoh")
    b, a = np.ravel(b), np.ravel(a)
    rng = np.random.default_rng(seed)
    state = {"zi": np.zeros(max(a.size, b.size) - 1), "buf": np.zeros(n_delay)}

    def apply_torque(u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if input_map is not None:
            u = input_map(u)
        u_f = np.repeat(u, FINE)
        delayed = np.concatenate([state["buf"], u_f])
        state["buf"] = delayed[delayed.size - n_delay:] if n_delay else state["buf"]
        x = delayed[: u_f.size]
        y_f, state["zi"] = lfilter(b, a, x, zi=state["zi"])
        # Sample at the coarse instants n dt: the output at fine index n·FINE is y(t = n dt)
        # for input applied from t = 0; lfilter's y[i] is the state after i input samples with
        # a direct-feed term of zero (ZOH of a strictly proper plant), so y_f[i] = y(i dt_f).
        y = y_f[::FINE]
        return y + noise_rad * rng.standard_normal(y.size)

    return apply_torque
