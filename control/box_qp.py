"""Exact solvers of the scaled allocation problem ``min ‖Lx − t‖² + ε‖x‖²  s.t. ‖x‖∞ ≤ 1``.

Eq. regularized_allocation of the paper in the variables of ``control/allocation.py``
(``L = Λ/‖Λ‖₂``, ``x = i/ī``, ``t = τ/(‖Λ‖₂ ī)``; docs/architecture.md §2).  With
``H = LᵀL + εI`` and ``b = Lᵀt`` the objective is ``xᵀHx − 2bᵀx + tᵀt``, strictly convex, so a
point is the optimum iff it satisfies the KKT conditions: inside the box, ``(Hx − b)_k = 0``
for every free variable and ``(Hx − b)_k s_k ≤ 0`` for every variable on the bound ``s_k = ±1``.

- ``solve_box_qp``: a primal active-set method in plain floats from a warm start (the previous
  control period's point and working set), ending in that KKT certificate;
- ``solve_box_qp_exact``: all 3^C faces solved in one batched numpy solve, the one of lowest
  objective inside the box (the reference, and the fallback should the active set cycle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from itertools import product

import numpy as np

__all__ = [
    "KKT_TOL",
    "BoxQpSolution",
    "active_set",
    "enumerate_faces",
    "normal_equations",
    "solve_box_qp",
    "solve_box_qp_exact",
    "solve_warm",
    "solve_warm_lists",
    "working_set_of",
]

# KKT certificate: a bound's multiplier counts as negative below −KKT_TOL (1 + ‖b‖∞) (scaled
# problem: ‖L‖₂ = 1, so H's entries are O(1)).  Accepting a multiplier of −δ costs O(δ²) in the
# objective (the optimum is then on the neighbouring face, O(δ) away).
KKT_TOL = 1e-12


@dataclass(frozen=True)
class BoxQpSolution:
    """The optimum ``x`` (C,) of the scaled problem, the bound each variable sits on
    (``working_set``: −1, 0 free, +1), the active-set iterations and how it was found:
    ``warm`` (the warm start's working set was optimal: one reduced solve), ``iterated``
    (more active-set iterations), ``enumerated`` (all faces)."""

    x: np.ndarray
    working_set: tuple[float, ...]
    iterations: int
    status: str


def normal_equations(l_scaled: np.ndarray, t_scaled: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """``H = LᵀL + εI`` (C, C) and ``b = Lᵀt`` (C,) (objective ``xᵀHx − 2bᵀx + tᵀt``)."""
    h = l_scaled.T @ l_scaled
    h.flat[:: h.shape[0] + 1] += eps
    return h, l_scaled.T @ t_scaled


# --------------------------------------------------------------------------------------------
# enumeration of the faces


@lru_cache(maxsize=8)
def _faces(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The faces of the box [−1, 1]^n that have a free variable (each variable free, at −1 or
    at +1; the 2^n corners are handled apart): the fixed values (F, n) (0 where free), the
    identity stack (F, n, n) and the (face, variable) indices of the free entries."""
    combos = np.array([c for c in product((0.0, -1.0, 1.0), repeat=n) if 0.0 in c])
    face_idx, var_idx = np.nonzero(combos == 0.0)
    eye = np.broadcast_to(np.eye(n), (combos.shape[0], n, n)).copy()
    for arr in (combos, eye, face_idx, var_idx):
        arr.setflags(write=False)
    return combos, eye, face_idx, var_idx


@lru_cache(maxsize=8)
def _corners(n: int) -> np.ndarray:
    c = np.array(list(product((-1.0, 1.0), repeat=n)))
    c.setflags(write=False)
    return c


def solve_box_qp_exact(l_scaled: np.ndarray, t_scaled: np.ndarray, eps: float) -> tuple[np.ndarray, float]:
    """Exact ``argmin_x ‖Lx − t‖² + ε‖x‖²  s.t. ‖x‖∞ ≤ 1`` by enumerating the 3^C faces.

    On every face (each variable free, at −1 or at +1) the reduced problem is an unconstrained
    strictly convex QP whose minimiser solves ``H_FF x_F = b_F − H_FB x_B``; the optimum lies in
    the relative interior of some face, where it is that face's minimiser, so it is the face
    minimiser of lowest objective among those inside the box.  Returns (x (C,), objective).
    """
    h, b = normal_equations(l_scaled, t_scaled, eps)
    return enumerate_faces(h, b, l_scaled, t_scaled, eps)


def enumerate_faces(h: np.ndarray, b: np.ndarray, l_scaled: np.ndarray, t_scaled: np.ndarray,
                    eps: float) -> tuple[np.ndarray, float]:
    """``solve_box_qp_exact`` with ``normal_equations`` already evaluated."""
    n = h.shape[0]
    fixed, eye, face_idx, var_idx = _faces(n)
    # Row k of a face's system: H[k] for a free variable, e_k (x_k = its fixed value) otherwise.
    sys = eye.copy()
    sys[face_idx, var_idx] = h[var_idx]
    rhs = fixed.copy()
    rhs[face_idx, var_idx] = b[var_idx]
    x = np.linalg.solve(sys, rhs[:, :, None])[:, :, 0]
    x = np.concatenate([x[(np.abs(x) <= 1.0 + 1e-12).all(axis=1)], _corners(n)])
    x = np.minimum(np.maximum(x, -1.0), 1.0)
    # Objective in residual form (no cancellation when the torque is nearly realised).
    r = x @ l_scaled.T - t_scaled
    obj = (r * r).sum(axis=1) + eps * (x * x).sum(axis=1)
    k = int(np.argmin(obj))
    return x[k].copy(), float(obj[k])


# --------------------------------------------------------------------------------------------
# the active-set method


def _solve_spd(a: list[list[float]], r: list[float]) -> list[float] | None:
    """``a⁻¹ r`` for a small symmetric positive definite ``a`` (Cholesky in plain floats: no
    numpy call overhead for 1–3 unknowns); None if ``a`` is not numerically positive definite."""
    n = len(r)
    if n == 1:
        return [r[0] / a[0][0]] if a[0][0] > 0.0 else None
    if n == 2:
        a00, a01, a11 = a[0][0], a[0][1], a[1][1]
        det = a00 * a11 - a01 * a01
        if a00 <= 0.0 or det <= 0.0:
            return None
        return [(a11 * r[0] - a01 * r[1]) / det, (a00 * r[1] - a01 * r[0]) / det]
    low = [[0.0] * n for _ in range(n)]
    for i in range(n):
        li, ai = low[i], a[i]
        for j in range(i + 1):
            lj = low[j]
            s = ai[j]
            for k in range(j):
                s -= li[k] * lj[k]
            if i == j:
                if s <= 0.0:
                    return None
                li[i] = math.sqrt(s)
            else:
                li[j] = s / lj[j]
    y = [0.0] * n
    for i in range(n):
        s, li = r[i], low[i]
        for k in range(i):
            s -= li[k] * y[k]
        y[i] = s / li[i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= low[k][i] * y[k]
        y[i] = s / low[i][i]
    return y


def active_set(h: list[list[float]], b: list[float], x: list[float], fixed: list[float],
               max_iter: int) -> tuple[list[float], list[float], int] | None:
    """Primal active-set method (Nocedal & Wright, Alg. 16.3) on the box, in place.

    Starts from a feasible ``x`` whose variables with ``fixed[k] = ±1`` sit on that bound
    (0: free).  Each iteration solves the face ``H_FF x_F = b_F − H_FB x_B``, steps towards its
    minimiser up to the first bound crossed (and fixes that variable), or, at the minimiser,
    frees the fixed variable of most negative multiplier.  Returns (x, fixed, iterations) once
    the KKT conditions hold (within ``KKT_TOL``); None after ``max_iter`` iterations or on a
    numerically singular face (the caller enumerates).  Plain floats (C is a few coils).
    """
    n = len(b)
    tol = KKT_TOL * (1.0 + max(map(abs, b)))
    idx = range(n)
    for it in range(1, max_iter + 1):
        free = [k for k in idx if not fixed[k]]
        if free:
            rhs = []
            for i in free:
                hi, v = h[i], b[i]
                for k in idx:
                    if fixed[k]:
                        v -= hi[k] * fixed[k]
                rhs.append(v)
            xf = _solve_spd([[h[i][j] for j in free] for i in free], rhs)
            if xf is None:
                return None
            alpha, block = 2.0, -1
            for j, i in enumerate(free):
                v = xf[j]
                if v > 1.0 or v < -1.0:  # the step leaves the box: it stops on this bound
                    a = ((1.0 if v > 1.0 else -1.0) - x[i]) / (v - x[i])
                    if a < alpha:
                        alpha, block = a, i
            if block >= 0:
                for j, i in enumerate(free):
                    x[i] += alpha * (xf[j] - x[i])
                fixed[block] = x[block] = 1.0 if x[block] > 0.0 else -1.0
                continue
            for j, i in enumerate(free):
                x[i] = xf[j]
        worst, worst_lam = -1, -tol
        for k in idx:
            if fixed[k]:
                hk, grad = h[k], -b[k]
                for j in idx:
                    grad += hk[j] * x[j]
                lam_k = -grad * fixed[k]  # the bound's multiplier: >= 0 at the optimum
                if lam_k < worst_lam:
                    worst, worst_lam = k, lam_k
        if worst < 0:
            return x, fixed, it
        fixed[worst] = 0.0
    return None


def solve_box_qp(l_scaled: np.ndarray, t_scaled: np.ndarray, eps: float, x0: np.ndarray | None = None,
                 fixed0: tuple[float, ...] | None = None) -> BoxQpSolution:
    """Exact ``argmin_x ‖Lx − t‖² + ε‖x‖²  s.t. ‖x‖∞ ≤ 1`` (L (3, C), t (3,), ε > 0).

    Active-set iterations from ``x0`` (clipped into the box) with working set ``fixed0``
    (entries −1, 0, +1; default: the origin, nothing fixed), ending in a KKT certificate;
    should they not (degenerate cycling), all faces are enumerated instead.
    """
    h, b = normal_equations(l_scaled, t_scaled, eps)
    n = b.shape[0]
    x = [0.0] * n if x0 is None else [min(max(float(v), -1.0), 1.0) for v in x0]
    fixed = [0.0] * n if fixed0 is None else [float(v) for v in fixed0]
    sol = solve_warm(h.tolist(), b.tolist(), x, fixed)
    if sol is None:
        xe = enumerate_faces(h, b, l_scaled, t_scaled, eps)[0]
        return BoxQpSolution(xe, working_set_of(xe), 0, "enumerated")
    return sol


def solve_warm_lists(h: list[list[float]], b: list[float], x: list[float],
                     fixed: list[float]) -> tuple[list[float], list[float], int] | None:
    """``active_set`` (iteration cap ``4C + 8``) from a warm start: x inside the box (the
    list is overwritten), the variables with ``fixed[k] ≠ 0`` put on the bound ``sign(fixed[k])``;
    (x, working set, iterations) as lists, or None if it does not certify (the caller enumerates)."""
    fixed = [(1.0 if s > 0.0 else -1.0) if s else 0.0 for s in fixed]
    for k, s in enumerate(fixed):
        if s:
            x[k] = s
    return active_set(h, b, x, fixed, 4 * len(b) + 8)


def solve_warm(h: list[list[float]], b: list[float], x: list[float], fixed: list[float]) -> BoxQpSolution | None:
    """``solve_warm_lists`` as a ``BoxQpSolution`` (status ``warm``: one reduced solve, else
    ``iterated``); None if it does not certify."""
    out = solve_warm_lists(h, b, x, fixed)
    if out is None:
        return None
    xs, fx, it = out
    return BoxQpSolution(np.array(xs), tuple(fx), it, "warm" if it == 1 else "iterated")


def working_set_of(x: np.ndarray) -> tuple[float, ...]:
    """The bounds a box point sits on (−1, 0, +1 per variable)."""
    return tuple(float(v) if abs(v) == 1.0 else 0.0 for v in x)
