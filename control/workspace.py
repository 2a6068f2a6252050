"""Current-limited workspace: the torque and field realisable in every direction within ±ī.

The paper's motivation for constrained allocation (Sec. "Convex Current Allocation under
Constraints"): with ``‖i‖∞ ≤ ī`` the realisable torques are the zonotope
``Z = {Λ i : ‖i‖∞ ≤ ī}`` in the plane ``n⊥`` (generators ``g_k = ī Λ e_k``), and the
realisable fields the zonotope ``{A_b i}`` in R³.  Pseudoinverse allocation only reaches the
part of Z where ``‖Λ⁺τ‖∞ ≤ ī``; allocation that may use the nullspace (Eq.
nullspace_current_norm) reaches all of Z.  The figures here are the largest magnitudes
realisable in *every* direction (the inradius about the origin):

- pinv: ``min_{u ⟂ n} ī / ‖Λ⁺u‖∞ = ī / max_k ‖(Λ⁺ [e1 e2])_k‖₂``;
- exact (nullspace used): ``min_j h(ŵ_j)`` over the facet normals ``ŵ_j ⟂ g_j`` of Z, with the
  support function ``h(w) = Σ_k |w·g_k|``;
- field: the same for the 3-D field zonotope, facet normals ``g_j × g_k``.

Units: torques N m, fields T, currents A; Λ and n in one frame (the model's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.headroom import plane_basis, zonotope_2d, zonotope_radial_2d
from control.magnetics import MpemModel, allocation_from_actuation


def pinv_isotropic_torque_nm(lam: np.ndarray, n: np.ndarray, i_max_a: float) -> float:
    """Largest |τ| (N m) that ``Λ⁺τ`` realises within ±ī for every direction ⟂ n."""
    p = np.linalg.pinv(lam, rcond=1e-9) @ plane_basis(n)  # (C, 2): currents per unit torque
    worst = float(np.sqrt((p * p).sum(axis=1)).max())
    return 0.0 if worst == 0.0 else float(i_max_a) / worst


def pinv_max_torque_along_nm(lam: np.ndarray, u: np.ndarray, i_max_a: float) -> float:
    """Largest s ≥ 0 (N m) with ``‖Λ⁺(s û)‖∞ ≤ ī`` (pseudoinverse allocation)."""
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    worst = float(np.abs(np.linalg.pinv(lam, rcond=1e-9) @ u).max())
    return np.inf if worst == 0.0 else float(i_max_a) / worst


def _plane_zonotope(lam: np.ndarray, n: np.ndarray, i_max_a: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                               np.ndarray]:
    """The basis of n⊥ and the torque zonotope's generators, edge normals and support values
    in it (``control.headroom.zonotope_2d``) for a uniform limit ī."""
    e = plane_basis(n)
    m = np.asarray(lam, dtype=float)
    return (e, *zonotope_2d(e.T @ m, np.full(m.shape[1], float(i_max_a))))


def exact_isotropic_torque_nm(lam: np.ndarray, n: np.ndarray, i_max_a: float) -> float:
    """Largest |τ| (N m) realisable with ``‖i‖∞ ≤ ī`` in every direction ⟂ n (inradius of Z)."""
    h = _plane_zonotope(lam, n, i_max_a)[3]
    return float(h.min()) if h.size else 0.0


def exact_max_torque_along_nm(lam: np.ndarray, n: np.ndarray, u: np.ndarray, i_max_a: float) -> float:
    """Largest s ≥ 0 (N m) such that some ``‖i‖∞ ≤ ī`` gives ``Λ i = s û`` (û: u projected on
    n⊥): the radial function of Z (``control.headroom.zonotope_radial_2d``)."""
    e, g, w, h = _plane_zonotope(lam, n, i_max_a)
    c = np.asarray(u, dtype=float) @ e
    return float(zonotope_radial_2d(g, w, h, (c / np.linalg.norm(c))[None, :])[0])


def isotropic_field_t(a_b: np.ndarray, i_max_a: float) -> float:
    """Largest |b| (T) realisable with ``‖i‖∞ ≤ ī`` in every direction of R³ (inradius of the
    field zonotope; what field alignment needs for a free choice of field direction)."""
    g = float(i_max_a) * np.asarray(a_b, dtype=float).T  # (C, 3)
    if g.shape[0] < 3:
        return 0.0
    j, k = np.triu_indices(g.shape[0], 1)
    w = np.cross(g[j], g[k])
    norm = np.linalg.norm(w, axis=1)
    if norm.max() <= 0.0:
        return 0.0
    h = np.abs(w @ g.T).sum(axis=1)
    keep = norm > 1e-12 * norm.max()
    return float((h[keep] / norm[keep]).min())


@dataclass(frozen=True)
class PointFigures:
    """Workspace figures at one point: torques N m (every direction ⟂ n), field T."""

    pinv_torque_nm: float
    exact_torque_nm: float
    field_t: float


def point_figures(model: MpemModel, p_m: np.ndarray, n_m: np.ndarray, m_abs_am2: float, lever_m: float,
                  i_max_a: float) -> PointFigures:
    """The three workspace figures at position p and tip direction n (model frame)."""
    a = model.actuation_matrix(np.asarray(p_m, dtype=float))
    lam = allocation_from_actuation(a, n_m, m_abs_am2, lever_m)
    return PointFigures(
        pinv_isotropic_torque_nm(lam, n_m, i_max_a),
        exact_isotropic_torque_nm(lam, n_m, i_max_a),
        isotropic_field_t(a[:3], i_max_a),
    )


@dataclass(frozen=True)
class WorkspaceMaps:
    """Figures on a grid over the planes ``z_W = d``: arrays (D, Ny, Nx); x_W, y_W in m."""

    distances_m: np.ndarray
    x_w_m: np.ndarray
    y_w_m: np.ndarray
    n_w: np.ndarray
    pinv_torque_nm: np.ndarray
    exact_torque_nm: np.ndarray
    field_t: np.ndarray


def workspace_maps(model: MpemModel, world_from_mpem, n_w: np.ndarray, distances_m: np.ndarray,
                   x_w_m: np.ndarray, y_w_m: np.ndarray, m_abs_am2: float, lever_m: float, i_max_a: float,
                   progress=None) -> WorkspaceMaps:
    """Evaluate ``point_figures`` at every ``(x_W, y_W, d)``; ``world_from_mpem`` is the
    RigidTransform M → W (``cfg.mpem_to_world``); ``progress(k)`` is called after each point."""
    n_w = np.asarray(n_w, dtype=float)
    n_w = n_w / np.linalg.norm(n_w)
    w2m = world_from_mpem.inverse()
    n_m = w2m.apply_vector(n_w)
    d_arr, xs, ys = (np.asarray(v, dtype=float) for v in (distances_m, x_w_m, y_w_m))
    shape = (d_arr.size, ys.size, xs.size)
    pinv, exact, field = np.empty(shape), np.empty(shape), np.empty(shape)
    for a, d in enumerate(d_arr):
        for b, y in enumerate(ys):
            for c, x in enumerate(xs):
                f = point_figures(model, w2m.apply(np.array([x, y, d])), n_m, m_abs_am2, lever_m, i_max_a)
                pinv[a, b, c], exact[a, b, c], field[a, b, c] = f.pinv_torque_nm, f.exact_torque_nm, f.field_t
                if progress is not None:
                    progress(1)
    return WorkspaceMaps(d_arr, xs, ys, n_w, pinv, exact, field)
