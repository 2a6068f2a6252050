"""Live torque headroom: the largest torque realisable within the current limits, per direction.

Issue 18 item 1 (docs/architecture.md §2; paper Sec. "Convex Current Allocation under
Constraints").  At a pose, ``Λ(n, p)`` (3, C) maps currents to control torques in the plane
``n⊥`` (``nᵀΛ = 0``).  For each unit direction ``û ⟂ n``:

- constrained (nullspace) allocation reaches the whole zonotope ``Z = {Λ i : |i_k| ≤ ī_k}``,
  so its headroom is Z's radial function ``ρ(û) = max {s : s û ∈ Z}``: with the generators
  ``g_k = ī_k Λ e_k``, Z's edges are parallel to the g_k, its in-plane facet normals are
  ``w_k = n × g_k / ‖n × g_k‖`` with support values ``h_k = Σ_j |w_k · g_j|``, and
  ``ρ(û) = min_k h_k / |w_k · û|`` (also never above the support ``Σ_j |û · g_j|``, which
  settles the degenerate case of collinear generators);
- pinv allocation realises ``s û`` with ``i = s Λ⁺ û``, so its headroom is
  ``min_k ī_k / |(Λ⁺ û)_k|`` (0 where Λ cannot realise û at all).

This is the ε → 0 limit of Eq. regularized_allocation: at ε = 1e-6 the allocator realises
these torques up to a relative residual of order 1e-5.  Each coil's margin is ``ī_k − |i_k|``.
Units: N m, A; Λ, n and the directions in one frame (the model's in the loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.frames import skew

__all__ = [
    "HEADROOM_DIRECTIONS",
    "TorqueHeadroom",
    "headroom_at_pose",
    "headroom_directions",
    "torque_headroom",
    "zonotope_facets",
    "zonotope_radial_nm",
]

HEADROOM_DIRECTIONS = 36
# Directions must be ⟂ n to within this (unit vectors); Λ must satisfy ‖nᵀΛ‖ ≤ this · ‖Λ‖.
PERP_TOL = 1e-6
# A pinv realisation counts only where ‖ΛΛ⁺û − û‖ ≤ this (û in the range of Λ).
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


def headroom_directions(e1: np.ndarray, e2: np.ndarray, count: int = HEADROOM_DIRECTIONS) -> np.ndarray:
    """``count`` unit directions ``cos θ_j e1 + sin θ_j e2``, ``θ_j = 2π j / count`` (D, 3):
    with the body axes e_Bx, e_By (in W) these are the polar angles of the body frame."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    e1 = np.asarray(e1, dtype=float)
    e2 = np.asarray(e2, dtype=float)
    theta = np.arange(count) * (2.0 * np.pi / count)
    return np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2


def torque_headroom(lam: np.ndarray, n: np.ndarray, directions: np.ndarray, i_limit_a: float | np.ndarray,
                    currents_a: np.ndarray | None = None) -> TorqueHeadroom:
    """Headroom at a pose (see the module docstring).

    ``lam`` Λ (3, C) N m/A; ``n`` the tip direction (3,) and ``directions`` (D, 3) unit
    vectors ⟂ n, both in Λ's frame; ``i_limit_a`` ī (scalar, or (C,) per coil) > 0;
    ``currents_a`` (C,) the present currents for the margins (zero if None).
    """
    m = np.asarray(lam, dtype=float)
    if m.ndim != 2 or m.shape[0] != 3 or not np.isfinite(m).all():
        raise ValueError(f"lam must be a finite (3, C) matrix, got shape {np.shape(lam)}")
    c = m.shape[1]
    nv = np.asarray(n, dtype=float)
    if nv.shape != (3,) or not np.isfinite(nv).all() or abs(float(nv @ nv) - 1.0) > 1e-9:
        raise ValueError("n must be a finite unit 3-vector")
    u = np.asarray(directions, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3 or not np.isfinite(u).all():
        raise ValueError(f"directions must be finite (D, 3), got shape {np.shape(directions)}")
    if np.abs((u * u).sum(axis=1) - 1.0).max(initial=0.0) > 1e-9 or np.abs(u @ nv).max(initial=0.0) > PERP_TOL:
        raise ValueError("directions must be unit vectors perpendicular to n")
    lim = np.broadcast_to(np.asarray(i_limit_a, dtype=float), (c,))
    if not np.isfinite(lim).all() or (lim <= 0.0).any():
        raise ValueError(f"i_limit_a must be finite current limits > 0 A, got {i_limit_a!r}")
    scale = float(np.abs(m).max())
    if scale == 0.0:
        zero = np.zeros(u.shape[0])
        return TorqueHeadroom(u, zero, zero.copy(), lim - _abs_currents(currents_a, c))
    if float(np.linalg.norm(nv @ m)) > PERP_TOL * float(np.linalg.norm(m)):
        raise ValueError("lam does not satisfy nᵀΛ = 0 for this n (Λ and n in different frames?)")

    torque_max = zonotope_radial_nm(*zonotope_facets(m, nv, lim), u)

    # pinv: i = s Λ⁺ û within the limits, where Λ realises û at all
    p = np.linalg.pinv(m, rcond=1e-9) @ u.T  # (C, D): currents per N m along each û
    realised = m @ p - u.T
    in_range = np.sqrt((realised * realised).sum(axis=0)) <= RANGE_TOL
    worst = (np.abs(p) / lim[:, None]).max(axis=0)
    with np.errstate(divide="ignore"):
        torque_pinv = np.where(in_range & (worst > 0.0), 1.0 / worst, 0.0)
    return TorqueHeadroom(u, torque_max, np.minimum(torque_pinv, torque_max), lim - _abs_currents(currents_a, c))


def headroom_at_pose(lam_m: np.ndarray, n_w: np.ndarray, r_wb: np.ndarray, r_wm: np.ndarray,
                     i_limit_a: float | np.ndarray, currents_a: np.ndarray | None = None,
                     count: int = HEADROOM_DIRECTIONS) -> TorqueHeadroom:
    """The loop's headroom, directions in W: ``count`` directions at the body frame's polar
    angles (``headroom_directions`` of e_Bx, e_By, the first two columns of ``r_wb`` (3, 3),
    whose third is n_w), with Λ (3, C) from the model's frame M rotated to W by ``r_wm``
    (torques rotate, currents do not)."""
    r_wb = np.asarray(r_wb, dtype=float)
    lam_w = np.asarray(r_wm, dtype=float) @ np.asarray(lam_m, dtype=float)
    return torque_headroom(lam_w, n_w, headroom_directions(r_wb[:, 0], r_wb[:, 1], count), i_limit_a, currents_a)


def zonotope_facets(lam: np.ndarray, n: np.ndarray, i_limit_a: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                     np.ndarray]:
    """The torque zonotope ``Z = {Λ i : |i_k| ≤ ī_k}`` in the plane n⊥ (n unit, ``nᵀΛ = 0``):
    its generators ``g`` (3, C) N m, the unit in-plane normals ``w`` (F, 3) of its edges
    (``n × g_k``, zero generators left out) and its support values ``h`` (F,) N m on them."""
    g = np.asarray(lam, dtype=float) * np.asarray(i_limit_a, dtype=float)  # columns g_k = ī_k Λ e_k
    w = (skew(n) @ g).T
    wn = np.sqrt((w * w).sum(axis=1))
    keep = wn > 1e-12 * float(wn.max())
    w = w[keep] / wn[keep, None]
    return g, w, np.abs(w @ g).sum(axis=1)


def zonotope_radial_nm(g: np.ndarray, w: np.ndarray, h: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Z's radial function (N m) along unit directions (D, 3) in its plane:
    ``min(min_k h_k / |w_k · û|, Σ_j |û · g_j|)`` (a facet parallel to û does not bound it)."""
    wu = np.abs(w @ directions.T)  # (F, D)
    ok = wu > 1e-12
    ratio = np.where(ok, h[:, None] / np.where(ok, wu, 1.0), np.inf)
    return np.minimum(ratio.min(axis=0, initial=np.inf), np.abs(directions @ g).sum(axis=1))


def _abs_currents(currents_a: np.ndarray | None, c: int) -> np.ndarray:
    if currents_a is None:
        return np.zeros(c)
    i = np.asarray(currents_a, dtype=float)
    if i.shape != (c,) or not np.isfinite(i).all():
        raise ValueError(f"currents_a must be finite with shape ({c},), got {np.shape(currents_a)}")
    return np.abs(i)
