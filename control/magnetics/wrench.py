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

    Evaluated as ``skew(n) (|m| A_b + ℓ M_g(m) A_g)`` (m = |m| n, one cross-product matrix).
    """
    n = np.asarray(n, dtype=float)
    m = m_abs_am2 * n
    return skew(n) @ (m_abs_am2 * a_8x3[:3] + lever_m * (m_g(m) @ a_8x3[3:]))


def allocation_matrix(n: np.ndarray, p: np.ndarray, model: MpemModel, m_abs: float, lever_m: float) -> np.ndarray:
    """``Λ(n, p)`` (3, C), N m per A; n, p and the torque in the model's (MPEM) frame (Eq. current_to_torque)."""
    return allocation_from_actuation(model.actuation_matrix(np.asarray(p, dtype=float)), n, m_abs, lever_m)
