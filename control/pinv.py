"""The Moore–Penrose pseudoinverse of a (3, C) allocation matrix for the 100 Hz loop.

``Λ⁺ y`` with a relative rank tolerance (``PINV_RTOL``): the loop's Λ (3, 3) has rank 2
(``nᵀΛ = 0``, paper Eq. current_to_torque; docs/architecture.md §2) and takes the closed form
``pinv_rank2`` in plain floats; any other (3, C) the SVD (LAPACK's ``dgesdd``, called directly).
Results as lists for ``control.allocation`` (a few coils: no numpy call overhead per period).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dgesdd as _dgesdd

__all__ = ["PINV_RTOL", "RANK2_MIN_SEPARATION", "pinv_apply", "pinv_lists", "pinv_parts", "pinv_rank2", "svd"]

# Singular values below PINV_RTOL · σ_max are treated as zero (Λ has rank 2 by construction,
# its third singular value is ~1e-16 σ_max).
PINV_RTOL = 1e-9


def svd(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``m = U S Vᵀ`` (full U, Vᵀ): LAPACK's divide-and-conquer SVD (the routine behind
    ``np.linalg.svd``) called directly -- a third of numpy's wrapper time on a (3, C) matrix."""
    u, s, vt, info = _dgesdd(m)
    if info != 0:  # not converged (or a bad argument): numpy's path, which raises LinAlgError
        return np.linalg.svd(m)
    return u, s, vt


def pinv_parts(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """SVD ``m = U S Vᵀ`` and the numerical rank under ``PINV_RTOL``."""
    u, s, vt = svd(m)
    sl = s.tolist()
    rank = sum(v > PINV_RTOL * sl[0] for v in sl) if sl[0] > 0.0 else 0
    return u, s, vt, rank


def pinv_apply(u: np.ndarray, s: np.ndarray, vt: np.ndarray, rank: int, y: np.ndarray) -> np.ndarray:
    if rank == 0:
        return np.zeros(vt.shape[1])
    return vt[:rank].T @ ((u[:, :rank].T @ y) / s[:rank])


# The closed-form rank-2 pseudoinverse (``pinv_rank2``) is used where σ₂/σ₁ ≥ this and
# σ₁² − σ₂² ≥ this² ‖Λ‖_F² (its rounding then stays below 1e-11 relative); elsewhere the SVD.
RANK2_MIN_SEPARATION = 1e-4


def pinv_rank2(r: list[list[float]], y: list[float]) -> tuple[list[float], float] | None:
    """``(Λ⁺ y, σ₁)`` for a (3, 3) Λ (rows ``r``) of numerical rank 2, in closed form; None if Λ
    is not of rank 2 under ``PINV_RTOL`` or too close to the cases the formula does not resolve
    (``RANK2_MIN_SEPARATION``): the caller then takes the SVD.

    The cross products of the rows are the columns of ``adj Λ``; at rank 2 that is
    ``σ₁σ₂ z wᵀ`` (z, w: unit right and left null vectors), and its squared norm
    ``P = σ₁²σ₂² + σ₃²(σ₁² + σ₂²)``, with ``F = ‖Λ‖_F² = σ₁² + σ₂² + σ₃²`` and
    ``|det Λ| = σ₁σ₂σ₃``.  So ``σ₃ ≈ |det Λ| / √P`` decides the rank and σ₁² is the larger root
    of ``λ² − Fλ + P``.  Then ``M = Λ + σ₁ w zᵀ`` is invertible with singular values σ₁, σ₂, σ₁
    and ``Λ⁺ = M⁻¹ − z wᵀ / σ₁``; M⁻¹y by Cramer's rule.  No numpy or LAPACK call: in the loop,
    after the period's other work, those cost several times their warm time."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = r
    # the columns of adj Λ: r1 × r2, r2 × r0, r0 × r1
    u0, u1, u2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    v0, v1, v2 = c1 * a2 - c2 * a1, c2 * a0 - c0 * a2, c0 * a1 - c1 * a0
    q0, q1, q2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    nu, nv, nq = u0 * u0 + u1 * u1 + u2 * u2, v0 * v0 + v1 * v1 + v2 * v2, q0 * q0 + q1 * q1 + q2 * q2
    p = nu + nv + nq
    f = (a0 * a0 + a1 * a1 + a2 * a2) + (b0 * b0 + b1 * b1 + b2 * b2) + (c0 * c0 + c1 * c1 + c2 * c2)
    sep = RANK2_MIN_SEPARATION
    disc = f * f - 4.0 * p
    if not (p > 0.0 and disc >= sep * sep * f * f):
        return None
    s1sq = 0.5 * (f + math.sqrt(disc))
    if p < sep * sep * s1sq * s1sq:              # σ₂² = P / σ₁² below sep² σ₁²
        return None
    det = a0 * u0 + a1 * u1 + a2 * u2
    if det * det > PINV_RTOL * PINV_RTOL * s1sq * p:   # σ₃ > PINV_RTOL σ₁: rank 3
        return None
    s1 = math.sqrt(s1sq)
    # z: the largest adjugate column, unit; w_k = z · (adj column k) / (σ₁σ₂), unit
    if nu >= nv and nu >= nq:
        k = 1.0 / math.sqrt(nu)
        z0, z1, z2 = u0 * k, u1 * k, u2 * k
    elif nv >= nq:
        k = 1.0 / math.sqrt(nv)
        z0, z1, z2 = v0 * k, v1 * k, v2 * k
    else:
        k = 1.0 / math.sqrt(nq)
        z0, z1, z2 = q0 * k, q1 * k, q2 * k
    w0, w1, w2 = z0 * u0 + z1 * u1 + z2 * u2, z0 * v0 + z1 * v1 + z2 * v2, z0 * q0 + z1 * q1 + z2 * q2
    k = 1.0 / math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    w0, w1, w2 = w0 * k, w1 * k, w2 * k
    # M = Λ + σ₁ w zᵀ, rows m_i = r_i + σ₁ w_i z
    ma0, ma1, ma2 = a0 + s1 * w0 * z0, a1 + s1 * w0 * z1, a2 + s1 * w0 * z2
    mb0, mb1, mb2 = b0 + s1 * w1 * z0, b1 + s1 * w1 * z1, b2 + s1 * w1 * z2
    mc0, mc1, mc2 = c0 + s1 * w2 * z0, c1 + s1 * w2 * z1, c2 + s1 * w2 * z2
    e0, e1, e2 = mb1 * mc2 - mb2 * mc1, mb2 * mc0 - mb0 * mc2, mb0 * mc1 - mb1 * mc0
    g0, g1, g2 = mc1 * ma2 - mc2 * ma1, mc2 * ma0 - mc0 * ma2, mc0 * ma1 - mc1 * ma0
    h0, h1, h2 = ma1 * mb2 - ma2 * mb1, ma2 * mb0 - ma0 * mb2, ma0 * mb1 - ma1 * mb0
    y0, y1, y2 = y
    inv_det = 1.0 / (ma0 * e0 + ma1 * e1 + ma2 * e2)
    wy = (w0 * y0 + w1 * y1 + w2 * y2) / s1
    return [(e0 * y0 + g0 * y1 + h0 * y2) * inv_det - z0 * wy,
            (e1 * y0 + g1 * y1 + h1 * y2) * inv_det - z1 * wy,
            (e2 * y0 + g2 * y1 + h2 * y2) * inv_det - z2 * wy], s1


def pinv_lists(m: np.ndarray, y: list[float], rows: list[list[float]] | None = None
                ) -> tuple[list[float], float, int]:
    """``(Λ⁺ y, σ_max, rank)`` for ``Λ = m`` (3, C), y as a list: a (3, 3) Λ of rank 2 (the
    loop's, ``nᵀΛ = 0``) in closed form from its rows (``pinv_rank2``), else the SVD, then the
    product in plain floats (a few coils: no numpy call overhead)."""
    if rows is not None and len(rows[0]) == 3:
        fast = pinv_rank2(rows, y)
        if fast is not None:
            return fast[0], fast[1], 2
    u, s, vt = svd(m)
    sl = s.tolist()
    s0 = sl[0]
    n = m.shape[1]
    if s0 <= 0.0:
        return [0.0] * n, 0.0, 0
    rank = sum(v > PINV_RTOL * s0 for v in sl)
    ul, vl = u.tolist(), vt.tolist()
    y0, y1, y2 = y
    x = [0.0] * n
    for k in range(rank):
        c = (ul[0][k] * y0 + ul[1][k] * y1 + ul[2][k] * y2) / sl[k]
        vk = vl[k]
        for j in range(n):
            x[j] += c * vk[j]
    return x, s0, rank
