"""A small discrete-time test plant: the paper's identified tip model per axis (test oracle).

``G(s) = e^{−s T_d} K ω0² / (s² + 2 D ω0 s + ω0²)`` discretised exactly (ZOH) with
scipy.signal.cont2discrete, the delay as an integer number of samples on the input.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy import signal

AIR = {"K": 9.8e5, "f0_hz": 4.8, "D": 0.035, "Td_s": 0.048}
WATER = {"K": 8.3e5, "f0_hz": 2.9, "D": 0.40, "Td_s": 0.015}


@dataclass
class AxisPlant:
    """One tip angle driven by one torque component: ``y[k] = C x[k]``, ``x[k+1] = A x[k] + B u[k−nd]``."""

    K: float
    f0_hz: float
    D: float
    Td_s: float
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        w0 = 2 * np.pi * self.f0_hz
        a = np.array([[0.0, 1.0], [-(w0**2), -2 * self.D * w0]])
        b = np.array([[0.0], [self.K * w0**2]])
        c = np.array([[1.0, 0.0]])
        self.ad, self.bd, self.cd, _, _ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), self.dt_s, "zoh")
        self.nd = round(self.Td_s / self.dt_s)
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros(2)
        self.buf: deque[float] = deque([0.0] * self.nd)

    @property
    def y(self) -> float:
        return float(self.cd[0] @ self.x)

    @property
    def rate(self) -> float:
        return float(self.x[1])

    def step(self, u: float) -> None:
        self.buf.append(float(u))
        u_del = self.buf.popleft()
        self.x = self.ad @ self.x + self.bd[:, 0] * u_del

    def frf(self, f_hz: np.ndarray) -> np.ndarray:
        """G(e^{jωT}) = C (zI − A)⁻¹ B z^{−nd} at ``f_hz`` (rad/(N m)), from the state space itself."""
        z = np.exp(2j * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float)) * self.dt_s)
        return np.array([(self.cd @ np.linalg.solve(zk * np.eye(2) - self.ad, self.bd))[0, 0] * zk ** (-self.nd)
                         for zk in z])

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        """(num, den) in z⁻¹-free descending powers of z, delay included."""
        num, den = signal.ss2tf(self.ad, self.bd, self.cd, np.zeros((1, 1)))
        num = np.trim_zeros(num[0], "f")
        den = np.concatenate([den, np.zeros(self.nd)])  # z^{-nd}: multiply den by z^nd
        return num, den


def stiffened(preset: dict, factor: float, dt_s: float = 0.01) -> AxisPlant:
    """The preset with its static gain divided by ``factor`` (a stiffer wire, same ω0, D, T_d)."""
    return AxisPlant(preset["K"] / factor, preset["f0_hz"], preset["D"], preset["Td_s"], dt_s)


R_WH_DEFAULT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def make_state(t_s: float, alpha: float, beta: float, alpha_ref: float, beta_ref: float,
               r_wh: np.ndarray = R_WH_DEFAULT, omega_body: np.ndarray | None = None,
               alpha_rate: float = 0.0, beta_rate: float = 0.0, pose_valid: bool = True):
    """A ControlState for tests (n_w from the angles, tip at the origin)."""
    from control.controllers.base import ControlState
    from control.frames import n_from_angles

    return ControlState(
        t_s=t_s, alpha_rad=alpha, beta_rad=beta, alpha_rate_rad_s=alpha_rate, beta_rate_rad_s=beta_rate,
        n_w=n_from_angles(alpha, beta, r_wh), omega_body_rad_s=np.zeros(3) if omega_body is None else omega_body,
        r_wh=r_wh, p_w_m=np.zeros(3), alpha_ref_rad=alpha_ref, beta_ref_rad=beta_ref, pose_valid=pose_valid,
    )
