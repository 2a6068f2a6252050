"""Allocation (paper Eqs. current_to_torque, regularized_allocation, nullspace_current_norm)
against independent oracles: numpy's pinv, a plain loop over the box faces and torques built
from ``nᵀΛ = 0`` (the box-QP solvers themselves: tests/control/test_box_qp.py)."""

from __future__ import annotations

from itertools import product

import numpy as np
import pytest

from control.allocation import (
    QpAllocator,
    allocate,
    allocate_field,
    allocation_matrix,
    constrained_objective,
    nullspace,
)
from control.config import Config
from control.magnetics import MpemModel

I_MAX = 45.0
EPS = 1e-6


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _pose(config: Config, navion: MpemModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(Λ, n) at a random pose of the Navion workspace (W: |x|, |y| ≤ 0.1 m, z ∈ [0.25, 0.55] m)."""
    p_w = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.25, 0.55)])
    n = _unit(rng)
    p_m = config.mpem_to_world.inverse().apply(p_w)
    return allocation_matrix(n, p_m, navion, config.tip.m_abs_am2, config.tip.lever_m), n


def _enumerate_oracle(lam: np.ndarray, tau: np.ndarray, i_max: float, eps: float) -> tuple[np.ndarray, float]:
    """Plain loop over the 27 faces in physical units: on each face solve the reduced normal
    equations, keep the in-bounds point of lowest objective."""
    w = eps * np.linalg.norm(lam, 2) ** 2
    h = lam.T @ lam + w * np.eye(3)
    b = lam.T @ tau
    best, best_f = None, np.inf
    for face in product((None, -i_max, i_max), repeat=3):
        free = [k for k in range(3) if face[k] is None]
        x = np.array([0.0 if v is None else v for v in face])
        if free:
            fixed = [k for k in range(3) if face[k] is not None]
            rhs = b[free] - h[np.ix_(free, fixed)] @ x[fixed]
            x[free] = np.linalg.solve(h[np.ix_(free, free)], rhs)
        if np.abs(x).max() > i_max * (1 + 1e-12):
            continue
        f = constrained_objective(lam, tau, x, eps)
        if f < best_f:
            best, best_f = x, f
    return best, best_f


def _saturating_torque(lam: np.ndarray, n: np.ndarray, rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    """A torque ⟂ n (realisable direction) scaled so that ‖Λ⁺τ‖∞ = k ī, k ∈ [lo, hi]."""
    u = np.cross(n, rng.normal(size=3))
    u *= I_MAX / np.abs(np.linalg.pinv(lam) @ u).max()
    return u * rng.uniform(lo, hi)


def test_pinv_exact_when_feasible(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    solver = QpAllocator()
    for _ in range(300):
        lam, n = _pose(config, navion, rng)
        tau = _saturating_torque(lam, n, rng, 0.05, 0.99)
        ref = np.linalg.pinv(lam, rcond=1e-9) @ tau
        for method in ("pinv", "constrained", "clip"):
            r = allocate(lam, tau, I_MAX, method=method, solver=solver)
            assert r.method == "pinv" and not r.active_constraint and not r.pinv_violation
            np.testing.assert_allclose(r.currents_a, ref, rtol=1e-9, atol=1e-9)
            assert r.residual_rel < 1e-10
            assert np.abs(r.currents_a).max() <= I_MAX


def test_torques_from_n_transpose_lambda_are_realisable(config: Config, navion: MpemModel,
                                                         rng: np.random.Generator) -> None:
    """``nᵀΛ = 0`` and rank 2: every τ ⟂ n (τ = n × w) is realised exactly by pinv; the
    component along n is never realised."""
    for _ in range(200):
        lam, n = _pose(config, navion, rng)
        tau = np.cross(n, rng.normal(size=3)) * 1e-6
        r = allocate(lam, tau, 1e6, method="pinv")
        assert r.residual_rel < 1e-9
        r_n = allocate(lam, tau + 1e-6 * n, 1e6, method="pinv")
        np.testing.assert_allclose(lam @ r_n.currents_a, tau, rtol=1e-8, atol=1e-18)


def test_nullspace_and_current_norm(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    """``Λz = 0``, ``i_pinv ⟂ ker Λ`` and Eq. nullspace_current_norm."""
    for _ in range(200):
        lam, n = _pose(config, navion, rng)
        z = nullspace(lam)
        assert abs(np.linalg.norm(z) - 1.0) < 1e-12
        assert np.linalg.norm(lam @ z) <= 1e-12 * np.linalg.norm(lam, 2)
        tau = _saturating_torque(lam, n, rng, 0.1, 3.0)
        i_p = allocate(lam, tau, I_MAX, method="pinv").currents_a
        assert abs(i_p @ z) <= 1e-10 * np.linalg.norm(i_p)
        for eta in rng.normal(scale=30.0, size=3):
            i = i_p + eta * z
            np.testing.assert_allclose(lam @ i, lam @ i_p, rtol=1e-9, atol=1e-13 * np.abs(tau).max())
            np.testing.assert_allclose(i @ i, i_p @ i_p + eta**2, rtol=1e-12)


@pytest.mark.parametrize("backend", QpAllocator.BACKENDS)
def test_constrained_equals_exact_enumeration(config: Config, navion: MpemModel, rng: np.random.Generator,
                                              backend: str) -> None:
    """Thousands of saturating cases: constrained (active set or OSQP, certified) matches a
    plain face enumeration to a relative objective gap ≤ 1e-9, always within ±ī; with OSQP,
    OSQP's answer carries most."""
    solver = QpAllocator(backend=backend)
    methods: dict[str, int] = {}
    for _ in range(2000):
        lam, n = _pose(config, navion, rng)
        tau = _saturating_torque(lam, n, rng, 1.01, 4.0)
        r = allocate(lam, tau, I_MAX, eps=EPS, solver=solver)
        methods[r.method] = methods.get(r.method, 0) + 1
        assert r.pinv_violation and r.active_constraint
        assert np.abs(r.currents_a).max() <= I_MAX
        _, f_ref = _enumerate_oracle(lam, tau, I_MAX, EPS)
        f = constrained_objective(lam, tau, r.currents_a, EPS)
        assert (f - f_ref) / f_ref <= 1e-9
        np.testing.assert_allclose(r.residual_rel, np.linalg.norm(lam @ r.currents_a - tau) / np.linalg.norm(tau),
                                   rtol=1e-9)
        if r.method == "qp":  # OSQP's own point is close to the certified optimum it was refined to
            assert -1e-9 <= r.qp_objective_gap_rel <= 1e-3
    if backend == "osqp":
        assert set(methods) <= {"qp", "exact"}
        assert methods.get("qp", 0) >= 0.8 * 2000, methods
    else:
        assert set(methods) == {"exact"}


def test_warm_start_along_a_saturating_trajectory(config: Config, navion: MpemModel) -> None:
    """Successive loop problems are similar: along a 100 Hz trajectory (α swinging, the torque
    rotating beyond pinv's reach) the previous working set is optimal in most periods, and
    every period's currents equal the enumeration's."""
    w2m = config.mpem_to_world.inverse()
    p_m = w2m.apply(np.array([0.0, 0.0, 0.437]))
    solver = QpAllocator()
    statuses: dict[str, int] = {}
    for k in range(400):
        t_s = 0.01 * k
        a = np.radians(5.0) * np.sin(2 * np.pi * 0.75 * t_s)
        n_m = w2m.apply_vector(np.array([np.sin(a), 0.0, np.cos(a)]))
        lam = allocation_matrix(n_m, p_m, navion, config.tip.m_abs_am2, config.tip.lever_m)
        u = np.cross(n_m, [np.cos(0.6 * np.pi * t_s), np.sin(0.6 * np.pi * t_s), 0.0])
        tau = u * (1.5 * I_MAX / np.abs(np.linalg.pinv(lam) @ u).max())
        r = allocate(lam, tau, I_MAX, eps=EPS, solver=solver)
        statuses[r.qp_status] = statuses.get(r.qp_status, 0) + 1
        _, f_ref = _enumerate_oracle(lam, tau, I_MAX, EPS)
        assert (constrained_objective(lam, tau, r.currents_a, EPS) - f_ref) / f_ref <= 1e-9
    assert statuses.get("warm", 0) >= 0.9 * 400, statuses


def _realisable_saturating(config: Config, navion: MpemModel, rng: np.random.Generator, n_cases: int):
    """τ = Λ i_true with ‖i_true‖∞ = 0.999 ī but ‖Λ⁺τ‖∞ > ī: only the nullspace realises it."""
    out = []
    while len(out) < n_cases:
        lam, _ = _pose(config, navion, rng)
        i_true = rng.uniform(-1.0, 1.0, 3)
        i_true *= 0.999 * I_MAX / np.abs(i_true).max()
        tau = lam @ i_true
        if np.abs(np.linalg.pinv(lam, rcond=1e-9) @ tau).max() > I_MAX:
            out.append((lam, tau))
    return out


@pytest.mark.parametrize(("eps", "max_residual"), [(1e-9, 1e-5), (1e-6, 2e-3)])
def test_feasible_torque_realised_through_nullspace(config: Config, navion: MpemModel, rng: np.random.Generator,
                                                    eps: float, max_residual: float) -> None:
    """When some ‖i‖∞ ≤ ī realises τ but pinv does not, constrained allocation realises it up
    to the regularisation bias, which vanishes as ε → 0 (paper Sec. allocation): ≤ 1e-5 for
    every case at ε = 1e-9; at the configured ε = 1e-6 the median is ≤ 1e-5 (bias ∝ ε, largest
    where the feasible set is a short piece of the nullspace line).  Clipping is strictly worse."""
    solver = QpAllocator()
    residuals = []
    for lam, tau in _realisable_saturating(config, navion, rng, 300):
        r = allocate(lam, tau, I_MAX, eps=eps, solver=solver)
        assert r.pinv_violation and r.active_constraint and np.abs(r.currents_a).max() <= I_MAX
        residuals.append(r.residual_rel)
        clip = allocate(lam, tau, I_MAX, method="clip")
        assert clip.method == "clip" and clip.active_constraint and np.abs(clip.currents_a).max() <= I_MAX
        assert clip.residual_rel > 10 * r.residual_rel
    assert max(residuals) <= max_residual
    assert np.median(residuals) <= 1e-5 * eps / 1e-6


def test_clip_never_better_under_active_constraints(config: Config, navion: MpemModel,
                                                    rng: np.random.Generator) -> None:
    """Clipping pinv is feasible, so never better in Eq. regularized_allocation's objective;
    strictly worse unless the clipped vector is itself the optimum (a corner, for torques far
    beyond reach)."""
    solver = QpAllocator()
    n_strict = 0
    for _ in range(300):
        lam, n = _pose(config, navion, rng)
        tau = _saturating_torque(lam, n, rng, 1.05, 3.0)
        r = allocate(lam, tau, I_MAX, solver=solver)
        clip = allocate(lam, tau, I_MAX, method="clip")
        np.testing.assert_allclose(clip.currents_a, np.clip(r.currents_pinv_a, -I_MAX, I_MAX))
        f_c = constrained_objective(lam, tau, r.currents_a, EPS)
        f_clip = constrained_objective(lam, tau, clip.currents_a, EPS)
        assert f_clip >= f_c * (1 - 1e-12)
        if np.abs(clip.currents_a - r.currents_a).max() > 1e-6 * I_MAX:
            assert f_clip > f_c * (1 + 1e-9)
            n_strict += 1
        # pinv currents are the unconstrained Moore–Penrose solution, reported for telemetry
        np.testing.assert_allclose(r.currents_pinv_a, np.linalg.pinv(lam, rcond=1e-9) @ tau, rtol=1e-9)
    assert n_strict >= 150


def test_fallback_to_exact_when_osqp_inexact(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    """An OSQP problem that may not converge (one iteration) falls back to the exact solver."""
    solver = QpAllocator(backend="osqp", max_iter=1)
    for _ in range(50):
        lam, n = _pose(config, navion, rng)
        tau = _saturating_torque(lam, n, rng, 1.2, 3.0)
        r = allocate(lam, tau, I_MAX, solver=solver)
        assert r.method == "exact" and r.qp_status in ("inexact", "corrected", "interior")
        _, f_ref = _enumerate_oracle(lam, tau, I_MAX, EPS)
        assert abs(constrained_objective(lam, tau, r.currents_a, EPS) - f_ref) <= 1e-9 * f_ref


def test_temporary_solver_and_zero_torque(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    lam, n = _pose(config, navion, rng)
    tau = _saturating_torque(lam, n, rng, 1.5, 1.5)
    r1 = allocate(lam, tau, I_MAX)  # solver=None: a temporary, cold QpAllocator
    r2 = allocate(lam, tau, I_MAX, solver=QpAllocator(backend="osqp"))
    np.testing.assert_allclose(r1.currents_a, r2.currents_a, rtol=1e-8, atol=1e-9)
    assert r1.solve_us > 0.0
    z = allocate(lam, np.zeros(3), I_MAX)
    assert z.method == "zero" and z.residual_rel == 0.0 and not z.currents_a.any()
    with pytest.raises(ValueError, match="coils"):
        allocate(lam, tau, I_MAX, solver=QpAllocator(n_coils=2))
    with pytest.raises(ValueError, match="backend"):
        QpAllocator(backend="cvxpy")


def test_allocate_field(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    """Field alignment ``A_b⁺ b_SP``: exact within bounds, clamped (and flagged) beyond."""
    w2m = config.mpem_to_world.inverse()
    for _ in range(100):
        p_m = w2m.apply(np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.25, 0.55)]))
        a_b = navion.actuation_matrix(p_m)[:3]
        i_true = rng.uniform(-40.0, 40.0, 3)
        b_sp = a_b @ i_true
        r = allocate_field(a_b, b_sp, I_MAX)
        assert r.method == "pinv" and not r.active_constraint
        np.testing.assert_allclose(r.currents_a, i_true, rtol=1e-9, atol=1e-9)
        assert r.residual_rel < 1e-10
        big = allocate_field(a_b, 3.0 * b_sp / (np.abs(i_true).max() / I_MAX), I_MAX)
        assert big.method == "clip" and big.active_constraint and big.pinv_violation
        assert np.abs(big.currents_a).max() == pytest.approx(I_MAX)
        np.testing.assert_allclose(big.currents_a, np.clip(big.currents_pinv_a, -I_MAX, I_MAX))
        b_big = 3.0 * b_sp / (np.abs(i_true).max() / I_MAX)
        assert big.residual_rel == pytest.approx(np.linalg.norm(a_b @ big.currents_a - b_big) / np.linalg.norm(b_big))


@pytest.mark.parametrize(
    ("lam", "tau", "i_max", "kw", "match"),
    [
        (np.full((3, 3), np.nan), np.ones(3), 45.0, {}, "non-finite"),
        (np.ones((2, 3)), np.ones(3), 45.0, {}, "shape"),
        (np.ones(3), np.ones(3), 45.0, {}, "shape"),
        (np.eye(3), np.ones(2), 45.0, {}, "shape"),
        (np.eye(3), np.array([1.0, np.inf, 0.0]), 45.0, {}, "non-finite"),
        (np.eye(3), np.ones(3), 0.0, {}, "i_max"),
        (np.eye(3), np.ones(3), -1.0, {}, "i_max"),
        (np.eye(3), np.ones(3), float("nan"), {}, "i_max"),
        (np.eye(3), np.ones(3), 45.0, {"method": "lsq"}, "method"),
        (np.eye(3), np.ones(3), 45.0, {"eps": 0.0}, "eps"),
    ],
)
def test_input_validation(lam, tau, i_max, kw, match) -> None:
    with pytest.raises(ValueError, match=match):
        allocate(lam, tau, i_max, **kw)


def test_field_input_validation() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        allocate_field(np.eye(3), np.array([np.nan, 0, 0]), 45.0)
    with pytest.raises(ValueError, match="shape"):
        allocate_field(np.eye(4), np.ones(3), 45.0)
    with pytest.raises(ValueError, match="i_max"):
        allocate_field(np.eye(3), np.ones(3), 0.0)


@pytest.mark.parametrize("eps", [1e-10, 1e-6, 1e-2])
def test_constrained_across_scales_and_regularisation(config: Config, navion: MpemModel, rng: np.random.Generator,
                                                      eps: float) -> None:
    """Torques from just beyond pinv's reach (1 + 1e-6) to 1e4 times it, warm-started from
    unrelated previous problems, for ε from 1e-10 to 1e-2: the enumeration's optimum."""
    solver = QpAllocator()
    for k in range(300):
        lam, n = _pose(config, navion, rng)
        tau = _saturating_torque(lam, n, rng, 1.0, 1.0) * (1.0 + 1e-6 if k % 3 == 0 else 10 ** rng.uniform(0, 4))
        r = allocate(lam, tau, I_MAX, eps=eps, solver=solver)
        assert r.pinv_violation and np.abs(r.currents_a).max() <= I_MAX
        _, f_ref = _enumerate_oracle(lam, tau, I_MAX, eps)
        assert (constrained_objective(lam, tau, r.currents_a, eps) - f_ref) / f_ref <= 1e-9


@pytest.mark.parametrize("n_coils", [1, 2, 3, 4, 6])
def test_pinv_of_any_rank_and_coil_count_equals_numpy(rng: np.random.Generator, n_coils: int) -> None:
    """The plain-float pseudoinverse (LAPACK's SVD, rank under PINV_RTOL) against numpy's pinv at
    the same relative cutoff, for (3, C) matrices of every rank, scaled from 1e-12 to 1e3."""
    for _ in range(200):
        rank = int(rng.integers(0, min(3, n_coils) + 1))
        lam = rng.normal(size=(3, rank)) @ rng.normal(size=(rank, n_coils)) * 10.0 ** rng.uniform(-12, 3)
        tau = rng.normal(size=3) * np.abs(lam).max() if rank else rng.normal(size=3)
        r = allocate(lam, tau, 1e30, method="pinv")
        ref = np.linalg.pinv(lam, rcond=1e-9) @ tau
        np.testing.assert_allclose(r.currents_pinv_a, ref, rtol=1e-8, atol=1e-9 * np.abs(ref).max())
        assert r.method == ("zero" if rank == 0 else "pinv") and r.currents_a.shape == (n_coils,)


def test_large_finite_entries_are_not_taken_for_non_finite_ones() -> None:
    """Finiteness is read from the sum of the entries; a sum that overflows is checked entry by entry."""
    lam = np.array([[1e308, 1e308, 0.0], [0.0, 1e308, 1e308], [0.0, 0.0, 0.0]])
    r = allocate(lam, np.array([1e308, 0.0, 0.0]), 45.0, method="pinv")
    assert np.isfinite(r.currents_pinv_a).all()
    with pytest.raises(ValueError, match="non-finite"):
        allocate(np.where(np.eye(3) > 0, np.inf, 1.0), np.ones(3), 45.0)
    with pytest.raises(ValueError, match="non-finite"):
        allocate(np.eye(3), np.array([0.0, 0.0, np.nan]), 45.0)


def test_body_torque_in_the_model_frame_equals_the_rotation_matrices(config: Config, rng: np.random.Generator) -> None:
    """``body_torque_m`` against ``R_MW body_rotation(α, β, R_WH)[:, :2] τ`` built from the matrices."""
    from control.allocation import body_torque_m
    from control.frames import body_rotation

    r_mw = config.mpem_to_world.inverse().rotation
    for _ in range(200):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        r_wh = q * np.sign(np.linalg.det(q))
        a, b = rng.uniform(-1.5, 1.5, 2)
        tau = rng.normal(size=2) * 1e-6
        ref = r_mw @ (body_rotation(a, b, r_wh)[:, :2] @ tau)
        np.testing.assert_allclose(body_torque_m(a, b, r_wh, r_mw.tolist(), tau), ref, rtol=0, atol=1e-15 * 1e-6)


def test_closed_form_rank2_pseudoinverse_against_numpy(config: Config, navion: MpemModel,
                                                       rng: np.random.Generator) -> None:
    """``_pinv_rank2`` (adjugate, Cramer's rule) against numpy's SVD pinv and ‖Λ‖₂: the loop's Λ
    at random poses and random rank-2 matrices from 1e-12 to 1e3; None (the SVD instead) for
    rank 3, rank 1, σ₂ ≪ σ₁ and σ₁ ≈ σ₂."""
    from control.pinv import pinv_rank2 as _pinv_rank2

    cases = [_pose(config, navion, rng)[0] for _ in range(300)]
    cases += [rng.normal(size=(3, 2)) @ rng.normal(size=(2, 3)) * 10.0 ** rng.uniform(-12, 3) for _ in range(700)]
    taken = 0
    for lam in cases:
        y = rng.normal(size=3) * np.abs(lam).max()
        got = _pinv_rank2(lam.tolist(), y.tolist())
        if got is None:
            continue
        taken += 1
        ref = np.linalg.pinv(lam, rcond=1e-9) @ y
        np.testing.assert_allclose(got[0], ref, rtol=0, atol=1e-10 * np.abs(ref).max())
        assert got[1] == pytest.approx(np.linalg.norm(lam, 2), rel=1e-10)
    assert taken >= 990
    assert _pinv_rank2(rng.normal(size=(3, 3)).tolist(), [1.0, 2.0, 3.0]) is None               # rank 3
    assert _pinv_rank2(np.outer(rng.normal(size=3), rng.normal(size=3)).tolist(), [1.0, 0.0, 0.0]) is None
    q1, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q2, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    for s2 in (1e-6, 1.0 - 1e-9):        # σ₂ ≪ σ₁, and σ₁ ≈ σ₂: left to the SVD
        lam = q1 @ np.diag([1.0, s2, 0.0]) @ q2.T
        assert _pinv_rank2(lam.tolist(), [1.0, 2.0, 3.0]) is None
        np.testing.assert_allclose(allocate(lam, np.array([1.0, 2.0, 3.0]), 1e30, method="pinv").currents_pinv_a,
                                   np.linalg.pinv(lam, rcond=1e-9) @ [1.0, 2.0, 3.0], rtol=1e-9)
