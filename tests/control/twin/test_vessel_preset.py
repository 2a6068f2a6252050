"""Vessel preset: the paper's allocation-limit trials (Figs. allocation_limit, max_distance)
under the DEFAULT twin, whose true field (the model fitted to the measurements) differs from the
controller's (the shipped calibration).

Along α = 5° sin(2π 0.75 t) at 437 mm (β = 0) and β = 5.5° sin(2π 0.75 t) at 549 mm (α = 0),
about the holder axis, the torque the twin's tip needs (J ω̇ + c ω minus the elastic torque,
from the system's own parameters) must come from the TRUE field.  Two independent oracles:

- feasibility with a margin: the least ‖i‖∞ of field-effective current realising it exactly
  under the truth (an LP, scipy linprog/HiGHS), mapped back through the gain saturation, stays
  ≥ 5 % below 45 A throughout;
- an active constraint in the controller: where its pseudoinverse is not clipped, feedback
  settles on a commanded torque τ' whose currents i = Λ_ctrl⁺ τ' give the needed torque under the
  truth, Λ_true sat(i) = τ with i = V c, V the row space of Λ_ctrl and sat the amplifiers' gain
  saturation above 40 A (solved with scipy fsolve from the linear solution, no allocator code);
  that ‖i‖∞ exceeds 45 A in part of each cycle, not all.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import fsolve, linprog

from control.config import Config
from control.magnetics import MpemModel, load_mpem
from control.twin.system import TwinSystem

from .conftest import allocation_w

MARGIN = 0.05   # of current, through the gain saturation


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


def _sat(i: np.ndarray, knee: float = 40.0, w: float = 4.5) -> np.ndarray:
    return np.where(np.abs(i) > knee, np.sign(i) * (knee + w * np.tanh((np.abs(i) - knee) / w)), i)


def _controller_pinv(lam_ctrl: np.ndarray, lam_true: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Currents i = Λ_ctrl⁺ τ' with Λ_true sat(i) = τ (the controller's unclipped steady state)."""
    _, _, vt = np.linalg.svd(lam_ctrl)
    v = vt[:2].T                                  # row space of Λ_ctrl (C, 2)
    u, _, _ = np.linalg.svd(lam_true)
    plane = u[:, :2].T                            # the two independent rows (n⊥)
    c0, *_ = np.linalg.lstsq(lam_true @ v, tau, rcond=None)
    scale = np.linalg.norm(tau)
    c = fsolve(lambda x: plane @ (lam_true @ _sat(v @ x) - tau) / scale, c0, xtol=1e-12)
    assert np.linalg.norm(lam_true @ _sat(v @ c) - tau) < 1e-8 * scale
    return v @ c


def _trial(config: Config, truth: MpemModel, ctrl: MpemModel, distance_m: float, axis: str, amp_deg: float):
    s = TwinSystem(config, seed=0, preset="vessel", cameras=False)
    s.place_tip_at_distance(distance_m)
    p = s.preset
    k, j_in, c = p.stiffness_nm_per_rad, p.inertia_kg_m2, p.damping_nms_per_rad
    rest = s.rest_direction_h()
    r_wh = s.world_from_holder.rotation
    w = 2 * np.pi * 0.75
    a0 = np.radians(amp_deg)
    e_axis = np.array([0.0, 1.0, 0.0]) if axis == "alpha" else np.array([1.0, 0.0, 0.0])
    ctrl_max, exact_max = [], []
    for t in np.linspace(0.0, 1 / 0.75, 80, endpoint=False):
        ang, rate, acc = a0 * np.sin(w * t), a0 * w * np.cos(w * t), -a0 * w * w * np.sin(w * t)
        ca, sa = np.cos(ang), np.sin(ang)
        n_h = np.array([sa, 0.0, ca]) if axis == "alpha" else np.array([0.0, -sa, ca])
        s.set_tip_state(n_h)
        cr = np.cross(n_h, rest)
        theta = np.arctan2(np.linalg.norm(cr), n_h @ rest)
        tau_el = k * theta * cr / np.linalg.norm(cr) if np.linalg.norm(cr) > 1e-12 else np.zeros(3)
        tau_h = j_in * acc * e_axis + c * rate * e_axis - tau_el
        tau_h -= (tau_h @ n_h) * n_h
        lam_true = allocation_w(s, truth)
        tau_w = r_wh @ tau_h
        ctrl_max.append(np.abs(_controller_pinv(allocation_w(s, ctrl), lam_true, tau_w)).max())
        exact_max.append(_min_inf_norm(lam_true, tau_w))
    return np.array(ctrl_max), np.array(exact_max), s


@pytest.mark.parametrize(("distance_m", "axis", "amp_deg"), [(0.437, "alpha", 5.0), (0.549, "beta", 5.5)])
def test_constraint_active_but_feasible_with_margin(config: Config, truth: MpemModel, distance_m: float,
                                                     axis: str, amp_deg: float) -> None:
    ctrl = load_mpem(config.resolve(config.magnetics.model_file))
    assert config.twin.truth_model_file != config.magnetics.model_file   # the default twin has a mismatch
    ctrl_max, exact_max, s = _trial(config, truth, ctrl, distance_m, axis, amp_deg)
    assert s.true_tip_pose_w()[0][2] == pytest.approx(distance_m, abs=0.003)
    over = ctrl_max > 45.0
    assert 0.03 < over.mean() < 0.5, over.mean()
    e = exact_max.max()
    actual = e if e <= 40.0 else 40.0 + 4.5 * np.arctanh((e - 40.0) / 4.5)   # inverse of the saturation
    assert actual <= (1 - MARGIN) * 45.0, (e, actual)


def test_free_wire_stays_far_below_the_limit(config: Config, truth: MpemModel) -> None:
    # The water preset (no walls) needs only a few amperes for the same trial: the walls matter.
    s = TwinSystem(config, seed=0, preset="water", cameras=False)
    s.place_tip_at_distance(0.437)
    s.set_tip_state(np.array([np.sin(np.radians(5)), 0.0, np.cos(np.radians(5))]))
    tau_h = s.preset.stiffness_nm_per_rad * np.radians(5) * np.array([0.0, 1.0, 0.0])
    lam = allocation_w(s, truth)
    assert np.abs(np.linalg.pinv(lam) @ (s.world_from_holder.rotation @ tau_h)).max() < 5.0
