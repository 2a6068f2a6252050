"""Current allocation: coil currents ``i`` (A) for a commanded control torque ``τ_c`` (N m).

Paper Sec. "Convex Current Allocation under Constraints", docs/architecture.md §2.  The allocation matrix
``Λ(n, p) = J(n) M(|m| n) A(p)`` (Eq. current_to_torque) has ``nᵀΛ = 0`` and rank ≤ 2, so
the torque and Λ must be given in one frame (the model's, as ``allocation_matrix`` returns
it) and the realisable torques are the plane ``n⊥``.

Methods (``allocate(method=...)``):

- ``pinv``: the Moore–Penrose solution ``i = Λ⁺ τ`` (minimum 2-norm exact realisation), from
  an SVD with a relative rank tolerance; no bounds.
- ``constrained``: ``i = Λ⁺ τ`` when ``‖i‖∞ ≤ ī``; else the regularised problem
  (Eq. regularized_allocation) ``min ‖Λi − τ‖² + ε‖Λ‖₂²‖i‖²  s.t. ‖i‖∞ ≤ ī`` solved with
  OSQP (``QpAllocator``) and verified against the exact active-set enumeration
  (``solve_box_qp_exact``); the exact solution is used whenever OSQP is inexact.
- ``clip``: componentwise clipping of ``Λ⁺ τ`` (the paper's baseline, 6–8 % torque error).
- ``allocate_field``: field alignment ``i = A_b⁺ b_SP`` clamped to ``±ī``.

The reported ``method`` of a result is what produced the currents: ``pinv``, ``qp``
(OSQP), ``exact`` (enumeration), ``clip`` or ``zero`` (τ = 0 or Λ = 0).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache
from itertools import product

import numpy as np
import scipy.sparse as sp

from control.magnetics.wrench import allocation_matrix

__all__ = [
    "AllocationResult",
    "QpAllocator",
    "allocate",
    "allocate_field",
    "allocation_matrix",
    "constrained_objective",
    "nullspace",
    "pinv_solve",
    "solve_box_qp_exact",
]

METHODS = ("constrained", "pinv", "clip")
# Singular values below PINV_RTOL · σ_max are treated as zero (Λ has rank 2 by construction,
# its third singular value is ~1e-16 σ_max).
PINV_RTOL = 1e-9
# Bound slack (in units of ī) accepted from OSQP before the result counts as infeasible.
QP_BOUND_TOL = 1e-9
# Largest relative objective excess of the OSQP point over the exact optimum still accepted.
QP_OBJECTIVE_RTOL = 1e-10


@dataclass(frozen=True)
class AllocationResult:
    """One allocation.  Currents in A, residual relative to the commanded torque (or field).

    ``active_constraint``: the current bound shaped the result (pinv violated it and the
    constrained or clipped solution was used).  ``pinv_violation``: ``‖i_pinv‖∞ > ī``.
    ``solve_us``: wall-clock time of the whole call in µs.
    """

    currents_a: np.ndarray
    method: str
    active_constraint: bool
    residual_rel: float
    solve_us: float
    currents_pinv_a: np.ndarray
    pinv_violation: bool
    qp_status: str = ""
    qp_objective_gap_rel: float = 0.0


# --------------------------------------------------------------------------------------------
# validation and small helpers


def _as_matrix(lam: np.ndarray, name: str = "lam") -> np.ndarray:
    m = np.asarray(lam, dtype=float)
    if m.ndim != 2 or m.shape[0] != 3 or m.shape[1] < 1:
        raise ValueError(f"{name} must have shape (3, C) with C >= 1 coils, got {np.shape(lam)}")
    if not np.isfinite(m).all():
        raise ValueError(f"{name} contains non-finite values")
    return m


def _as_vector(v: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(v, dtype=float)
    if x.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {np.shape(v)}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains non-finite values")
    return x


def _check_limit(i_max_a: float) -> float:
    i_max = float(i_max_a)
    if not math.isfinite(i_max) or i_max <= 0.0:
        raise ValueError(f"i_max_a must be a finite current limit > 0 A, got {i_max_a!r}")
    return i_max


def _check_eps(eps: float) -> float:
    e = float(eps)
    if not math.isfinite(e) or e <= 0.0:
        raise ValueError(f"eps must be finite and > 0 (strict convexity), got {eps!r}")
    return e


def _pinv_parts(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """SVD ``m = U S Vᵀ`` and the numerical rank under ``PINV_RTOL``."""
    u, s, vt = np.linalg.svd(m)
    s0 = float(s[0])
    rank = int((s > PINV_RTOL * s0).sum()) if s0 > 0.0 else 0
    return u, s, vt, rank


def _pinv_apply(u: np.ndarray, s: np.ndarray, vt: np.ndarray, rank: int, y: np.ndarray) -> np.ndarray:
    if rank == 0:
        return np.zeros(vt.shape[1])
    return vt[:rank].T @ ((u[:, :rank].T @ y) / s[:rank])


def pinv_solve(lam: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Moore–Penrose ``Λ⁺ τ`` (C,) through an SVD with relative tolerance ``PINV_RTOL``."""
    m = _as_matrix(lam)
    t = _as_vector(tau, "tau")
    return _pinv_apply(*_pinv_parts(m), t)


def nullspace(lam: np.ndarray) -> np.ndarray:
    """Unit vector z (3,) spanning ``ker Λ`` for a (3, 3) Λ of rank 2 (the smallest right
    singular vector; sign fixed so that its largest-magnitude entry is positive)."""
    m = _as_matrix(lam)
    if m.shape[1] != 3:
        raise ValueError(f"nullspace expects a (3, 3) allocation matrix, got {m.shape}")
    z = np.linalg.svd(m)[2][-1]
    return z if z[np.argmax(np.abs(z))] > 0 else -z


def constrained_objective(lam: np.ndarray, tau: np.ndarray, i: np.ndarray, eps: float) -> float:
    """``‖Λi − τ‖² + ε‖Λ‖₂²‖i‖²`` (N² m²) of Eq. regularized_allocation."""
    m = _as_matrix(lam)
    t = _as_vector(tau, "tau")
    x = np.asarray(i, dtype=float)
    if x.shape != (m.shape[1],):
        raise ValueError(f"i must have shape ({m.shape[1]},), got {np.shape(i)}")
    r = m @ x - t
    return float(r @ r + eps * np.linalg.norm(m, 2) ** 2 * (x @ x))


def _residual_rel(m: np.ndarray, x: np.ndarray, y: np.ndarray) -> float:
    ny2 = float(y @ y)
    if ny2 == 0.0:
        return 0.0
    r = m @ x - y
    return math.sqrt(float(r @ r) / ny2)


# --------------------------------------------------------------------------------------------
# the exact solver: enumerate the 3^C faces of the box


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
    """Exact ``argmin_x ‖Lx − t‖² + ε‖x‖²  s.t. ‖x‖∞ ≤ 1`` (dimensionless, scaled problem).

    On every face of the box (each variable free, at −1 or at +1; 3^C faces) the reduced
    problem is an unconstrained strictly convex QP whose minimiser solves
    ``H_FF x_F = b_F − H_FB x_B`` with ``H = LᵀL + εI``, ``b = Lᵀt``; the global optimum is
    the face minimiser of lowest objective among those inside the box (the optimum lies in the
    relative interior of some face, where it is that face's minimiser).  All faces are solved
    in one batched solve.  Returns (x (C,), objective).
    """
    h, b = _normal_equations(l_scaled, t_scaled, eps)
    return _box_qp_exact(h, b, l_scaled, t_scaled, eps)


def _normal_equations(l_scaled: np.ndarray, t_scaled: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """``H = LᵀL + εI`` and ``b = Lᵀt`` (objective ``xᵀHx − 2bᵀx + tᵀt``)."""
    h = l_scaled.T @ l_scaled
    h.flat[:: h.shape[0] + 1] += eps
    return h, l_scaled.T @ t_scaled


def _box_qp_exact(h: np.ndarray, b: np.ndarray, l_scaled: np.ndarray, t_scaled: np.ndarray,
                  eps: float) -> tuple[np.ndarray, float]:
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
# OSQP, persistent problem


class QpAllocator:
    """A persistent OSQP problem for Eq. regularized_allocation in scaled variables.

    Scaled problem: ``L = Λ/‖Λ‖₂``, ``x = i/ī``, ``t = τ/(‖Λ‖₂ ī)``; then
    ``min ½ xᵀ P x + qᵀ x`` with ``P = 2(LᵀL + εI)``, ``q = −2Lᵀt``, ``−1 ≤ x ≤ 1`` —
    the original objective divided by ``‖Λ‖₂² ī²``.  The sparsity pattern (dense upper
    triangle of P, identity constraint matrix) is fixed at construction; each ``solve``
    updates the P and q values and warm-starts from the previous solution.  One instance per
    control loop (it holds the solver state); not thread-safe.

    Tolerances are tight (1e-10, with polishing) because ``allocate`` accepts OSQP's point
    only within ``QP_OBJECTIVE_RTOL`` of the exact optimum; ``max_iter`` bounds the time
    spent before the exact solution is used instead.  The ε-curvature along ker Λ makes
    ADMM slow exactly when the torque is realisable only through the nullspace, so there
    the exact solver carries a large share of the periods (see the allocation benchmark).
    OSQP's C library prints "Polishing not needed" to stdout when it converges to a point
    without active bounds; ``allocate`` never calls it when the optimum is interior.
    """

    def __init__(self, n_coils: int = 3, eps_abs: float = 1e-10, eps_rel: float = 1e-10,
                 max_iter: int = 100) -> None:
        import osqp  # vendor solver, imported where it is used

        if n_coils < 1:
            raise ValueError(f"n_coils must be >= 1, got {n_coils}")
        self.n_coils = n_coils
        # Dense upper triangle of P in CSC order (column by column, rows 0..j), kept explicit
        # (zeros included) so that every later ``update(Px=...)`` has the same pattern.
        self._cols = np.concatenate([np.full(j + 1, j) for j in range(n_coils)])
        self._rows = np.concatenate([np.arange(j + 1) for j in range(n_coils)])
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n_coils + 1))])
        p0 = sp.csc_matrix((np.where(self._rows == self._cols, 2.0, 0.0), self._rows, indptr),
                           shape=(n_coils, n_coils))
        a = sp.identity(n_coils, format="csc")
        self._solver = osqp.OSQP()
        self._solver.setup(p0, np.zeros(n_coils), a, -np.ones(n_coils), np.ones(n_coils),
                           eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, polishing=True,
                           polish_refine_iter=3, warm_starting=True, verbose=False)
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._x_prev = np.zeros(n_coils)
        self._y_prev = np.zeros(n_coils)

    def solve(self, l_scaled: np.ndarray, t_scaled: np.ndarray, eps: float) -> tuple[np.ndarray, bool]:
        """OSQP's solution x (C,) of the scaled problem (unverified) and whether OSQP reports
        status "solved"."""
        return self._solve_hb(*_normal_equations(l_scaled, t_scaled, eps))

    def _solve_hb(self, h: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, bool]:
        self._solver.update(Px=2.0 * h[self._rows, self._cols], q=-2.0 * b)
        self._solver.warm_start(x=self._x_prev, y=self._y_prev)
        res = self._solver.solve(raise_error=False)
        x = np.array(res.x, dtype=float)
        solved = res.info.status_val == self._solved
        if solved and np.isfinite(x).all():
            self._x_prev, self._y_prev = x, np.array(res.y, dtype=float)
        else:  # a failed solve: restart the next one from zero
            self._x_prev, self._y_prev = np.zeros(self.n_coils), np.zeros(self.n_coils)
        return x, bool(solved)


# --------------------------------------------------------------------------------------------
# the public allocators


def allocate(lam: np.ndarray, tau_nm: np.ndarray, i_max_a: float, method: str = "constrained",
             eps: float = 1e-6, solver: QpAllocator | None = None) -> AllocationResult:
    """Coil currents (A) realising ``τ_c`` (N m, same frame as Λ) under ``‖i‖∞ ≤ ī``.

    ``lam`` (3, C) N m/A, ``tau_nm`` (3,), ``i_max_a`` ī > 0, ``eps`` ε of
    Eq. regularized_allocation, ``solver`` a ``QpAllocator`` kept by the caller between
    calls (a temporary one is built if None).  See the module docstring for the methods.
    """
    t0 = time.perf_counter_ns()
    m = _as_matrix(lam)
    t = _as_vector(tau_nm, "tau_nm")
    i_max = _check_limit(i_max_a)
    eps = _check_eps(eps)
    if method not in METHODS:
        raise ValueError(f"unknown allocation method {method!r}; expected one of {METHODS}")
    n = m.shape[1]

    u, s, vt, rank = _pinv_parts(m)
    i_pinv = _pinv_apply(u, s, vt, rank, t)
    violation = bool(np.abs(i_pinv).max() > i_max)
    status, gap = "", 0.0

    if rank == 0 or not t.any():
        # Nothing to realise (τ = 0) or nothing can be realised (Λ = 0): zero currents.
        i, used, active = np.zeros(n), "zero", False
    elif method == "pinv" or not violation:
        i, used, active = i_pinv, "pinv", False
    elif method == "clip":
        i, used, active = np.clip(i_pinv, -i_max, i_max), "clip", True
    else:
        if solver is None:
            solver = QpAllocator(n)
        elif solver.n_coils != n:
            raise ValueError(f"solver was built for {solver.n_coils} coils, Λ has {n}")
        scale = s[0]
        l_scaled = m / scale
        t_scaled = t / (scale * i_max)
        h, b = _normal_equations(l_scaled, t_scaled, eps)
        x_ex, f_ex = _box_qp_exact(h, b, l_scaled, t_scaled, eps)
        if np.abs(x_ex).max() < 1.0 - QP_BOUND_TOL:
            # No bound active at the optimum (pinv violates the bound by less than the
            # regularisation shrinks it): the ridge solution itself, no QP to solve.
            x, used, status = x_ex, "exact", "interior"
        else:
            x_qp, solved = solver._solve_hb(h, b)
            status = "solved" if solved else "inexact"
            ok = solved and np.abs(x_qp).max() <= 1.0 + QP_BOUND_TOL
            if ok:
                x_qp = np.minimum(np.maximum(x_qp, -1.0), 1.0)
                r = l_scaled @ x_qp - t_scaled
                f_qp = float(r @ r + eps * (x_qp @ x_qp))
                gap = (f_qp - f_ex) / f_ex
                ok = gap <= QP_OBJECTIVE_RTOL
            x, used = (x_qp, "qp") if ok else (x_ex, "exact")
        i, active = x * i_max, True

    # Scaling back (x · ī) can overshoot the bound by one ulp; clip so the result never
    # exceeds ±ī (a no-op at the level of the solver's accuracy).
    if used != "pinv":
        i = np.minimum(np.maximum(i, -i_max), i_max)
    return AllocationResult(
        currents_a=i,
        method=used,
        active_constraint=active,
        residual_rel=_residual_rel(m, i, t),
        solve_us=(time.perf_counter_ns() - t0) * 1e-3,
        currents_pinv_a=i_pinv,
        pinv_violation=violation,
        qp_status=status,
        qp_objective_gap_rel=float(gap),
    )


def allocate_field(a_b: np.ndarray, b_sp_t: np.ndarray, i_max_a: float) -> AllocationResult:
    """Field alignment: ``i = A_b(p)⁺ b_SP`` (A) clamped componentwise to ``±ī``.

    ``a_b`` (3, C) T/A (the field rows of the actuation matrix), ``b_sp_t`` (3,) T in the
    same frame.  ``method`` is ``pinv`` (within bounds), ``clip`` (clamped, active
    constraint) or ``zero``; ``residual_rel = ‖A_b i − b_SP‖ / ‖b_SP‖``.
    """
    t0 = time.perf_counter_ns()
    m = _as_matrix(a_b, "a_b")
    b = _as_vector(b_sp_t, "b_sp_t")
    i_max = _check_limit(i_max_a)
    u, s, vt, rank = _pinv_parts(m)
    i_pinv = _pinv_apply(u, s, vt, rank, b)
    violation = bool(np.max(np.abs(i_pinv)) > i_max)
    if rank == 0 or not np.any(b):
        i, used = np.zeros(m.shape[1]), "zero"
    elif violation:
        i, used = np.clip(i_pinv, -i_max, i_max), "clip"
    else:
        i, used = i_pinv, "pinv"
    return AllocationResult(
        currents_a=i,
        method=used,
        active_constraint=used == "clip",
        residual_rel=_residual_rel(m, i, b),
        solve_us=(time.perf_counter_ns() - t0) * 1e-3,
        currents_pinv_a=i_pinv,
        pinv_violation=violation,
    )
