"""Dipole wrench and the torque allocation matrix (paper Eqs. field_to_torque, jacobian,
current_to_torque; docs/architecture.md §2).  Every quantity in one frame (the model's), SI units."""

from __future__ import annotations

import numpy as np

from control.frames import cross3, skew
from control.magnetics.mpem import MpemModel


def m_b(m_am2: np.ndarray) -> np.ndarray:
    """``M_b(m) = skew(m)``: field (T) → torque (N m)."""
    return skew(m_am2)


def m_g(m_am2: np.ndarray) -> np.ndarray:
    """``M_g(m)`` (3, 5): gradient 5-vector (T/m) → force ``f = ∇(m·b)`` (N)."""
    mx, my, mz = (float(c) for c in m_am2)
    return np.array(
        [
            [mx, my, mz, 0.0, 0.0],
            [0.0, mx, 0.0, my, mz],
            [-mz, 0.0, mx, -mz, my],
        ]
    )


def wrench_matrix(m_am2: np.ndarray) -> np.ndarray:
    """Block-diagonal ``M(m)`` (6, 8) mapping [b; g] to [τ; f]."""
    out = np.zeros((6, 8))
    out[:3, :3] = m_b(m_am2)
    out[3:, 3:] = m_g(m_am2)
    return out


def torque_jacobian(n: np.ndarray, lever_m: float) -> np.ndarray:
    """``J(n) = [I, ℓ skew(n)]`` (3, 6): wrench → effective control torque τ_c (Eq. jacobian)."""
    out = np.zeros((3, 6))
    out[:, :3] = np.eye(3)
    out[:, 3:] = lever_m * skew(n)
    return out


def effective_torque(n: np.ndarray, m_abs_am2: float, lever_m: float, b_t: np.ndarray, g5_t_per_m: np.ndarray):
    """``τ_c = m × b + ℓ n × f`` (N m) with ``f = M_g(m) g``; returns (τ_c, τ, f)."""
    n = np.asarray(n, dtype=float)
    m = m_abs_am2 * n
    tau = cross3(m, b_t)
    f = m_g(m) @ np.asarray(g5_t_per_m, dtype=float)
    return tau + lever_m * cross3(n, f), tau, f


def allocation_from_actuation(a_8x3: np.ndarray, n: np.ndarray, m_abs_am2: float, lever_m: float) -> np.ndarray:
    """``Λ = J(n) M(|m| n) A`` (3, C) from an actuation matrix A (8, C).

    ``J(n) M(|m| n) = |m| skew(n) [I, ℓ M_g(n)]`` (``m = |m| n``, ``M_g`` linear in m): that
    (3, 8) matrix is written out in floats and applied in one product (once per control
    period; ~2× cheaper than composing ``skew`` and ``m_g`` arrays).
    """
    x, y, z = (float(c) for c in n)
    k = float(m_abs_am2)
    c = k * float(lever_m)
    # skew(n) rows times the rows of ℓ M_g(n) = ℓ [[x, y, z, 0, 0], [0, x, 0, y, z], [−z, 0, x, −z, y]].
    xx, yy, zz, xy, xz, yz = c * x * x, c * y * y, c * z * z, c * x * y, c * x * z, c * y * z
    w = np.array([
        [0.0, -k * z, k * y, -yz, -xz, xy, -2.0 * yz, yy - zz],
        [k * z, 0.0, -k * x, 2.0 * xz, yz, zz - xx, xz, -xy],
        [-k * y, k * x, 0.0, -xy, xx - yy, -yz, xy, xz],
    ])
    return w @ np.asarray(a_8x3, dtype=float)


def allocation_matrix(n: np.ndarray, p: np.ndarray, model: MpemModel, m_abs: float, lever_m: float) -> np.ndarray:
    """``Λ(n, p)`` (3, C), N m per A; n, p and the torque in the model's (MPEM) frame (Eq. current_to_torque)."""
    return allocation_from_actuation(model.actuation_matrix(np.asarray(p, dtype=float)), n, m_abs, lever_m)
