"""Current allocation: coil currents ``i`` (A) for a commanded control torque ``τ_c`` (N m).

Paper Sec. "Convex Current Allocation under Constraints", docs/architecture.md §2.  The allocation matrix
``Λ(n, p) = J(n) M(|m| n) A(p)`` (Eq. current_to_torque) has ``nᵀΛ = 0`` and rank ≤ 2, so
the torque and Λ must be given in one frame (the model's, as ``allocation_matrix`` returns
it) and the realisable torques are the plane ``n⊥``.

Methods (``allocate(method=...)``):

- ``pinv``: the Moore–Penrose solution ``i = Λ⁺ τ`` (minimum 2-norm exact realisation) with a
  relative rank tolerance (``control/pinv.py``: the loop's rank-2 Λ in closed form, else the
  SVD); no bounds.
- ``constrained``: ``i = Λ⁺ τ`` when ``‖i‖∞ ≤ ī``; else the regularised problem
  (Eq. regularized_allocation) ``min ‖Λi − τ‖² + ε‖Λ‖₂²‖i‖²  s.t. ‖i‖∞ ≤ ī``, solved exactly
  by a primal active-set method warm-started from the previous period (``QpAllocator``,
  ``solve_box_qp``) and certified by its KKT conditions; OSQP, the paper's solver, is the
  ``osqp`` backend, its answer accepted by the same certificate.  Every constrained result is
  the certified optimum, not an iterate.
- ``clip``: componentwise clipping of ``Λ⁺ τ`` (the paper's baseline, 6–8 % torque error).
- ``allocate_field``: field alignment ``i = A_b⁺ b_SP`` clamped to ``±ī``.

The reported ``method`` of a result is what produced the currents: ``pinv``, ``qp`` (OSQP's
answer, certified), ``exact`` (the active-set method or the face enumeration), ``clip`` or
``zero`` (τ = 0 or Λ = 0).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from operator import mul

import numpy as np
import scipy.sparse as sp

from control.box_qp import (
    BoxQpSolution,
    enumerate_faces,
    normal_equations,
    solve_box_qp,
    solve_box_qp_exact,
    solve_warm,
    solve_warm_lists,
    working_set_of,
)
from control.magnetics.wrench import allocation_matrix
from control.pinv import pinv_apply, pinv_lists, pinv_parts

__all__ = [
    "AllocationResult",
    "BoxQpSolution",
    "QpAllocator",
    "allocate",
    "allocate_field",
    "allocation_matrix",
    "body_torque_m",
    "constrained_objective",
    "nullspace",
    "pinv_solve",
    "solve_box_qp",
    "solve_box_qp_exact",
]

METHODS = ("constrained", "pinv", "clip")
# OSQP's variables within this of a bound (in units of ī) are taken as fixed on it.
OSQP_BOUND_TOL = 1e-6


@dataclass(frozen=True, slots=True)
class AllocationResult:
    """One allocation.  Currents in A, residual relative to the commanded torque (or field).

    ``active_constraint``: the current bound shaped the result (pinv violated it and the
    constrained or clipped solution was used).  ``pinv_violation``: ``‖i_pinv‖∞ > ī``.
    ``solve_us``: wall-clock time of the whole call in µs.  ``qp_status`` (constrained only):
    ``interior``, ``warm``, ``iterated``, ``enumerated`` or OSQP's ``solved`` / ``corrected`` /
    ``inexact`` (``BoxQpSolution``); ``qp_objective_gap_rel``: OSQP's own point's relative
    objective excess over the certified optimum (0 without OSQP).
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


def _rows(lam: np.ndarray, name: str = "lam") -> tuple[np.ndarray, list[list[float]]]:
    """``_as_matrix`` and its rows as lists.  Finiteness from the sum of the entries (finite
    unless an entry is inf/NaN or the sum overflows; only then entry by entry)."""
    m = np.asarray(lam, dtype=float)
    if m.ndim != 2 or m.shape[0] != 3 or m.shape[1] < 1:
        raise ValueError(f"{name} must have shape (3, C) with C >= 1 coils, got {np.shape(lam)}")
    rows = m.tolist()
    if not math.isfinite(sum(rows[0]) + sum(rows[1]) + sum(rows[2])) and not np.isfinite(m).all():
        raise ValueError(f"{name} contains non-finite values")
    return m, rows


def _vector_list(v: np.ndarray, name: str) -> tuple[np.ndarray, list[float]]:
    """``_as_vector`` and the vector as a list."""
    x = np.asarray(v, dtype=float)
    if x.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {np.shape(v)}")
    xl = x.tolist()
    if not (math.isfinite(xl[0]) and math.isfinite(xl[1]) and math.isfinite(xl[2])):
        raise ValueError(f"{name} contains non-finite values")
    return x, xl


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


def pinv_solve(lam: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Moore–Penrose ``Λ⁺ τ`` (C,) through an SVD with relative tolerance ``PINV_RTOL``."""
    m = _as_matrix(lam)
    t = _as_vector(tau, "tau")
    return pinv_apply(*pinv_parts(m), t)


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


def _scaled_normal_equations(lam: list[list[float]], tau: list[float], s0: float, i_max: float,
                             eps: float) -> tuple[list[list[float]], list[float]]:
    """``H = LᵀL + εI`` and ``b = Lᵀt`` of the scaled problem (``L = Λ/s0``, ``t = τ/(s0 ī)``)
    from Λ (3, C) and τ (3,) as lists (plain floats: a few coils, no numpy call overhead)."""
    c = 1.0 / (s0 * s0)
    ct = c / i_max
    r0, r1, r2 = lam
    t0, t1, t2 = tau
    n = len(r0)
    h = [[0.0] * n for _ in range(n)]
    b = [0.0] * n
    for k in range(n):
        a0, a1, a2 = r0[k], r1[k], r2[k]
        hk = h[k]
        hk[k] = c * (a0 * a0 + a1 * a1 + a2 * a2) + eps
        for j in range(k):
            hk[j] = h[j][k] = c * (a0 * r0[j] + a1 * r1[j] + a2 * r2[j])
        b[k] = ct * (a0 * t0 + a1 * t1 + a2 * t2)
    return h, b


def _residual_rel_lists(m: list[list[float]], x: list[float], y: list[float]) -> float:
    """``_residual_rel`` in plain floats (m as rows; a few coils: no numpy call overhead)."""
    y0, y1, y2 = y
    ny2 = y0 * y0 + y1 * y1 + y2 * y2
    if ny2 == 0.0:
        return 0.0
    r0 = sum(map(mul, m[0], x)) - y0
    r1 = sum(map(mul, m[1], x)) - y1
    r2 = sum(map(mul, m[2], x)) - y2
    return math.sqrt((r0 * r0 + r1 * r1 + r2 * r2) / ny2)


def _residual_rel(m: np.ndarray, x: np.ndarray, y: np.ndarray) -> float:
    """``‖m x − y‖ / ‖y‖`` (0 for y = 0)."""
    ny2 = float(y @ y)
    if ny2 == 0.0:
        return 0.0
    r = m @ x - y
    return math.sqrt(float(r @ r) / ny2)


# --------------------------------------------------------------------------------------------
# the persistent solver


class QpAllocator:
    """Solver state for Eq. regularized_allocation kept between control periods.

    Scaled problem: ``L = Λ/‖Λ‖₂``, ``x = i/ī``, ``t = τ/(‖Λ‖₂ ī)`` (the objective divided by
    ``‖Λ‖₂² ī²``).  Backends:

    - ``active_set`` (default): the primal active-set method (``solve_box_qp``) warm-started
      from the previous period's solution and working set; successive problems in the loop
      are similar, so the previous working set is usually optimal and one reduced solve plus
      the KKT certificate settles the period.  Exact (a certified optimum, not an iterate).
    - ``osqp``: OSQP (the paper's solver) with a persistent, warm-started problem; the
      acceptance test for its answer is the KKT certificate of the face it identifies (one
      reduced solve) instead of a full enumeration.  The currents are that face's exact
      minimiser (OSQP's point refined); when the certificate fails, the active-set method
      continues from OSQP's point.  ``max_iter`` bounds OSQP's time before that happens.

    One instance per control loop (it holds the warm start); not thread-safe.
    """

    BACKENDS = ("active_set", "osqp")

    def __init__(self, n_coils: int = 3, backend: str = "active_set", eps_abs: float = 1e-10,
                 eps_rel: float = 1e-10, max_iter: int = 100) -> None:
        if n_coils < 1:
            raise ValueError(f"n_coils must be >= 1, got {n_coils}")
        if backend not in self.BACKENDS:
            raise ValueError(f"unknown QP backend {backend!r}; expected one of {self.BACKENDS}")
        self.n_coils = n_coils
        self.backend = backend
        self._x_warm = [0.0] * n_coils
        self._fixed_warm = [0.0] * n_coils
        self._solver = None
        if backend == "osqp":
            self._setup_osqp(eps_abs, eps_rel, max_iter)

    def _setup_osqp(self, eps_abs: float, eps_rel: float, max_iter: int) -> None:
        import osqp  # vendor solver, imported where it is used

        n = self.n_coils
        # Dense upper triangle of P = 2H in CSC order (column by column, rows 0..j), kept
        # explicit (zeros included) so that every later ``update(Px=...)`` has the same pattern.
        self._cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
        self._rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        p0 = sp.csc_matrix((np.where(self._rows == self._cols, 2.0, 0.0), self._rows, indptr), shape=(n, n))
        self._solver = osqp.OSQP()
        self._solver.setup(p0, np.zeros(n), sp.identity(n, format="csc"), -np.ones(n), np.ones(n),
                           eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, polishing=True,
                           polish_refine_iter=3, warm_starting=True, verbose=False)
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._y_prev = np.zeros(n)

    def solve(self, l_scaled: np.ndarray, t_scaled: np.ndarray, eps: float) -> BoxQpSolution:
        """The certified optimum of the scaled problem (see the class docstring)."""
        h, b = normal_equations(l_scaled, t_scaled, eps)
        x, ws, it, status, _ = self._solve(h.tolist(), b.tolist(), lambda: (l_scaled, t_scaled, eps))
        return BoxQpSolution(np.array(x), ws, it, status)

    def _solve(self, h: list[list[float]], b: list[float], scaled: Callable[[], tuple[np.ndarray, np.ndarray, float]]
               ) -> tuple[list[float], tuple[float, ...], int, str, float]:
        """(x, working set, iterations, status, OSQP's relative objective excess over the
        optimum: 0 for the active-set backend); ``h``, ``b`` as lists; ``scaled()`` gives
        (L, t, ε) for the enumeration and OSQP.  Lists throughout on the active-set path (no
        array per period)."""
        if self._solver is None:
            out = solve_warm_lists(h, b, self._x_warm, self._fixed_warm)
            if out is not None:
                x, fixed, it = out
                self._x_warm, self._fixed_warm = x, fixed
                return x, tuple(fixed), it, "warm" if it == 1 else "iterated", 0.0
            sol, gap = _enumerated(scaled), 0.0
        else:
            sol, gap = self._solve_osqp(h, b, scaled)
        x = sol.x.tolist()
        self._x_warm = list(x)
        self._fixed_warm = list(sol.working_set)
        return x, sol.working_set, sol.iterations, sol.status, gap

    def _solve_osqp(self, h: list[list[float]], b: list[float],
                    scaled: Callable[[], tuple[np.ndarray, np.ndarray, float]]) -> tuple[BoxQpSolution, float]:
        n = self.n_coils
        # An interior optimum (the ridge solution inside the box) needs no QP; OSQP's C library
        # would also print "Polishing not needed" for it.
        ridge = solve_warm(h, b, [0.0] * n, [0.0] * n)
        if ridge is not None and ridge.iterations == 1:
            return ridge, 0.0
        h_arr, b_arr = np.array(h), np.array(b)
        self._solver.update(Px=2.0 * h_arr[self._rows, self._cols], q=-2.0 * b_arr)
        self._solver.warm_start(x=np.asarray(self._x_warm), y=self._y_prev)
        res = self._solver.solve(raise_error=False)
        x_qp = np.array(res.x, dtype=float)
        solved = res.info.status_val == self._solved and bool(np.isfinite(x_qp).all())
        sol = None
        if solved:
            self._y_prev = np.array(res.y, dtype=float)
            x0 = np.clip(x_qp, -1.0, 1.0)
            fixed0 = [float(np.sign(v)) if abs(v) >= 1.0 - OSQP_BOUND_TOL else 0.0 for v in x0]
            sol = solve_warm(h, b, x0.tolist(), fixed0)
        else:  # a failed solve: OSQP restarts from zero, the active-set method from the origin
            self._y_prev = np.zeros(n)
            sol = solve_warm(h, b, [0.0] * n, [0.0] * n)
        sol = sol or _enumerated(scaled)
        gap = 0.0
        if solved:
            l_scaled, t_scaled, eps = scaled()
            f_opt = _objective(l_scaled, t_scaled, eps, sol.x)
            gap = (_objective(l_scaled, t_scaled, eps, np.clip(x_qp, -1.0, 1.0)) - f_opt) / f_opt
        status = ("solved" if sol.iterations == 1 else "corrected") if solved else "inexact"
        return BoxQpSolution(sol.x, sol.working_set, sol.iterations, status), gap


def _enumerated(scaled: Callable[[], tuple[np.ndarray, np.ndarray, float]]) -> BoxQpSolution:
    l_scaled, t_scaled, eps = scaled()
    x = enumerate_faces(*normal_equations(l_scaled, t_scaled, eps), l_scaled, t_scaled, eps)[0]
    return BoxQpSolution(x, working_set_of(x), 0, "enumerated")


def _objective(l_scaled: np.ndarray, t_scaled: np.ndarray, eps: float, x: np.ndarray) -> float:
    r = l_scaled @ x - t_scaled
    return float(r @ r + eps * (x @ x))


# --------------------------------------------------------------------------------------------
# the public allocators


def body_torque_m(alpha_rad: float, beta_rad: float, r_wh: np.ndarray, r_mw: list[list[float]],
                  tau_body_nm: np.ndarray) -> np.ndarray:
    """The body torque ``(τx, τy)`` (N m, body frame B) in the model's frame M:
    ``R_MW R_WB[:, :2] τ`` with ``R_WB = R_WH R_y(α) R_x(β)`` (``control.frames.body_rotation``),
    written out in floats (once per control period).  ``r_mw`` is ``R_MW`` as rows."""
    ca, sa = math.cos(alpha_rad), math.sin(alpha_rad)
    cb, sb = math.cos(beta_rad), math.sin(beta_rad)
    t0, t1 = tau_body_nm.tolist()
    # R_y(α) R_x(β) e_x = (cα, 0, −sα); R_y(α) R_x(β) e_y = (sα sβ, cβ, cα sβ)
    hx, hy, hz = t0 * ca + t1 * sa * sb, t1 * cb, t1 * ca * sb - t0 * sa
    w = [r[0] * hx + r[1] * hy + r[2] * hz for r in r_wh.tolist()]
    return np.array([r[0] * w[0] + r[1] * w[1] + r[2] * w[2] for r in r_mw])



def allocate(lam: np.ndarray, tau_nm: np.ndarray, i_max_a: float, method: str = "constrained",
             eps: float = 1e-6, solver: QpAllocator | None = None) -> AllocationResult:
    """Coil currents (A) realising ``τ_c`` (N m, same frame as Λ) under ``‖i‖∞ ≤ ī``.

    ``lam`` (3, C) N m/A, ``tau_nm`` (3,), ``i_max_a`` ī > 0, ``eps`` ε of
    Eq. regularized_allocation, ``solver`` a ``QpAllocator`` kept by the caller between
    calls (its warm start; a cold active-set one is used if None).  See the module docstring.
    """
    t0 = time.perf_counter_ns()
    m, ml = _rows(lam)
    t, tl = _vector_list(tau_nm, "tau_nm")
    i_max = _check_limit(i_max_a)
    eps = _check_eps(eps)
    if method not in METHODS:
        raise ValueError(f"unknown allocation method {method!r}; expected one of {METHODS}")
    n = m.shape[1]
    if solver is not None and solver.n_coils != n:
        raise ValueError(f"solver was built for {solver.n_coils} coils, Λ has {n}")

    # Plain floats from here on (a few coils: each numpy call would cost more than its work).
    ip, s0, rank = pinv_lists(m, tl, ml)
    violation = max(map(abs, ip)) > i_max
    status, gap = "", 0.0

    if rank == 0 or not any(tl):
        # Nothing to realise (τ = 0) or nothing can be realised (Λ = 0): zero currents.
        il, used, active = [0.0] * n, "zero", False
    elif method == "pinv" or not violation:
        il, used, active = ip, "pinv", False
    elif method == "clip":
        il, used, active = [min(max(v, -i_max), i_max) for v in ip], "clip", True
    else:
        h, b = _scaled_normal_equations(ml, tl, s0, i_max, eps)
        x, ws, _, status, gap = (solver or QpAllocator(n))._solve(h, b, lambda: (m / s0, t / (s0 * i_max), eps))
        used = "qp" if status == "solved" else "exact"
        # "interior": no bound active at the optimum (pinv violates the bound by less than
        # the regularisation shrinks it): the ridge solution itself.
        if not any(ws):
            status = "interior"
        # |x_k| ≤ 1 exactly (free variables inside the box, fixed ones at ±1), and rounding is
        # monotone, so |x_k ī| ≤ ī: no clip needed.
        il, active = [v * i_max for v in x], True

    i_pinv = np.array(ip)
    return AllocationResult(
        currents_a=i_pinv if il is ip else np.array(il),
        method=used,
        active_constraint=active,
        residual_rel=_residual_rel_lists(ml, il, tl),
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
    u, s, vt, rank = pinv_parts(m)
    i_pinv = pinv_apply(u, s, vt, rank, b)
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
