"""What the telemetry frame reports about the written currents, by the controller's model.

Pure functions on one period's values: field and gradient at the tip, the relative torque
residual a clipped pseudo-inverse would leave, the moment of the gradient force about the
pivot per torque (paper Eq. effective_torque: ``τ_c = m × b + ℓ n × f``), and the angle
between field and dipole.  Vectors in M (the model frame) unless named ``_w``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class CurrentDiagnostics:
    """Field, gradient and torque figures of the written currents."""

    b_m_t: np.ndarray
    """Field at the tip in M (T)."""
    g5_m_t_per_m: np.ndarray
    """Gradient 5-vector in M (T/m)."""
    clip_residual_rel: float
    """‖Λ clip(i_pinv, ±ī) − τ‖ / ‖τ‖ (0 without a torque command)."""
    force_moment_ratio: float
    """‖ℓ n × f‖ / ‖τ_c‖ (0 without torque)."""


def current_diagnostics(a_mat: np.ndarray, lam: np.ndarray | None, i_cmd_a: np.ndarray, i_pinv_a: np.ndarray,
                        tau_m_nm: np.ndarray, n_m: np.ndarray, m_abs_am2: float,
                        limit_a: float) -> CurrentDiagnostics:
    """Diagnostics of currents ``i_cmd_a`` at a pose with actuation matrix ``a_mat`` (8, C) and
    allocation matrix ``lam`` = Λ (3, C, the lever arm inside) in M."""
    bg = a_mat @ i_cmd_a
    b_m, g5 = bg[:3], bg[3:]
    clip_res = 0.0
    ratio = 0.0
    tn = math.sqrt(float(tau_m_nm @ tau_m_nm))
    if tn > 0.0 and lam is not None:
        r = lam @ np.minimum(np.maximum(i_pinv_a, -limit_a), limit_a) - tau_m_nm
        clip_res = math.sqrt(float(r @ r)) / tn
        # τ_c = Λ i (Λ = J M A, linear in the currents); its force part ℓ n × f = τ_c − |m| n × b
        tx, ty, tz = (lam @ i_cmd_a).tolist()
        tc = math.sqrt(tx * tx + ty * ty + tz * tz)
        if tc > 0.0:
            nx, ny, nz = n_m.tolist()
            bx, by, bz = b_m.tolist()
            fx = tx - m_abs_am2 * (ny * bz - nz * by)
            fy = ty - m_abs_am2 * (nz * bx - nx * bz)
            fz = tz - m_abs_am2 * (nx * by - ny * bx)
            ratio = math.sqrt(fx * fx + fy * fy + fz * fz) / tc
    return CurrentDiagnostics(b_m, g5, clip_res, ratio)


def angle_deg(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    """Angle between two 3-vectors (deg); 0 if either is zero."""
    na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    nb = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    if na == 0.0 or nb == 0.0:
        return 0.0
    c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb)
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))
