"""The twin's true-pose history: a ring of (substep index, magnet centre (3) m, axis (3)) rows in
the holder frame H, one per physics substep, read back at past times by the cameras and the
noise-free pose path (linear interpolation between substeps, axis renormalised)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PoseFrame:
    """A delivered pose measurement (noise-free twin pose path): capture time, magnet centre (m)
    and axis in H."""

    t_capture_s: float
    p_h_m: np.ndarray
    n_h: np.ndarray
    index: int


class PoseHistory:
    """Ring buffer of ``length`` rows ``(k, p_h (3), n_h (3))``; ``dt_s`` is the substep."""

    def __init__(self, length: int, dt_s: float) -> None:
        self.length = length
        self.dt_s = dt_s
        self._rows = np.zeros((length, 7))
        self._count = 0

    def record(self, rows: list[tuple[float, ...]]) -> None:
        i0 = self._count % self.length
        n = len(rows)
        if i0 + n <= self.length:
            self._rows[i0 : i0 + n] = rows
        else:
            self._rows[(self._count + np.arange(n)) % self.length] = rows
        self._count += n

    def pose_at(self, t_s: float, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Magnet centre (3,) m and axis (3,) in H at ``t_s``; up to one substep after the newest
        row gives the newest; later (``now_s`` in the message) or older than the ring → ValueError."""
        x = t_s / self.dt_s
        k_new = int(self._rows[(self._count - 1) % self.length, 0])
        k_old = int(self._rows[max(self._count - self.length, 0) % self.length, 0])
        if x > k_new + 1.0 + 1e-6:
            raise ValueError(f"pose at t = {t_s:.6f} s requested, physics is at {now_s:.6f} s (sync first)")
        x = min(x, float(k_new))
        if x < k_old - 1e-9:
            raise ValueError(f"pose at t = {t_s:.6f} s is older than the history ({k_old * self.dt_s:.6f} s)")
        k0 = min(math.floor(x), k_new)
        u = x - k0
        r0 = self._rows[k0 % self.length] if self._count > 1 else self._rows[0]
        if u < 1e-9 or k0 == k_new:
            return r0[1:4].copy(), r0[4:7].copy()
        r1 = self._rows[(k0 + 1) % self.length]
        p = (1 - u) * r0[1:4] + u * r1[1:4]
        nn = (1 - u) * r0[4:7] + u * r1[4:7]
        return p, nn / np.linalg.norm(nn)
