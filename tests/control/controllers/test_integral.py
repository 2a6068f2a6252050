"""Integral action (control/controllers/integral.py) against independent oracles.

- Margins of the designed P + I loop: the exact discrete loop assembled from ``scipy.signal``
  (``test_design.discrete_loop`` with its integrator state), by ``dfreqresp`` and by closed-loop
  eigenvalues, at 100 Hz; at 15 Hz the event-driven simulation (``test_multirate._simulate``:
  the real delay-aware Kalman filter, the exact plant) is stable below and unstable above the
  gain margin the lifted model predicts.
- Zero static error whatever the plant gain: the same simulation with the real ``IntegralTerm``
  and the plant's K ×0.5, ×1, ×2 (the P loop alone keeps 1/(1 + k_p K) of the step, closed form).
- Anti-windup: the term itself (frozen, unwinding only), and the runtime on the batch twin
  (deadman drop resets it; an unreachable setpoint at a low current limit does not wind it up).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.controllers import multirate as mr
from control.controllers.design import KINEMATIC_MODELS, Loop, design_attitude, design_controller, lifted
from control.controllers.integral import KP_FRACTIONS, IntegralTerm, design_integral
from tests.control.controllers.test_design import PLANTS, _eig_gain_margin_db, _oracle_margins, discrete_loop
from tests.control.controllers.test_multirate import _grows, _simulate


@pytest.mark.parametrize("env", ["air", "water", "vessel"])
def test_designed_integral_margins_hold_on_the_exact_discrete_loop(env: str) -> None:
    plant, loop = PLANTS[env], Loop(pose_rate_hz=100.0)
    d = design_controller(plant, loop)
    a, i = d.attitude, d.integral
    assert i is not None and i.targets_met and a.targets_met
    assert i.time_constant_s == pytest.approx(1.0, rel=1e-6)
    ss = discrete_loop(plant, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model, loop, ki=i.ki_nm_per_rad_s)
    gm, pm, _f, _h = _oracle_margins(ss)
    gm_eig = _eig_gain_margin_db(ss)
    print(f"{env}: k_p K {a.loop_gain:.3g} (P only {d.p_only.loop_gain:.3g}), k_i K "
          f"{i.ki_nm_per_rad_s * plant.K_rad_per_nm:.3g} 1/s; GM design {a.gain_margin_db:.2f} dB, dfreqresp "
          f"{gm:.2f}, eigenvalues {gm_eig:.2f}; PM design {a.phase_margin_deg:.1f}, dfreqresp {pm:.1f}")
    assert gm_eig == pytest.approx(gm, abs=0.05)
    assert gm_eig >= 6.0 - 0.5
    assert a.gain_margin_db == pytest.approx(gm_eig, abs=0.5)
    assert pm >= 45.0 - 3.0
    assert a.phase_margin_deg == pytest.approx(pm, abs=3.0)


def test_integral_rule_takes_the_largest_kp_that_allows_the_time_constant() -> None:
    """The next k_p up the grid, with the k_i the time constant asks of it, breaks a margin on the
    exact loop (unless the P design's own k_p was kept)."""
    plant, loop = PLANTS["vessel"], Loop(pose_rate_hz=100.0)
    p = design_attitude(plant, loop)
    i = design_integral(plant, loop, p.kp_nm_per_rad, p.kd_nms_per_rad, p.estimator_model)
    frac = i.kp_nm_per_rad / p.kp_nm_per_rad
    assert frac < 1.0                      # at the P design's k_p the integral has no margin left
    up = KP_FRACTIONS[KP_FRACTIONS.index(round(frac, 2)) - 1] * p.kp_nm_per_rad
    k = plant.K_rad_per_nm
    ss = discrete_loop(plant, up, p.kd_nms_per_rad, p.estimator_model, loop, ki=(1.0 + up * k) / k)
    gm, pm, _f, _h = _oracle_margins(ss)
    print(f"k_p fraction {frac:.2f}; one step up: GM {gm:.2f} dB, PM {pm:.1f} deg")
    assert gm < 6.0 or pm < 45.0


@pytest.mark.parametrize("env", ["air", "water", "vessel"])
def test_lifted_integral_margin_is_where_the_simulated_15hz_loop_goes_unstable(env: str) -> None:
    plant, loop = PLANTS[env], Loop(pose_rate_hz=15.0)
    p = design_attitude(plant, loop, models=KINEMATIC_MODELS)
    i = design_integral(plant, loop, p.kp_nm_per_rad, p.kd_nms_per_rad, p.estimator_model)
    ll = lifted(plant, loop, p.estimator_model, True)
    gm = mr.gain_margin_db(ll, i.kp_nm_per_rad, p.kd_nms_per_rad, ki=i.ki_nm_per_rad_s)
    assert gm >= 6.0 - 1e-6

    def run(db: float) -> float:
        g = 10 ** (db / 20)
        y = _simulate(plant, loop, i.kp_nm_per_rad, p.kd_nms_per_rad, p.estimator_model, g, 8.0,
                      ki=i.ki_nm_per_rad_s)
        return _grows(y, loop.t_s)

    r_below, r_above = run(gm - 1.0), run(gm + 1.0)
    print(f"{env} 15 Hz with integral: GM {gm:.2f} dB; peak ratio at GM - 1 dB {r_below:.3g}, at GM + 1 dB "
          f"{r_above:.3g}")
    assert r_below < 0.7
    assert r_above > 1.4


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.0])
def test_step_leaves_no_static_error_whatever_the_plant_gain(scale: float) -> None:
    """Gains designed for K, plant with K × scale: a 2° step with the real IntegralTerm ends at
    the set point; P alone (closed form 1/(1 + k_p K scale)) would keep a quarter to 60 % of it."""
    import dataclasses

    design_plant, loop = PLANTS["water"], Loop(pose_rate_hz=100.0)
    d = design_controller(design_plant, loop)
    a, i = d.attitude, d.integral
    true_plant = dataclasses.replace(design_plant, K_rad_per_nm=design_plant.K_rad_per_nm * scale)
    term = IntegralTerm(i.ki_nm_per_rad_s)
    ref = math.radians(2.0)

    def law(alpha_hat: float, rate: float) -> float:
        tau = a.kp_nm_per_rad * (ref - alpha_hat) - a.kd_nms_per_rad * rate + term.torque_nm()[1]
        term.advance(ref - alpha_hat, 0.0, loop.t_s, True)
        return tau

    y = _simulate(true_plant, loop, 0.0, 0.0, a.estimator_model, 1.0, 12.0, alpha0_rad=0.0, law=law)
    final_err = ref - float(np.mean(y[-100:]))
    p_only_err = 1.0 / (1.0 + a.kp_nm_per_rad * true_plant.K_rad_per_nm)
    print(f"K x {scale}: error left {math.degrees(final_err):.4f} deg of 2 (P alone: {2 * p_only_err:.2f} deg)")
    assert abs(final_err) < 0.01 * ref
    assert p_only_err > 0.2


def test_term_is_frozen_without_a_pose_and_only_unwinds_when_saturated() -> None:
    t = IntegralTerm(2.0)
    t.advance(0.1, -0.2, 0.01, pose_valid=True)
    np.testing.assert_allclose(t.z_rad_s, [-0.002, 0.001])              # (β, α) order, rad s
    np.testing.assert_allclose(t.torque_nm(), [-0.004, 0.002])
    t.advance(0.1, -0.2, 0.01, pose_valid=False)                         # no pose: frozen
    np.testing.assert_allclose(t.z_rad_s, [-0.002, 0.001])
    t.saturated = True
    t.advance(0.1, -0.2, 0.01, pose_valid=True)                          # would wind further: no
    np.testing.assert_allclose(t.z_rad_s, [-0.002, 0.001])
    t.advance(-0.05, 0.3, 0.01, pose_valid=True)                         # unwinds, not past zero
    np.testing.assert_allclose(t.z_rad_s, [0.0, 0.0005])
    t.reset()
    assert not t.saturated and not t.z_rad_s.any()
    with pytest.raises(ValueError, match="ki_nm_per_rad_s"):
        IntegralTerm(-1.0)
    with pytest.raises(ValueError, match="finite"):
        IntegralTerm(1.0).advance(float("nan"), 0.0, 0.01, True)


@pytest.mark.parametrize("env", ["air", "water", "vessel"])
@pytest.mark.parametrize("rate", [100.0, 15.0])
def test_repetitive_design_at_the_integral_s_kp_contracts(env: str, rate: float) -> None:
    d = design_controller(PLANTS[env], Loop(pose_rate_hz=rate))
    assert d.integral is not None
    assert d.repetitive.rho_max <= 0.95, (env, rate, d.repetitive)


# --- anti-windup in the loop (batch twin, default config: vessel, 437 mm) ----------------------------


def _attitude_operator(extra: dict | None = None):
    from tests.control.test_runtime import _operator, _runtime

    rt = _runtime(extra)
    _operator(rt, "attitude")
    return rt


def _hold_deadman(rt, n: int, seq0: int):
    from tests.control.test_runtime import _drive

    return _drive(rt, (0.0, 0.0), n, seq0)


def test_deadman_drop_resets_the_integral_and_driving_resumes_from_zero() -> None:
    from tests.control.test_runtime import _steps

    rt = _attitude_operator()
    assert rt.controllers.integral.active
    _hold_deadman(rt, 20, 0)
    rt.set_reference(math.radians(3.0), 0.0)
    frames = _hold_deadman(rt, 150, 20)
    assert frames[-1].state == "running"
    assert abs(rt.controllers.integral.z_rad_s[1]) > 1e-3            # it integrated the α error
    assert frames[-1].controller.info["tau_i_nm"][1] > 0.0
    # the operator lets go: no command for longer than the deadman -> hold, integral reset
    held = _steps(rt, round(2 * rt.cfg.safety.deadman_ms * 1e-3 / rt.period_s))
    assert held[-1].state == "hold"
    assert not rt.controllers.integral.z_rad_s.any()
    resumed = _hold_deadman(rt, 5, 200)
    first = next(f for f in resumed if f.state == "running")
    np.testing.assert_allclose(first.controller.info["tau_i_nm"], 0.0)


def test_unreachable_setpoint_at_the_current_limit_does_not_wind_the_integral_up() -> None:
    """15 A per coil cannot hold 6° at 437 mm (it reaches 2.3°): while the allocation leaves the
    torque unrealised the integral term does not grow (a term without anti-windup would integrate
    the whole error); once the set point is reachable again the tip settles without the overshoot
    a wound-up term would give."""
    rt = _attitude_operator({"coils": {"current_limit_a": 15.0},
                             "controllers": {"repetitive": {"enabled": False}}})   # the integral alone
    _hold_deadman(rt, 20, 0)
    rt.set_reference(math.radians(6.0), 0.0)
    ki = rt.controllers.integral.ki_nm_per_rad_s
    tau_i, sat, windup = [], [], 0.0
    seq = 20
    for _ in range(300):
        f = _hold_deadman(rt, 1, seq)[-1]
        seq += 1
        tau_i.append(abs(ki * rt.controllers.integral.z_rad_s[1]))
        sat.append(rt.controllers.integral.saturated)
        windup += ki * rt.period_s * math.radians(6.0 - f.tip.alpha_deg)    # the same law, never frozen
    tau_i_arr, sat_arr = np.array(tau_i), np.array(sat)
    print(f"saturated {sat_arr.mean():.0%} of 3 s; |tau_i| max {tau_i_arr.max():.3g} N m, without anti-windup "
          f"{windup:.3g} N m")
    assert sat_arr[100:].mean() > 0.9, sat_arr.mean()                  # the limit binds
    assert tau_i_arr.max() <= 0.1 * windup
    # reachable again: 1°
    rt.set_reference(math.radians(1.0), 0.0)
    frames = _hold_deadman(rt, 300, seq)
    err = np.array([1.0 - f.truth.alpha_deg for f in frames])
    # it comes down from 2.3°; a wound-up term (7.7e-6 N m instead of 1.8e-7) would hold it far above 1°
    print(f"after the limit: from {frames[0].truth.alpha_deg:.2f} deg, highest after 0.5 s "
          f"{1.0 - err[50:].min():.3f} deg, error at 3 s {err[-1]:.3f} deg")
    assert err[50:].min() > -0.3
    assert abs(err[-1]) < 0.1


def test_resolve_designs_the_integral_with_kp_and_keeps_explicit_gains() -> None:
    from control.config import load_config
    from control.controllers.resolve import design_for, resolve_design

    d = design_for(load_config(), "vessel")
    cfg = resolve_design(load_config(), "vessel")
    assert d.integral is not None and d.p_only is not None
    assert cfg.controllers.integral.ki_nm_per_rad_s == pytest.approx(d.integral.ki_nm_per_rad_s)
    assert cfg.controllers.attitude.kp_nm_per_rad == pytest.approx(d.attitude.kp_nm_per_rad)
    assert d.attitude.kp_nm_per_rad < d.p_only.kp_nm_per_rad            # lowered for the margins with k_i
    off = resolve_design(load_config(extra={"controllers": {"integral": {"enabled": False}}}), "vessel")
    assert off.controllers.integral.ki_nm_per_rad_s is None
    assert off.controllers.attitude.kp_nm_per_rad == pytest.approx(d.p_only.kp_nm_per_rad)   # the paper's P law
    pinned = resolve_design(load_config(extra={"controllers": {"attitude": {"kp_nm_per_rad": 3e-6}}}), "vessel")
    k = d.plant.K_rad_per_nm
    ki = pinned.controllers.integral.ki_nm_per_rad_s
    assert pinned.controllers.attitude.kp_nm_per_rad == 3e-6               # kept; k_i designed for it
    assert (1 + 3e-6 * k) / (ki * k) == pytest.approx(1.0)                 # the 1 s time constant


def test_trials_keep_the_paper_law_under_repetitive_control() -> None:
    from control.trials import TrialSpec

    periodic = TrialSpec(name="p", reference={"amplitude_deg": 4.0})
    assert not periodic.integral_enabled()
    assert periodic.config_overlay()["controllers"]["integral"] == {"enabled": False}
    assert not TrialSpec(name="s", reference={"amplitude_deg": 0.0, "offset_deg": 3.0}).integral_enabled()
    assert TrialSpec(name="n", repetitive={"enabled": False}).integral_enabled()
    assert TrialSpec(name="f", integral={"enabled": True}).integral_enabled()
    # the report's physiology baseline ("feedback alone") is the P(D) loop the learners run on
    from control.report_beyond import PHYSIO_VARIANTS, _physio_spec

    for v in PHYSIO_VARIANTS:
        assert not _physio_spec("physio_cerebral", v, quick=True).integral_enabled()


def test_the_loop_never_combines_the_integral_with_a_learner() -> None:
    """Toggling repetitive control on switches the integral term off (and resets it), off again
    brings it back from zero."""
    rt = _attitude_operator()
    assert not rt.controllers.repetitive_enabled          # the live default: a held set point
    _hold_deadman(rt, 20, 0)
    rt.set_reference(math.radians(3.0), 0.0)
    f = _hold_deadman(rt, 100, 20)[-1]
    assert "tau_i_nm" in f.controller.info and "tau_rc_nm" not in f.controller.info
    rt.controllers.set_repetitive(True)
    f = _hold_deadman(rt, 20, 120)[-1]
    assert "tau_i_nm" not in f.controller.info and "tau_rc_nm" in f.controller.info
    assert not rt.controllers.integral.z_rad_s.any()
    rt.controllers.set_repetitive(False)
    f = _hold_deadman(rt, 1, 140)[-1]
    np.testing.assert_allclose(f.controller.info["tau_i_nm"], 0.0)
