"""Vessel preset: the paper's allocation-limit trials (Figs. allocation_limit, max_distance).

Along α = 5° sin(2π 0.75 t) at 437 mm (β = 0) and β = 5.5° sin(2π 0.75 t) at 549 mm (α = 0),
about the holder axis, the torque the twin's tip needs (J ω̇ + c ω minus the elastic torque,
from the system's own parameters) is allocated with the TRUE model at the magnet's position:
the pseudoinverse exceeds 45 A in part of each cycle, not all, and an exact solution with
‖i‖∞ ≤ 45 A exists throughout (checked with an LP, scipy linprog/HiGHS, as the oracle).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from control.config import Config
from control.magnetics import MpemModel
from control.twin.system import TwinSystem

from .conftest import allocation_w


def _min_inf_norm(lam: np.ndarray, tau: np.ndarray) -> float:
    """min ‖i‖∞ s.t. Λ i = τ (LP in (i, s)); the two independent rows (the plane n⊥), scaled
    by ‖Λ‖₂ so that the solver's absolute tolerances are meaningful."""
    u, sv, _ = np.linalg.svd(lam)
    lam, tau = u[:, :2].T @ lam / sv[0], u[:, :2].T @ tau / sv[0]
    c = lam.shape[1]
    a_ub = np.block([[np.eye(c), -np.ones((c, 1))], [-np.eye(c), -np.ones((c, 1))]])
    res = linprog(np.r_[np.zeros(c), 1.0], A_ub=a_ub, b_ub=np.zeros(2 * c),
                  A_eq=np.c_[lam, np.zeros(2)], b_eq=tau, bounds=[(None, None)] * c + [(0, None)], method="highs")
    assert res.status == 0
    return float(res.x[-1])


def _trial(config: Config, truth: MpemModel, distance_m: float, axis: str, amp_deg: float):
    s = TwinSystem(config, seed=0, preset="vessel", cameras=False)
    s.place_tip_at_distance(distance_m)
    p = s.preset
    k, j_in, c = p.stiffness_nm_per_rad, p.inertia_kg_m2, p.damping_nms_per_rad
    rest = s.rest_direction_h()
    r_wh = s.world_from_holder.rotation
    w = 2 * np.pi * 0.75
    a0 = np.radians(amp_deg)
    e_axis = np.array([0.0, 1.0, 0.0]) if axis == "alpha" else np.array([1.0, 0.0, 0.0])
    pinv_max, exact_max = [], []
    for t in np.linspace(0.0, 1 / 0.75, 80, endpoint=False):
        ang, rate, acc = a0 * np.sin(w * t), a0 * w * np.cos(w * t), -a0 * w * w * np.sin(w * t)
        ca, sa = np.cos(ang), np.sin(ang)
        n_h = np.array([sa, 0.0, ca]) if axis == "alpha" else np.array([0.0, -sa, ca])
        s.set_tip_state(n_h)
        cr = np.cross(n_h, rest)
        theta = np.arctan2(np.linalg.norm(cr), n_h @ rest)
        tau_el = k * theta * cr / np.linalg.norm(cr)
        tau_h = j_in * acc * e_axis + c * rate * e_axis - tau_el
        tau_h -= (tau_h @ n_h) * n_h
        lam = allocation_w(s, truth)
        tau_w = r_wh @ tau_h
        pinv_max.append(np.abs(np.linalg.pinv(lam) @ tau_w).max())
        exact_max.append(_min_inf_norm(lam, tau_w))
    return np.array(pinv_max), np.array(exact_max), s


@pytest.mark.parametrize(("distance_m", "axis", "amp_deg"), [(0.437, "alpha", 5.0), (0.549, "beta", 5.5)])
def test_pinv_exceeds_45_a_but_bounded_solution_exists(config: Config, truth: MpemModel, distance_m: float,
                                                       axis: str, amp_deg: float) -> None:
    pinv_max, exact_max, s = _trial(config, truth, distance_m, axis, amp_deg)
    assert s.true_tip_pose_w()[0][2] == pytest.approx(distance_m, abs=0.002)
    over = pinv_max > 45.0
    assert 0.03 < over.mean() < 0.5, over.mean()
    assert exact_max.max() < 44.5, exact_max.max()
    assert np.all(exact_max <= pinv_max + 1e-9)


def test_free_wire_stays_far_below_the_limit(config: Config, truth: MpemModel) -> None:
    # The water preset (no walls) needs only a few amperes for the same trial: the walls matter.
    s = TwinSystem(config, seed=0, preset="water", cameras=False)
    s.place_tip_at_distance(0.437)
    s.set_tip_state(np.array([np.sin(np.radians(5)), 0.0, np.cos(np.radians(5))]))
    tau_h = s.preset.stiffness_nm_per_rad * np.radians(5) * np.array([0.0, 1.0, 0.0])
    lam = allocation_w(s, truth)
    assert np.abs(np.linalg.pinv(lam) @ (s.world_from_holder.rotation @ tau_h)).max() < 5.0
