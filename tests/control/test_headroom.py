"""Torque headroom (issue 18 item 1) against independent linear programs (scipy's HiGHS) at
random poses, per-coil limits, the pinv figure against its definition, and the margins."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.optimize import linprog

from control.allocation import allocate, allocation_matrix
from control.config import Config
from control.headroom import HEADROOM_DIRECTIONS, headroom_at_pose, headroom_directions, torque_headroom
from control.magnetics import MpemModel
from control.workspace import plane_basis

I_MAX = 45.0


def _pose(config: Config, navion: MpemModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(Λ, n) in the MPEM frame at a random pose of the workspace (W: |x|, |y| ≤ 0.1 m, z ∈ [0.25, 0.55] m)."""
    w2m = config.mpem_to_world.inverse()
    p_m = w2m.apply(np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.25, 0.55)]))
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    return allocation_matrix(n, p_m, navion, config.tip.m_abs_am2, config.tip.lever_m), n


def _lp_max_torque(lam: np.ndarray, u: np.ndarray, lim: np.ndarray) -> float:
    """max s s.t. Λ i = s û, −ī_k ≤ i_k ≤ ī_k by HiGHS, in variables of order 1:
    x = i/ī and σ = s/‖Λ diag(ī)‖₂ (HiGHS's tolerances are absolute)."""
    c = lam.shape[1]
    scale = np.linalg.norm(lam * lim, 2)
    a_eq = np.hstack([lam * lim / scale, -u[:, None]])
    res = linprog(c=[0.0] * c + [-1.0], A_eq=a_eq, b_eq=np.zeros(3), bounds=[(-1, 1)] * c + [(0, None)],
                  method="highs")
    assert res.status == 0
    return float(res.x[c]) * scale


def _lp_max_torque_pinv(lam: np.ndarray, u: np.ndarray, lim: np.ndarray) -> float:
    """max s s.t. −ī ≤ s Λ⁺ û ≤ ī, as an LP in σ = s/‖Λ‖₂ alone (numpy's pinv)."""
    scale = np.linalg.norm(lam, 2)
    p = (np.linalg.pinv(lam) @ u) * scale
    res = linprog(c=[-1.0], A_ub=np.vstack([p[:, None], -p[:, None]]), b_ub=np.concatenate([lim, lim]),
                  bounds=[(0, None)], method="highs")
    assert res.status == 0
    return float(res.x[0]) * scale


def test_headroom_matches_linear_programs_at_random_poses(config: Config, navion: MpemModel,
                                                          rng: np.random.Generator) -> None:
    """36 directions at 40 random poses, uniform and per-coil (thermally derated) limits:
    constrained and pinv headroom within 1 % of HiGHS (in fact ~1e-7); the nullspace never
    gives less than pinv, and strictly more in some direction at most poses."""
    more = 0
    for k in range(40):
        lam, n = _pose(config, navion, rng)
        lim = np.full(3, I_MAX) if k % 2 == 0 else rng.uniform(30.0, I_MAX, 3)
        e = plane_basis(n)
        hr = torque_headroom(lam, n, headroom_directions(e[:, 0], e[:, 1]), lim)
        assert hr.directions.shape == (HEADROOM_DIRECTIONS, 3)
        for j, u in enumerate(hr.directions):
            s_lp = _lp_max_torque(lam, u, lim)
            assert hr.torque_max_nm[j] == pytest.approx(s_lp, rel=1e-2)
            assert hr.torque_max_nm[j] == pytest.approx(s_lp, rel=1e-6)
            assert hr.torque_max_pinv_nm[j] == pytest.approx(_lp_max_torque_pinv(lam, u, lim), rel=1e-6)
        assert (hr.torque_max_nm >= hr.torque_max_pinv_nm).all()
        more += bool((hr.torque_max_nm > 1.01 * hr.torque_max_pinv_nm).any())
    assert more >= 30


def test_headroom_is_what_the_allocator_realises(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    """99.9 % of the headroom is realised by constrained allocation within ī (the ε → 0
    limit), pinv's headroom exactly by pinv; beyond it the residual is no longer small."""
    for _ in range(20):
        lam, n = _pose(config, navion, rng)
        e = plane_basis(n)
        hr = torque_headroom(lam, n, headroom_directions(e[:, 0], e[:, 1], 12), I_MAX)
        for j, u in enumerate(hr.directions):
            r = allocate(lam, 0.999 * hr.torque_max_nm[j] * u, I_MAX, eps=1e-10)
            assert r.residual_rel < 1e-5 and np.abs(r.currents_a).max() <= I_MAX
            p = allocate(lam, hr.torque_max_pinv_nm[j] * u * (1 - 1e-9), I_MAX, method="pinv")
            assert np.abs(p.currents_a).max() <= I_MAX and not p.pinv_violation
            beyond = allocate(lam, 1.05 * hr.torque_max_nm[j] * u, I_MAX, eps=1e-10)
            assert beyond.residual_rel > 1e-3


def test_coil_margins_and_directions() -> None:
    lam = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 2.0, 1.0]]) * 1e-6  # rows ⟂ n = e_x
    n = np.array([1.0, 0.0, 0.0])
    d = headroom_directions(np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), 4)
    np.testing.assert_allclose(d, [[0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, -1]], atol=1e-15)
    hr = torque_headroom(lam, n, d, np.array([45.0, 40.0, 30.0]), np.array([10.0, -40.0, 0.0]))
    np.testing.assert_allclose(hr.coil_margin_a, [35.0, 0.0, 30.0])
    # along e_y: i0 + i2 = s/1e-6 with i0 ≤ 45, i2 ≤ 30 and 2 i1 + i2 = 0 (|i1| ≤ 40): s = 75e-6
    assert hr.torque_max_nm[0] == pytest.approx(75e-6, rel=1e-12)
    # along e_z: 2 i1 + i2 with i0 + i2 = 0: 2·40 + 30 = 110e-6
    assert hr.torque_max_nm[1] == pytest.approx(110e-6, rel=1e-12)
    # collinear generators (rank 1): only ± their direction is realisable
    one = torque_headroom(np.array([[0.0] * 3, [1.0, 2.0, -1.0], [0.0] * 3]) * 1e-6, n, d, 45.0)
    np.testing.assert_allclose(one.torque_max_nm, [180e-6, 0.0, 180e-6, 0.0], atol=1e-18)
    np.testing.assert_allclose(one.torque_max_pinv_nm[[1, 3]], 0.0)
    zero = torque_headroom(np.zeros((3, 3)), n, d, 45.0)
    assert not zero.torque_max_nm.any() and not zero.torque_max_pinv_nm.any()


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"lam": np.full((3, 3), np.nan)}, "lam"),
        ({"lam": np.ones((2, 3))}, "lam"),
        ({"n": np.array([1.0, 1.0, 0.0])}, "unit"),
        ({"directions": np.array([[1.0, 0.0, 0.0]])}, "perpendicular"),
        ({"directions": np.array([[0.0, 2.0, 0.0]])}, "unit"),
        ({"i_limit_a": 0.0}, "i_limit_a"),
        ({"i_limit_a": np.array([45.0, -1.0, 45.0])}, "i_limit_a"),
        ({"currents_a": np.ones(2)}, "currents_a"),
        ({"lam": np.eye(3)}, "nᵀΛ = 0"),
    ],
)
def test_input_validation(kw: dict, match: str) -> None:
    args = {"lam": np.array([[0.0] * 3, [1.0, 0.0, 1.0], [0.0, 2.0, 1.0]]), "n": np.array([1.0, 0.0, 0.0]),
            "directions": np.array([[0.0, 1.0, 0.0]]), "i_limit_a": 45.0, "currents_a": None}
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        torque_headroom(**args)


def test_headroom_cost_printed(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    """Prints the per-call cost (the 20 Hz budget is 50 ms; the benchmark reports it too)."""
    lam, n = _pose(config, navion, rng)
    e = plane_basis(n)
    d = headroom_directions(e[:, 0], e[:, 1])
    t0 = time.perf_counter()
    for _ in range(200):
        torque_headroom(lam, n, d, I_MAX, np.zeros(3))
    print(f"torque_headroom: {(time.perf_counter() - t0) / 200 * 1e6:.1f} µs per call (36 directions)")


def test_headroom_at_pose_in_world_frame(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    """The loop's form: Λ in M, directions at the body frame's polar angles in W.  The
    figures do not depend on the frame (the same as in M with the directions rotated), and
    direction 0 is e_Bx, direction 9 (90°) is e_By."""
    from control.frames import body_rotation

    m2w = config.mpem_to_world
    r_wm = m2w.rotation
    for _ in range(10):
        r_wb = body_rotation(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), config.world_from_holder.rotation)
        n_w = r_wb[:, 2]
        p_m = m2w.inverse().apply(np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.437]))
        lam_m = allocation_matrix(r_wm.T @ n_w, p_m, navion, config.tip.m_abs_am2, config.tip.lever_m)
        i = rng.uniform(-45.0, 45.0, 3)
        hr = headroom_at_pose(lam_m, r_wb, r_wm, I_MAX, i)
        np.testing.assert_allclose(hr.directions[0], r_wb[:, 0], atol=1e-15)
        np.testing.assert_allclose(hr.directions[9], r_wb[:, 1], atol=1e-15)
        ref = torque_headroom(lam_m, r_wm.T @ n_w, hr.directions @ r_wm, I_MAX, i)
        np.testing.assert_allclose(hr.torque_max_nm, ref.torque_max_nm, rtol=1e-9)
        np.testing.assert_allclose(hr.torque_max_pinv_nm, ref.torque_max_pinv_nm, rtol=1e-9)
        np.testing.assert_allclose(hr.coil_margin_a, I_MAX - np.abs(i))
        for j in (0, 17, 30):
            assert hr.torque_max_nm[j] == pytest.approx(_lp_max_torque(lam_m, r_wm.T @ hr.directions[j],
                                                                       np.full(3, I_MAX)), rel=1e-6)


def test_loop_frames_carry_the_headroom_at_20_hz(config: Config, navion: MpemModel) -> None:
    """Every frame with a pose carries the newest headroom, recomputed every 5th period at
    100 Hz at that period's pose and written currents (after the period: the next frame carries
    it): against the LP at that pose (to the 6 significant digits the frame keeps), the margins
    of the written currents."""
    from tests.control.test_telemetry import _frames

    cfg = config
    # the exact model every period: the LP oracle below is evaluated at the frame's own pose to 6
    # digits (the loop's A(p) cache errs by < 0.05 %: tests/control/test_actuation_cache.py)
    frames = _frames(30, {"allocation": {"model_cache_tol_m": 0.0}})
    with_pose = [f for f in frames if f.tip.alpha_deg is not None]
    assert len(with_pose) >= 25 and all(f.headroom is not None for f in with_pose[1:])
    by_t = {f.t_s: f for f in frames}
    carried = {f.headroom.t_s: f.headroom for f in with_pose[1:]}
    computed = [by_t[t] for t in sorted(carried)]   # the frames it was computed at
    gaps = np.diff([round(f.seq) for f in computed])
    assert len(computed) >= 5 and set(gaps.tolist()) == {5}
    for f in with_pose[1:]:  # the newest one: computed one to five periods before
        assert 0.01 - 1e-9 <= f.t_s - f.headroom.t_s <= 0.05 + 1e-9
    w2m = cfg.mpem_to_world.inverse()
    f = computed[-1]
    assert f.state == "running" and max(map(abs, f.currents.cmd_a)) > 0.1
    hr = carried[f.t_s]
    n_w = np.array(f.tip.n_w)
    lam_m = allocation_matrix(w2m.apply_vector(n_w), w2m.apply(np.array(f.tip.p_w_m)), navion,
                              cfg.tip.m_abs_am2, cfg.tip.lever_m)
    d = np.array(hr.directions_w)
    assert d.shape == (HEADROOM_DIRECTIONS, 3) and np.abs(d @ n_w).max() < 1e-5
    lim = np.full(3, f.currents.limit_a)
    for j in (0, 9, 20):
        u = d[j] - (d[j] @ n_w) * n_w
        s_lp = _lp_max_torque(lam_m, w2m.apply_vector(u / np.linalg.norm(u)), lim)
        assert hr.torque_max_nm[j] == pytest.approx(s_lp, rel=1e-5)
    np.testing.assert_allclose(hr.coil_margin_a, f.currents.limit_a - np.abs(f.currents.cmd_a), atol=1e-4)
    assert all(a >= b for a, b in zip(hr.torque_max_nm, hr.torque_max_pinv_nm, strict=True))
