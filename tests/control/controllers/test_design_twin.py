"""Designed default gains on the batch twin: a closed-loop step against the loop model's
prediction, and held-out tracking cases (distances and amplitudes no trial spec uses) with no
gains in the spec, graded on the twin's TRUE tip angle."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import load_config
from control.controllers.design import default_grid, loop_frf
from control.controllers.margins import closed_loop_bandwidth_hz
from control.controllers.resolve import design_for, resolve_design
from control.trials import TrialSpec, run_trial
from tests.control.controllers.test_design import discrete_loop


def _step_prediction(env: str, n: int, integral: bool) -> tuple[np.ndarray, float, float]:
    """Model step response (true angle per unit reference, rad/rad) of the designed loop (the
    exact discrete loop of test_design, with the integrator state when ``integral``: the
    reference enters it as T_s r per tick), plus its final value and closed-loop bandwidth."""
    over = {"controllers": {"integral": {"enabled": integral}}}
    cfg = resolve_design(load_config(extra=over), env)
    d = design_for(load_config(extra=over), env)
    a = cfg.controllers.attitude
    ki = cfg.controllers.integral.ki_nm_per_rad_s or 0.0
    assert (ki > 0.0) == integral
    ss = discrete_loop(d.plant, a.kp_nm_per_rad, a.kd_nms_per_rad, cfg.estimator.model, d.loop, ki=ki)
    x = np.zeros(ss.A.shape[0])
    y = np.empty(n)
    for k in range(n):
        y[k] = x[0]
        u = -(ss.C @ x)[0] + a.kp_nm_per_rad * 1.0
        x = ss.A @ x + ss.B[:, 0] * u
        if ki:
            x[-1] += d.loop.t_s * 1.0
    f = default_grid(d.loop)
    bw = closed_loop_bandwidth_hz(f, loop_frf(f, d.plant, d.loop, a.kp_nm_per_rad, a.kd_nms_per_rad,
                                              cfg.estimator.model, ki))
    return y, float(y[-1]), bw


@pytest.mark.parametrize("env,integral", [("water", False), ("vessel", False), ("vessel", True)])
def test_closed_loop_step_on_the_twin_matches_the_predicted_loop(env: str, integral: bool) -> None:
    """Feedback alone (no learning): a 2° step in α.  The twin's true-angle response settles
    where the model's does, and its 10–90 % rise time is that of the predicted loop (P(D) alone,
    and with the integral term: then it ends at the set point, within 5 % of the step by 3 s)."""
    step_deg = 2.0
    spec = TrialSpec(name=f"step_{env}", environment=env, tip_distance_m=0.30, controller="attitude",
                     pose_source="twin_pose", pose_rate_hz=100,
                     reference={"axis": "alpha", "amplitude_deg": 0.0, "offset_deg": step_deg, "frequency_hz": 0.5},
                     repetitive={"enabled": False}, integral={"enabled": integral},
                     duration_s=4.0 if integral else 1.5, rmse_periods=1, seed=11)
    res = run_trial(spec, keep_rows=True)
    rows = res["rows"]
    alpha = np.array([r["alpha_true_deg"] for r in rows])
    y0 = alpha[0]
    resp = (alpha - y0) / step_deg
    model, final, bw = _step_prediction(env, len(rows), integral)
    twin_final = float(np.mean(resp[-50:]))
    print(f"{env}: final value twin {twin_final:.3f}, model {final:.3f}; bandwidth {bw:.2f} Hz")
    assert twin_final == pytest.approx(final, rel=0.10)

    def rise(y: np.ndarray, yf: float) -> float:
        i10 = int(np.argmax(y >= 0.1 * yf))
        i90 = int(np.argmax(y >= 0.9 * yf))
        return (i90 - i10) * 0.01

    t_twin, t_model = rise(resp, twin_final), rise(model, final)
    print(f"{env}: rise time twin {t_twin * 1e3:.0f} ms, model {t_model * 1e3:.0f} ms")
    # with the integral the 90 % point is the slow pole λ = k_i K/(1 + k_p K): 10 % for K's error at 300 mm
    assert t_twin == pytest.approx(t_model, abs=0.02, rel=0.1 if integral else 0.0)
    if integral:
        assert abs(1.0 - float(np.mean(resp[290:310]))) < 0.05


# Held-out cases: (environment, axis, amplitude °, distance m, pose rate Hz).  The specs use
# 437/549 mm (vessel) and 300 mm (water) at 0.75 Hz, and no spec runs in air; these use other
# distances and 0.5 Hz, at both pose rates (15 Hz: the multirate loop design).
HELD_OUT = [
    ("vessel", "alpha", 4.0, 0.41, 100),
    ("vessel", "beta", 4.5, 0.50, 100),
    ("water", "alpha", 4.5, 0.38, 100),
    ("air", "alpha", 4.5, 0.33, 100),
    ("vessel", "alpha", 4.0, 0.41, 15),
    ("vessel", "beta", 4.5, 0.50, 15),
    ("water", "beta", 4.0, 0.34, 15),
    ("air", "alpha", 4.5, 0.33, 15),      # 0.263 deg: the closest to the 0.3 deg target
]


@pytest.mark.slow
@pytest.mark.parametrize("env,axis,amp,dist,rate", HELD_OUT)
def test_default_gains_track_held_out_cases(env: str, axis: str, amp: float, dist: float, rate: int) -> None:
    spec = TrialSpec(name=f"held_out_{env}_{axis}", environment=env, tip_distance_m=dist, controller="attitude",
                     pose_source="twin_pose", pose_rate_hz=rate,
                     reference={"axis": axis, "amplitude_deg": amp, "frequency_hz": 0.5},
                     duration_s=30.0, rmse_periods=5, seed=21)
    m = run_trial(spec)["metrics"]
    rmse_true = m["rmse_true_deg"][axis]
    print(f"{env} {axis} {amp}° {dist * 1e3:.0f} mm {rate} Hz: true RMSE {rmse_true:.3f}°, estimate "
          f"{m['rmse_deg'][axis]:.3f}°, max |i| {m['max_abs_current_a']:.1f} A")
    assert rmse_true <= 0.3


# Held-out set points with the integral term (on by default with repetitive control off): a 5°
# step from rest at distances no spec uses, both pose rates, every preset.
HELD_OUT_STEPS = [
    ("vessel", "alpha", 0.41, 100),
    ("vessel", "beta", 0.50, 15),
    ("water", "alpha", 0.38, 100),
    ("water", "beta", 0.34, 15),
    ("air", "alpha", 0.33, 100),      # 0.42 deg over 3-4 s: the closest to the 0.5 deg target
    ("air", "alpha", 0.33, 15),
]


@pytest.mark.slow
@pytest.mark.parametrize("env,axis,dist,rate", HELD_OUT_STEPS)
def test_default_gains_settle_a_held_out_step(env: str, axis: str, dist: float, rate: int) -> None:
    spec = TrialSpec(name=f"held_out_step_{env}_{axis}", environment=env, tip_distance_m=dist, controller="attitude",
                     pose_source="twin_pose", pose_rate_hz=rate,
                     reference={"axis": axis, "amplitude_deg": 0.0, "offset_deg": 5.0, "frequency_hz": 0.75},
                     repetitive={"enabled": False}, duration_s=4.5, seed=5)
    assert spec.integral_enabled()
    rows = run_trial(spec, keep_rows=True)["rows"]
    t = np.array([r["t_s"] for r in rows])
    err = np.abs(np.array([r[f"{axis}_true_deg"] for r in rows]) - 5.0)
    window = err[(t >= 3.0) & (t <= 4.0)]
    print(f"{env} {axis} {dist * 1e3:.0f} mm {rate} Hz: 5 deg step, max true error over 3-4 s {window.max():.3f} deg")
    assert window.max() <= 0.5
