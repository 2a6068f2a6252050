"""Live torque headroom: the largest torque realisable within the current limits, per direction.

Issue 18 item 1 (docs/architecture.md §2; paper Sec. "Convex Current Allocation under
Constraints").  At a pose, ``Λ(n, p)`` (3, C) maps currents to control torques in the plane
``n⊥`` (``nᵀΛ = 0``).  For each unit direction ``û ⟂ n``:

- constrained (nullspace) allocation reaches the whole zonotope ``Z = {Λ i : |i_k| ≤ ī_k}``,
  so its headroom is Z's radial function ``ρ(û) = max {s : s û ∈ Z}``: with the generators
  ``g_k = ī_k Λ e_k``, Z's edges are parallel to the g_k, its in-plane facet normals are
  ``w_k ⟂ g_k`` (unit) with support values ``h_k = Σ_j |w_k · g_j|``, and
  ``ρ(û) = min_k h_k / |w_k · û|`` (also never above the support ``Σ_j |û · g_j|``, which
  settles the degenerate case of collinear generators);
- pinv allocation realises ``s û`` with ``i = s Λ⁺ û``, so its headroom is
  ``min_k ī_k / |(Λ⁺ û)_k|`` (0 where Λ cannot realise û at all).

Everything is evaluated in coordinates of the plane (``Λ₂ = Eᵀ Λ`` (2, C) for an orthonormal
basis E (3, 2) of n⊥): a few small array operations for all directions at once.

This is the ε → 0 limit of Eq. regularized_allocation: at ε = 1e-6 the allocator realises
these torques up to a relative residual of order 1e-5.  Each coil's margin is ``ī_k − |i_k|``.
Units: N m, A; Λ, n and the directions in one frame (the model's in the loop).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = [
    "HEADROOM_DIRECTIONS",
    "HEADROOM_RATE_HZ",
    "TorqueHeadroom",
    "headroom_at_pose",
    "headroom_directions",
    "pinv_max_torque_2d",
    "plane_basis",
    "torque_headroom",
    "zonotope_2d",
    "zonotope_radial_2d",
]

HEADROOM_DIRECTIONS = 36
# The loop sends the headroom at this rate (Hz; issue 18 asks for at least 20 Hz).
HEADROOM_RATE_HZ = 20.0
# Directions must be ⟂ n to within this (unit vectors); Λ must satisfy ‖nᵀΛ‖ ≤ this · ‖Λ‖.
PERP_TOL = 1e-6
# A pinv realisation counts only where ‖Λ₂Λ₂⁺c − c‖ ≤ this (c in the range of Λ₂).
RANGE_TOL = 1e-6


@dataclass(frozen=True)
class TorqueHeadroom:
    """Headroom at one pose: ``directions`` (D, 3) unit vectors ⟂ n (frame of Λ), the largest
    torque (N m) along each with constrained allocation (``torque_max_nm``) and with pinv
    (``torque_max_pinv_nm``), and each coil's margin to its limit (``coil_margin_a``, A;
    negative if a current exceeds its limit)."""

    directions: np.ndarray
    torque_max_nm: np.ndarray
    torque_max_pinv_nm: np.ndarray
    coil_margin_a: np.ndarray


def plane_basis(n: np.ndarray) -> np.ndarray:
    """Orthonormal basis (3, 2) of the plane ⟂ n."""
    n = np.asarray(n, dtype=float)
    n = n / np.linalg.norm(n)
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)], axis=1)


@lru_cache(maxsize=8)
def _circle(count: int) -> np.ndarray:
    """(count, 2) unit vectors at the angles 2π j / count (read-only)."""
    theta = np.arange(count) * (2.0 * np.pi / count)
    c = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    c.setflags(write=False)
    return c


def headroom_directions(e1: np.ndarray, e2: np.ndarray, count: int = HEADROOM_DIRECTIONS) -> np.ndarray:
    """``count`` unit directions ``cos θ_j e1 + sin θ_j e2``, ``θ_j = 2π j / count`` (D, 3):
    with the body axes e_Bx, e_By (in W) these are the polar angles of the body frame."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    return _circle(count) @ np.stack([np.asarray(e1, dtype=float), np.asarray(e2, dtype=float)])


def zonotope_2d(l2: np.ndarray, i_limit_a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The torque zonotope ``{Λ₂ i : |i_k| ≤ ī_k}`` in plane coordinates (Λ₂ (2, C)): its
    generators ``g`` (C, 2) N m, the unit normals ``w`` (F, 2) of its edges (zero generators
    left out) and its support values ``h`` (F,) N m on them."""
    g = (l2 * i_limit_a).T
    w = np.stack([-g[:, 1], g[:, 0]], axis=1)
    wn = np.sqrt((w * w).sum(axis=1))
    keep = wn > 1e-12 * float(wn.max())
    w = w[keep] / wn[keep, None]
    return g, w, np.abs(w @ g.T).sum(axis=1)


def zonotope_radial_2d(g: np.ndarray, w: np.ndarray, h: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The zonotope's radial function (N m) along unit plane directions c (D, 2):
    ``min(min_k h_k / |w_k · c|, Σ_j |c · g_j|)`` (an edge parallel to c does not bound it)."""
    wc = np.abs(w @ c.T)  # (F, D)
    ok = wc > 1e-12
    ratio = np.where(ok, h[:, None] / np.where(ok, wc, 1.0), np.inf)
    return np.minimum(ratio.min(axis=0, initial=np.inf), np.abs(c @ g.T).sum(axis=1))


def pinv_max_torque_2d(l2: np.ndarray, i_limit_a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Largest s (N m) with ``|(Λ₂⁺ s c)_k| ≤ ī_k`` along unit plane directions c (D, 2); 0 where
    Λ₂ does not realise c.  ``Λ₂⁺ = Λ₂ᵀ (Λ₂Λ₂ᵀ)⁻¹`` in closed form when Λ₂ is well
    conditioned (rank 2), else numpy's SVD pseudoinverse."""
    mm = l2 @ l2.T
    a, b, d = float(mm[0, 0]), float(mm[0, 1]), float(mm[1, 1])
    det = a * d - b * b
    if det > 1e-8 * (a + d) ** 2:
        p = l2.T @ (np.array([[d, -b], [-b, a]]) / det) @ c.T  # (C, D) A per N m
        in_range = True
    else:
        p = np.linalg.pinv(l2, rcond=1e-9) @ c.T
        r = l2 @ p - c.T
        in_range = np.sqrt((r * r).sum(axis=0)) <= RANGE_TOL
    worst = (np.abs(p) / i_limit_a[:, None]).max(axis=0)
    with np.errstate(divide="ignore"):
        return np.where(in_range & (worst > 0.0), 1.0 / worst, 0.0)


def _headroom(l2: np.ndarray, c: np.ndarray, lim: np.ndarray, margins: np.ndarray,
              directions: np.ndarray) -> TorqueHeadroom:
    if not l2.any():
        zero = np.zeros(c.shape[0])
        return TorqueHeadroom(directions, zero, zero.copy(), margins)
    t_max = zonotope_radial_2d(*zonotope_2d(l2, lim), c)
    # pinv's currents lie in the box, so its torque lies in Z: the minimum only drops rounding.
    return TorqueHeadroom(directions, t_max, np.minimum(pinv_max_torque_2d(l2, lim, c), t_max), margins)


def torque_headroom(lam: np.ndarray, n: np.ndarray, directions: np.ndarray, i_limit_a: float | np.ndarray,
                    currents_a: np.ndarray | None = None) -> TorqueHeadroom:
    """Headroom at a pose (see the module docstring).

    ``lam`` Λ (3, C) N m/A; ``n`` the tip direction (3,) and ``directions`` (D, 3) unit
    vectors ⟂ n, both in Λ's frame; ``i_limit_a`` ī (scalar, or (C,) per coil) > 0;
    ``currents_a`` (C,) the present currents for the margins (zero if None).
    """
    m = _as_lam(lam)
    nv = np.asarray(n, dtype=float)
    if nv.shape != (3,) or not np.isfinite(nv).all() or abs(float(nv @ nv) - 1.0) > 1e-9:
        raise ValueError("n must be a finite unit 3-vector")
    u = np.asarray(directions, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3 or not np.isfinite(u).all():
        raise ValueError(f"directions must be finite (D, 3), got shape {np.shape(directions)}")
    if np.abs((u * u).sum(axis=1) - 1.0).max(initial=0.0) > 1e-9 or np.abs(u @ nv).max(initial=0.0) > PERP_TOL:
        raise ValueError("directions must be unit vectors perpendicular to n")
    lim = _limits(i_limit_a, m.shape[1])
    if float(np.linalg.norm(nv @ m)) > PERP_TOL * float(np.linalg.norm(m)):
        raise ValueError("lam does not satisfy nᵀΛ = 0 for this n (Λ and n in different frames?)")
    e = plane_basis(nv)
    c = u @ e
    c /= np.sqrt((c * c).sum(axis=1))[:, None]
    return _headroom(e.T @ m, c, lim, lim - _abs_currents(currents_a, m.shape[1]), u)


def headroom_at_pose(lam_m: np.ndarray, r_wb: np.ndarray, r_wm: np.ndarray, i_limit_a: float | np.ndarray,
                     currents_a: np.ndarray | None = None, count: int = HEADROOM_DIRECTIONS) -> TorqueHeadroom:
    """The loop's headroom, directions in W: ``count`` directions at the body frame's polar
    angles (``headroom_directions`` of e_Bx, e_By, the first two columns of the rotation
    ``r_wb`` (3, 3), whose third is the tip direction n_w that Λ was built for), with Λ (3, C)
    in the model's frame M and ``r_wm`` (3, 3) rotating M to W (torques rotate, currents do not).
    """
    m = _as_lam(lam_m)
    e = np.asarray(r_wb, dtype=float)[:, :2]
    lim = _limits(i_limit_a, m.shape[1])
    c = _circle(count)
    return _headroom((e.T @ np.asarray(r_wm, dtype=float)) @ m, c, lim,
                     lim - _abs_currents(currents_a, m.shape[1]), c @ e.T)


def _as_lam(lam: np.ndarray) -> np.ndarray:
    m = np.asarray(lam, dtype=float)
    if m.ndim != 2 or m.shape[0] != 3 or not np.isfinite(m).all():
        raise ValueError(f"lam must be a finite (3, C) matrix, got shape {np.shape(lam)}")
    return m


def _limits(i_limit_a: float | np.ndarray, c: int) -> np.ndarray:
    lim = np.broadcast_to(np.asarray(i_limit_a, dtype=float), (c,))
    if not np.isfinite(lim).all() or (lim <= 0.0).any():
        raise ValueError(f"i_limit_a must be finite current limits > 0 A, got {i_limit_a!r}")
    return lim


def _abs_currents(currents_a: np.ndarray | None, c: int) -> np.ndarray:
    if currents_a is None:
        return np.zeros(c)
    i = np.asarray(currents_a, dtype=float)
    if i.shape != (c,) or not np.isfinite(i).all():
        raise ValueError(f"currents_a must be finite with shape ({c},), got {np.shape(currents_a)}")
    return np.abs(i)
