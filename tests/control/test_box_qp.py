"""The exact box-QP solvers of the scaled allocation problem against independent oracles:
scipy's bounded least squares (BVLS), a plain loop over the box faces, and the KKT conditions
checked from scratch."""

from __future__ import annotations

from itertools import product

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from control.box_qp import active_set, normal_equations, solve_box_qp, solve_box_qp_exact

EPS = 1e-6


def _unit(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def _problem(rng: np.random.Generator, n: int, rank_deficient: bool) -> tuple[np.ndarray, np.ndarray]:
    """(L (3, n) with ‖L‖₂ = 1, t (3,)): rank 2 like Λ when asked, t from inside to far beyond reach."""
    lmat = rng.normal(size=(3, n))
    if rank_deficient:
        w = _unit(rng)
        lmat -= np.outer(w, w @ lmat)  # wᵀL = 0, like nᵀΛ = 0
    lmat /= np.linalg.norm(lmat, 2)
    return lmat, rng.normal(size=3) * rng.uniform(0.1, 5.0)


def _objective(lmat: np.ndarray, t: np.ndarray, x: np.ndarray, eps: float) -> float:
    r = lmat @ x - t
    return float(r @ r + eps * (x @ x))


def _bvls(lmat: np.ndarray, t: np.ndarray, eps: float) -> tuple[np.ndarray, float]:
    """scipy's BVLS on the stacked regularised system ``[L; √ε I] x ≈ [t; 0]``, −1 ≤ x ≤ 1."""
    n = lmat.shape[1]
    a = np.vstack([lmat, np.sqrt(eps) * np.eye(n)])
    rhs = np.concatenate([t, np.zeros(n)])
    ref = lsq_linear(a, rhs, bounds=(-1.0, 1.0), method="bvls", tol=1e-14)
    return ref.x, float(np.sum((a @ ref.x - rhs) ** 2))


def _kkt_violation(lmat: np.ndarray, t: np.ndarray, x: np.ndarray, eps: float) -> float:
    """Largest violation of the KKT conditions at x, from scratch: the gradient of the
    objective must vanish on free variables and point out of the box on bound ones."""
    g = 2.0 * (lmat.T @ (lmat @ x - t) + eps * x)
    worst = max(0.0, float(np.abs(x).max() - 1.0))
    for k in range(x.size):
        if x[k] >= 1.0:
            worst = max(worst, g[k])
        elif x[k] <= -1.0:
            worst = max(worst, -g[k])
        else:
            worst = max(worst, abs(g[k]))
    return worst


def test_exact_enumeration_against_scipy_bounded_least_squares(rng: np.random.Generator) -> None:
    """The batched face enumeration equals BVLS for rank-2 and full-rank matrices."""
    for k in range(300):
        lmat, t = _problem(rng, 3, rank_deficient=k % 2 == 0)
        x, f = solve_box_qp_exact(lmat, t, EPS)
        x_ref, f_ref = _bvls(lmat, t, EPS)
        assert np.abs(x).max() <= 1.0
        assert f <= f_ref * (1 + 1e-9) + 1e-15
        assert abs(f - f_ref) <= 1e-9 * f_ref + 1e-15
        np.testing.assert_allclose(x, x_ref, atol=1e-6)


@pytest.mark.parametrize("n_coils", [1, 2, 3, 4, 6])
def test_active_set_cold_equals_bvls_and_enumeration(rng: np.random.Generator, n_coils: int) -> None:
    """From the origin the active-set method reaches the optimum of BVLS and of the
    enumeration (relative objective gap ≤ 1e-9), with the KKT conditions holding."""
    for k in range(200):
        lmat, t = _problem(rng, n_coils, rank_deficient=n_coils >= 3 and k % 2 == 0)
        sol = solve_box_qp(lmat, t, EPS)
        assert sol.status in ("warm", "iterated") and sol.iterations <= 2 * n_coils + 1
        _, f_ref = _bvls(lmat, t, EPS)
        _, f_enum = solve_box_qp_exact(lmat, t, EPS)
        f = _objective(lmat, t, sol.x, EPS)
        assert np.abs(sol.x).max() <= 1.0
        assert f <= min(f_ref, f_enum) * (1 + 1e-9)
        assert _kkt_violation(lmat, t, sol.x, EPS) <= 1e-9 * (1 + np.abs(lmat.T @ t).max())
        # the reported working set is where x sits
        for xk, wk in zip(sol.x, sol.working_set, strict=True):
            assert (wk == 0.0 and abs(xk) <= 1.0) or xk == wk


def test_active_set_from_any_warm_start(rng: np.random.Generator) -> None:
    """Any feasible warm start and any working set (right, wrong or contradictory) ends at
    the same optimum; starting from the optimum's own working set takes one iteration."""
    for _ in range(300):
        lmat, t = _problem(rng, 3, rank_deficient=True)
        ref = solve_box_qp(lmat, t, EPS)
        f_ref = _objective(lmat, t, ref.x, EPS)
        x0 = rng.uniform(-1.0, 1.0, 3)
        fixed0 = tuple(float(v) for v in rng.choice([-1.0, 0.0, 1.0], 3))
        sol = solve_box_qp(lmat, t, EPS, x0=x0, fixed0=fixed0)
        assert abs(_objective(lmat, t, sol.x, EPS) - f_ref) <= 1e-9 * f_ref
        np.testing.assert_allclose(sol.x, ref.x, atol=1e-7)
        again = solve_box_qp(lmat, t, EPS, x0=ref.x, fixed0=ref.working_set)
        assert again.iterations == 1 and again.status == "warm"
        np.testing.assert_allclose(again.x, ref.x, rtol=0, atol=1e-12)


def test_degenerate_optimum_on_a_face_boundary() -> None:
    """An optimum exactly at a corner of the free region (a zero multiplier): both faces
    that touch it certify, and the point is the same."""
    lmat = np.diag([1.0, 0.5, 0.25])
    x_star = np.array([1.0, 0.3, -1.0])
    # ∇ = 2(Hx − b) = 0 at x_star on every coordinate: the unconstrained optimum sits on the bounds.
    h = lmat.T @ lmat + EPS * np.eye(3)
    t = np.linalg.solve(lmat.T, h @ x_star)
    for fixed0 in [(0.0, 0.0, 0.0), (1.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (-1.0, 1.0, 1.0)]:
        sol = solve_box_qp(lmat, t, EPS, x0=np.zeros(3), fixed0=fixed0)
        np.testing.assert_allclose(sol.x, x_star, atol=1e-12)


def test_iteration_cap_returns_none(rng: np.random.Generator) -> None:
    """A problem that needs several iterations is not certified within one: None (the
    callers then enumerate), and the full cap certifies it."""
    for _ in range(100):
        lmat, t = _problem(rng, 3, rank_deficient=True)
        t *= 10.0  # far beyond reach: the optimum is a corner or an edge
        h, b = normal_equations(lmat, t, EPS)
        full = active_set(h.tolist(), b.tolist(), [0.0] * 3, [0.0] * 3, 20)
        assert full is not None
        if full[2] > 1:
            assert active_set(h.tolist(), b.tolist(), [0.0] * 3, [0.0] * 3, 1) is None
            return
    pytest.fail("no case needed more than one iteration")


def test_plain_face_loop_oracle(rng: np.random.Generator) -> None:
    """The active-set optimum equals a plain Python loop over the 27 faces (no batching)."""
    for _ in range(100):
        lmat, t = _problem(rng, 3, rank_deficient=True)
        h, b = normal_equations(lmat, t, EPS)
        best = np.inf
        for face in product((None, -1.0, 1.0), repeat=3):
            free = [k for k in range(3) if face[k] is None]
            x = np.array([0.0 if v is None else v for v in face])
            if free:
                fixed = [k for k in range(3) if face[k] is not None]
                x[free] = np.linalg.solve(h[np.ix_(free, free)], b[free] - h[np.ix_(free, fixed)] @ x[fixed])
            if np.abs(x).max() <= 1.0 + 1e-12:
                best = min(best, _objective(lmat, t, np.clip(x, -1, 1), EPS))
        assert _objective(lmat, t, solve_box_qp(lmat, t, EPS).x, EPS) <= best * (1 + 1e-9)
