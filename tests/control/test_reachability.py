"""The reachability rule of attitude setpoints (control/reachability.py, issue 18 item 3).

Oracles: a regular polygon's radial function in closed form; scipy's HiGHS for "the coils can
make this torque within ±ī" at random poses (everything the rule calls reachable is, and the
rule gives away little); the attitude law's proportional torque for the holding torque's
direction; the small-angle axes of the body frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from control.allocation import allocation_matrix
from control.config import Config
from control.controllers.attitude import reduced_attitude_torque
from control.frames import body_rotation, n_from_angles
from control.headroom import headroom_at_pose
from control.magnetics import MpemModel
from control.reachability import (
    average_holding_torque_nm,
    body_polar_angles_rad,
    clip_to_headroom_nm,
    headroom_fraction,
    holding_torque_body_nm,
    polygon_radius_nm,
    setpoint_reach,
)

I_MAX = 45.0


def test_polygon_radius_of_a_regular_polygon() -> None:
    """Regular N-gon of circumradius R: ``R cos(π/N) / cos(φ − φ_mid)`` between two vertices;
    the vertices themselves exactly; the order of the samples does not matter."""
    rng = np.random.default_rng(3)
    for n in (3, 7, 36):
        th = np.arange(n) * 2 * math.pi / n + 0.3
        r = np.full(n, 2.5)
        perm = rng.permutation(n)
        for q in rng.uniform(-10, 10, 50):
            k = math.floor((q - 0.3) / (2 * math.pi / n))
            mid = 0.3 + (k + 0.5) * 2 * math.pi / n
            want = 2.5 * math.cos(math.pi / n) / math.cos(q - mid)
            assert polygon_radius_nm(th[perm], r[perm], q) == pytest.approx(want, rel=1e-12)
        for t in th:
            assert polygon_radius_nm(th, r, t) == pytest.approx(2.5, rel=1e-12)


def test_polygon_radius_bad_input() -> None:
    th = np.arange(36) * math.pi / 18
    with pytest.raises(ValueError, match="gap"):
        polygon_radius_nm(th[:18], np.ones(18), 0.0)      # a half circle only
    with pytest.raises(ValueError):
        polygon_radius_nm(th, -np.ones(36), 0.0)
    with pytest.raises(ValueError):
        polygon_radius_nm(th[:2], np.ones(2), 0.0)
    with pytest.raises(ValueError):
        holding_torque_body_nm(0, 0, 0.1, 0, np.eye(3), [0, 0], 0.0)


def _lp_feasible(lam_b: np.ndarray, tau_b: np.ndarray, lim: float) -> bool:
    """Does some ``|i_k| ≤ ī`` give ``Λ_B i = τ`` (Λ_B (2, C) in body x, y)?  HiGHS in
    variables of order one (x = i/ī, torques scaled by ‖Λ_B‖ ī)."""
    scale = np.linalg.norm(lam_b, 2) * lim
    res = linprog(c=np.zeros(lam_b.shape[1]), A_eq=lam_b * lim / scale, b_eq=tau_b / scale,
                  bounds=[(-1, 1)] * lam_b.shape[1], method="highs")
    return res.status == 0


def _ray_line(u: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
    """Where the ray s u (s > 0) meets the line through p and q (inf if it does not)."""
    e = q - p
    den = u[0] * e[1] - u[1] * e[0]
    s = (p[0] * q[1] - p[1] * q[0]) / den if abs(den) > 1e-300 else math.inf
    return s if s > 0 else math.inf


def _outer_bound(ang: np.ndarray, rad: np.ndarray, q: float) -> float:
    """Convexity's outer bound between the samples bracketing q: the lines through the two
    neighbouring edges, extended (the boundary cannot leave the region they cut off)."""
    th = np.mod(ang, 2 * math.pi)
    o = np.argsort(th)
    th, rad = th[o], rad[o]
    pts = rad[:, None] * np.stack([np.cos(th), np.sin(th)], axis=1)
    m = th.size
    k = int(np.searchsorted(th, q % (2 * math.pi), side="right")) % m
    j = (k - 1) % m
    u = np.array([math.cos(q), math.sin(q)])
    return min(_ray_line(u, pts[(j - 1) % m], pts[j]), _ray_line(u, pts[k], pts[(k + 1) % m]))


def test_rule_is_conservative_against_linear_programs(config: Config, navion: MpemModel,
                                                      rng: np.random.Generator) -> None:
    """At random poses and directions: torques the polygon of the 36-direction headroom calls
    reachable (99.9 % of ρ_poly) are realisable within ±ī by HiGHS (pinv's by Λ⁺); the exact
    radial function (bisection on the LP) lies between the polygon and convexity's outer bound
    from the neighbouring samples.  How much the polygon gives away is printed."""
    w2m = config.mpem_to_world.inverse()
    r_wh = config.world_from_holder.rotation
    loss = []
    for _ in range(12):
        a, b = rng.uniform(-0.4, 0.4, 2)
        r_wb = body_rotation(a, b, r_wh)
        p_w = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.3, 0.55)])
        lam_m = allocation_matrix(w2m.apply_vector(r_wb[:, 2]), w2m.apply(p_w), navion, config.tip.m_abs_am2,
                                  config.tip.lever_m)
        hr = headroom_at_pose(lam_m, r_wb, config.mpem_to_world.rotation, I_MAX)
        ang = body_polar_angles_rad(hr.directions, r_wb)
        assert np.allclose(np.exp(1j * ang), np.exp(1j * np.arange(36) * math.pi / 18), atol=1e-9)  # 0°, 10°, …
        lam_b = (r_wb[:, :2].T @ config.mpem_to_world.rotation) @ lam_m
        for q in rng.uniform(-math.pi, math.pi, 8):
            u = np.array([math.cos(q), math.sin(q)])
            rho = polygon_radius_nm(ang, hr.torque_max_nm, q)
            assert _lp_feasible(lam_b, 0.999 * rho * u, I_MAX)
            assert headroom_fraction(0.999 * rho * u, ang, hr.torque_max_nm) == pytest.approx(0.999)
            outer = _outer_bound(ang, hr.torque_max_nm, q)
            assert not _lp_feasible(lam_b, 1.001 * outer * u, I_MAX)
            lo, hi = 0.999 * rho, 1.001 * outer       # the exact radial function, bisected on the LP
            for _ in range(25):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if _lp_feasible(lam_b, mid * u, I_MAX) else (lo, mid)
            assert 0.999 * rho <= lo <= 1.001 * outer
            loss.append(1.0 - rho / lo)
            rho_p = polygon_radius_nm(ang, hr.torque_max_pinv_nm, q)
            assert np.abs(np.linalg.pinv(lam_b) @ (0.999 * rho_p * u)).max() <= I_MAX
    print(f"\nreachability polygon (36 directions) below the exact headroom: median {np.median(loss) * 100:.2f} %,"
          f" worst {max(loss) * 100:.2f} % (next to a vertex of the zonotope)")


def test_holding_torque_direction_is_the_attitude_laws_and_magnitude_theta_over_k(rng: np.random.Generator) -> None:
    """From rest (τ_now = 0) the holding torque points where the attitude law's proportional
    torque ``k_p R(n × n_SP)`` points, with magnitude θ/K; small steps follow the body axes
    (τ_Bx ↔ Δβ, τ_By ↔ Δα cos β); τ_now adds."""
    r_wh = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    k = 4.03e4
    for _ in range(50):
        a, b, a_sp, b_sp = rng.uniform(-0.6, 0.6, 4)
        tau = holding_torque_body_nm(a, b, a_sp, b_sp, r_wh, [0.0, 0.0], k)
        r_wb = body_rotation(a, b, r_wh)
        n, n_sp = r_wb[:, 2], n_from_angles(a_sp, b_sp, r_wh)
        law = reduced_attitude_torque(n, n_sp, r_wb, np.zeros(3), 1.0, np.zeros((2, 2)))
        theta = math.acos(float(np.clip(n @ n_sp, -1, 1)))
        assert np.linalg.norm(tau) == pytest.approx(theta / k, rel=1e-9)
        assert float(tau @ law) == pytest.approx(float(np.linalg.norm(tau) * np.linalg.norm(law)), rel=1e-9)
        held = holding_torque_body_nm(a, b, a_sp, b_sp, r_wh, [1e-6, -2e-6], k)
        assert np.allclose(held, tau + np.array([1e-6, -2e-6]), rtol=0, atol=1e-18)
    d = 1e-4
    tx = holding_torque_body_nm(0.2, 0.1, 0.2, 0.1 + d, r_wh, [0, 0], k)
    ty = holding_torque_body_nm(0.2, 0.1, 0.2 + d, 0.1, r_wh, [0, 0], k)
    assert tx == pytest.approx([d / k, 0.0], abs=1e-6 * d / k)
    assert ty == pytest.approx([0.0, d * math.cos(0.1) / k], abs=1e-3 * d / k)


def test_setpoint_classes() -> None:
    """A circular headroom (pinv 1 µN m, constrained 2 µN m) and K = 0.05 rad/µN m: steps of
    0.03, 0.07 and 0.12 rad need 0.6, 1.4 and 2.4 µN m: pinv, constrained, unreachable; a
    torque held already counts (τ_now)."""
    r_wh = np.eye(3)
    r_wb = body_rotation(0.0, 0.0, r_wh)
    th = np.arange(36) * math.pi / 18
    dirs = np.cos(th)[:, None] * r_wb[:, 0] + np.sin(th)[:, None] * r_wb[:, 1]
    k = 0.05e6
    got = [setpoint_reach(0.0, 0.0, math.degrees(s), 0.0, r_wh, [0.0, 0.0], k, dirs, np.full(36, 2e-6),
                          np.full(36, 1e-6)) for s in (0.03, 0.07, 0.12)]
    assert [g.reach for g in got] == ["pinv", "constrained", "unreachable"]
    assert got[0].torque_body_nm == pytest.approx([0.0, 0.03 / k], rel=1e-9)
    # along +τy (a sample direction, 90°) the polygon is exact: fraction = |τ| / 2 µN m
    assert got[0].fraction == pytest.approx(0.03 / k / 2e-6, rel=1e-9)
    assert got[2].fraction == pytest.approx(0.12 / k / 2e-6, rel=1e-9)
    # a saturated command counts with what it realises: 3 µN m along +τy realises 2 µN m
    ang = np.arange(36) * math.pi / 18
    assert clip_to_headroom_nm([0.0, 3e-6], ang, np.full(36, 2e-6)) == pytest.approx([0.0, 2e-6], rel=1e-12)
    assert clip_to_headroom_nm([1e-6, 0.0], ang, np.full(36, 2e-6)) == pytest.approx([1e-6, 0.0], rel=1e-12)
    assert (clip_to_headroom_nm([1e-6, 0.0], ang, np.zeros(36)) == 0).all()
    held = setpoint_reach(0.0, 0.0, math.degrees(0.03), 0.0, r_wh, [0.0, 1.5e-6], k, dirs, np.full(36, 2e-6),
                          np.full(36, 1e-6))
    assert held.reach == "unreachable"


def test_average_holding_torque_steps() -> None:
    """The first sample as is (clipped), then the exponential weight 1 − e^{−dt/τ}: after one
    time constant 63.2 % of a step; never beyond the headroom."""
    ang = np.arange(36) * math.pi / 18
    rad = np.full(36, 2e-6)
    first = average_holding_torque_nm(None, [5e-6, 0.0], 0.01, ang, rad)
    assert first == pytest.approx([2e-6, 0.0], rel=1e-12)
    tau = first
    for _ in range(25):             # 25 × 10 ms = one time constant of 0.25 s
        tau = average_holding_torque_nm(tau, [0.0, 0.0], 0.01, ang, rad)
    assert tau[0] == pytest.approx(2e-6 * math.exp(-1.0), rel=1e-9)
