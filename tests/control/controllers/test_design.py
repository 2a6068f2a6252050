"""The gain-design rule against an independent model of the sampled loop.

Oracle: the exact discrete-time loop at the 10 ms tick, assembled here as one state space from
``scipy.signal.cont2discrete`` (ZOH plant, the fractional actuation delay as the split-interval
input), an integer pose-latency delay line and the steady-state Kalman filter obtained by
iterating the Riccati recursion of the real filter's discretisation.  Its margins come from
``scipy.signal.dfreqresp`` and, for the gain margin, from closed-loop eigenvalues.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from control.controllers import multirate as mr
from control.controllers.design import (
    GAIN_SCALES,
    Loop,
    Plant,
    design_attitude,
    design_controller,
    design_repetitive,
    learning_lag_s,
    lifted,
    loop_frf,
    q_response,
)
from control.controllers.margins import stability_margins
from control.estimation import discretise_kinematic

PLANTS = {
    "air": Plant(9.8e5, 4.8, 0.035, 0.048, 0.030),
    "water": Plant(8.3e5, 2.9, 0.40, 0.015, 0.0),
    "vessel": Plant(4.03e4, 12.27, 0.517, 0.0134, 0.0),
}
T_S = 0.01


def kinematic_transition(model: str, tau_s: float) -> np.ndarray:
    """F(τ) of the integrator chain (φ, φ̇[, φ̈]): the filter's prediction across the latency."""
    n = 2 if model == "constant_velocity" else 3
    f = np.eye(n)
    for k in range(1, n):
        f += np.diag(np.full(n - k, tau_s**k / math.factorial(k)), k)
    return f


def _riccati_gain(model: str, q: float, r: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n = 2 if model == "constant_velocity" else 3
    f, _g, qd = discretise_kinematic(n, q, dt)
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    p = np.eye(n)
    for _ in range(5000):
        pm = f @ p @ f.T + qd
        k = pm @ h.T / (h @ pm @ h.T + r**2)
        p = (np.eye(n) - k @ h) @ pm
    return f, k[:, 0]


def discrete_loop(plant: Plant, kp: float, kd: float, model: str, loop: Loop, ki: float = 0.0) -> signal.StateSpace:
    """Open loop u_in → u_out (= −(next control torque)), so that L = −(u_out / u_in) ... here
    returned with the sign such that L(z) is the transfer u_in → −u_out.  With ``ki`` the
    controller also integrates the error: u_k = −k_p φ̂_k − k_d φ̂̇_k + k_i z_k, z_{k+1} = z_k − T_s φ̂_k
    (reference 0)."""
    w0 = 2 * math.pi * plant.f0_hz
    a = np.array([[0.0, 1.0], [-(w0**2), -2 * plant.damping * w0]])
    b = np.array([[0.0], [plant.K_rad_per_nm * w0**2]])
    c = np.array([[1.0, 0.0]])
    t_act = plant.delay_s - T_S / 2 - plant.pose_latency_s
    n_act = math.floor(t_act / T_S + 1e-9)
    frac = t_act - n_act * T_S
    phi = signal.cont2discrete((a, b, c, np.zeros((1, 1))), T_S, "zoh")[0]
    if frac > 1e-12:
        phi_r, g0 = signal.cont2discrete((a, b, c, np.zeros((1, 1))), T_S - frac, "zoh")[:2]
        g_frac = signal.cont2discrete((a, b, c, np.zeros((1, 1))), frac, "zoh")[1]
        gam0, gam1 = g0, phi_r @ g_frac        # u_k over the last T−δ, u_{k−1} over the first δ
    else:
        gam0, gam1 = signal.cont2discrete((a, b, c, np.zeros((1, 1))), T_S, "zoh")[1], np.zeros((2, 1))
    # the input delayed by n_act whole samples: a delay line d_1..d_{n_act+1}
    n_lat = round(plant.pose_latency_s / T_S)
    f_kf, k_kf = _riccati_gain(model, loop.process_noise(model), loop.measurement_noise_rad, T_S)
    nk = f_kf.shape[0]
    nd = n_act + 1                 # u_{k−n_act}, and u_{k−n_act−1} for the fractional part
    ny = n_lat                     # measured-angle delay line
    nz = 1 if ki else 0
    n = 2 + nd + ny + nk + nz
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    ix_p, ix_d, ix_y, ix_x = 0, 2, 2 + nd, 2 + nd + ny
    # delay line: d_0 = u_k (input), d_j+1 ← d_j
    B[ix_d, 0] = 1.0
    for j in range(1, nd):
        A[ix_d + j, ix_d + j - 1] = 1.0
    # plant: x_{k+1} = Φ x_k + Γ0 u_{k−n_act} + Γ1 u_{k−n_act−1}
    A[ix_p:ix_p + 2, ix_p:ix_p + 2] = phi
    if n_act == 0:
        B[ix_p:ix_p + 2, 0] += gam0[:, 0]
        A[ix_p:ix_p + 2, ix_d] += gam1[:, 0]
    else:
        A[ix_p:ix_p + 2, ix_d + n_act - 1] += gam0[:, 0]
        A[ix_p:ix_p + 2, ix_d + n_act] += gam1[:, 0]
    # measured angle y_k = φ_{k−n_lat}
    if ny:
        A[ix_y, ix_p:ix_p + 2] = c[0]
        for j in range(1, ny):
            A[ix_y + j, ix_y + j - 1] = 1.0
        meas_row = np.zeros(n)
        meas_row[ix_y + ny - 1] = 1.0
    else:
        meas_row = np.zeros(n)
        meas_row[ix_p:ix_p + 2] = c[0]
    # posterior KF: x⁺_{k+1} = (I − K H) F x⁺_k + K y_{k+1};  y_{k+1} = meas_row (A x + B u)
    h = np.zeros(nk)
    h[0] = 1.0
    a_f = (np.eye(nk) - np.outer(k_kf, h)) @ f_kf
    A_tmp, B_tmp = A.copy(), B.copy()
    A[ix_x:ix_x + nk, ix_x:ix_x + nk] = a_f
    A[ix_x:ix_x + nk, :] += np.outer(k_kf, meas_row @ A_tmp)
    B[ix_x:ix_x + nk, 0] += k_kf * (meas_row @ B_tmp[:, 0])
    # control torque from the prediction over the latency: u = −[kp, kd, 0] F(T_lat) x⁺
    gain = np.zeros(nk)
    gain[0], gain[1] = kp, kd
    C = np.zeros((1, n))
    C[0, ix_x:ix_x + nk] = gain @ kinematic_transition(model, plant.pose_latency_s)
    if ki:
        iz = n - 1
        est = np.zeros(n)
        est[ix_x:ix_x + nk] = kinematic_transition(model, plant.pose_latency_s)[0]
        A[iz, :] = -T_S * est
        A[iz, iz] = 1.0
        C[0, iz] = -ki
    return signal.StateSpace(A, B, C, np.zeros((1, 1)), dt=T_S)


def _oracle_margins(ss: signal.StateSpace) -> tuple[float, float, np.ndarray, np.ndarray]:
    w = np.geomspace(2 * math.pi * 0.01, math.pi / T_S * 0.998, 20000) * T_S
    _w, h = signal.dfreqresp(ss, w=w)
    f = w / (2 * math.pi * T_S)
    m = stability_margins(f, h)
    return m.gain_margin_db, m.phase_margin_deg, f, h


def _eig_gain_margin_db(ss: signal.StateSpace) -> float:
    """The smallest loop-gain factor g that destabilises u = g·(loop output) (closed-loop eigenvalues)."""

    def stable(g: float) -> bool:
        acl = ss.A - g * ss.B @ ss.C
        return float(np.max(np.abs(np.linalg.eigvals(acl)))) < 1.0

    assert stable(1.0)
    lo, hi = 1.0, 2.0
    while stable(hi):
        lo, hi = hi, hi * 2.0
        assert hi < 1e6
    for _ in range(50):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return 20 * math.log10(lo)


@pytest.mark.parametrize("env", ["air", "water", "vessel"])
def test_designed_margins_hold_on_the_exact_discrete_loop(env: str) -> None:
    plant, loop = PLANTS[env], Loop(pose_rate_hz=100.0)
    d = design_attitude(plant, loop)
    assert d.targets_met
    ss = discrete_loop(plant, d.kp_nm_per_rad, d.kd_nms_per_rad, d.estimator_model, loop)
    gm, pm, _f, _h = _oracle_margins(ss)
    gm_eig = _eig_gain_margin_db(ss)
    print(f"{env}: k_p K = {d.loop_gain:.3g}, k_d = {d.kd_nms_per_rad:.3g}, {d.estimator_model}; GM design "
          f"{d.gain_margin_db:.2f} dB, dfreqresp {gm:.2f}, eigenvalues {gm_eig:.2f}; PM design "
          f"{d.phase_margin_deg:.1f}, dfreqresp {pm:.1f}")
    assert gm_eig == pytest.approx(gm, abs=0.05)             # the two oracles agree
    assert gm_eig >= 6.0 - 0.5                                # the target, within the aliasing the rule neglects
    assert d.gain_margin_db == pytest.approx(gm_eig, abs=0.5)
    if math.isfinite(d.phase_margin_deg):
        assert pm >= 45.0 - 3.0
        assert d.phase_margin_deg == pytest.approx(pm, abs=3.0)


def test_design_is_the_largest_gain_meeting_the_targets() -> None:
    """10 % more k_p than the rule's (same k_d and model) breaks a target on the exact loop."""
    plant, loop = PLANTS["vessel"], Loop(pose_rate_hz=100.0)
    d = design_attitude(plant, loop)
    ss = discrete_loop(plant, 1.1 * d.kp_nm_per_rad, d.kd_nms_per_rad, d.estimator_model, loop)
    gm, pm, _f, _h = _oracle_margins(ss)
    assert gm < 6.0 or pm < 45.0


def test_loop_frf_matches_the_exact_discrete_loop_at_low_frequency() -> None:
    plant, loop = PLANTS["water"], Loop(pose_rate_hz=100.0)
    kp, kd = 1.5e-6, 5e-8
    ss = discrete_loop(plant, kp, kd, "constant_velocity", loop)
    f = np.array([0.1, 0.5, 1.0, 2.0, 5.0])
    _w, h = signal.dfreqresp(ss, w=2 * math.pi * f * T_S)
    lf = loop_frf(f, plant, loop, kp, kd, "constant_velocity")
    np.testing.assert_allclose(np.abs(lf), np.abs(h), rtol=0.03)
    np.testing.assert_allclose(np.angle(lf / h), 0.0, atol=math.radians(2.0))


def test_slower_pose_lowers_the_admissible_gain() -> None:
    for env in ("water", "vessel"):
        d100 = design_attitude(PLANTS[env], Loop(pose_rate_hz=100.0))
        d15 = design_attitude(PLANTS[env], Loop(pose_rate_hz=15.0))
        assert d15.loop_gain < d100.loop_gain


def test_repetitive_design_contracts_and_keeps_the_reference_band() -> None:
    for env, plant in PLANTS.items():
        for rate in (100.0, 15.0):
            d = design_controller(plant, Loop(pose_rate_hz=rate))
            r = d.repetitive
            assert r.rho_max <= 0.95, env
            assert r.window % 2 == 1
            assert q_response(np.array([1.0]), r.window, T_S)[0] >= 0.9
            assert 0.0 < r.gain <= 100.0


def test_plant_rejects_bad_numbers() -> None:
    with pytest.raises(ValueError, match="K_rad_per_nm"):
        Plant(-1.0, 3.0, 0.4, 0.015)
    with pytest.raises(ValueError, match="delay_s"):
        Plant(1e5, 3.0, 0.4, float("nan"))
    with pytest.raises(ValueError, match="pose_rate_hz"):
        Loop(pose_rate_hz=200.0)


def test_learning_lag_and_the_lagged_learner_design() -> None:
    """The lag is the newest pose's oldest age in whole ticks (fluoroscopy 60 ms + 1/15 s → 130
    ms; stereo 15 Hz 4 ms → 80 ms; 100 Hz → 20 ms), and the learner designed for it contracts on
    ``e^{−jω lag}`` times the closed loop torque → TRUE angle (recomputed from the harmonic
    response here: ρ ≤ 0.95 at every frequency and plant-gain scale), with its lead counted from
    the error's time (shift d = lag + lead)."""
    fluoro = Plant(4.03e4, 12.27, 0.517, 0.0134 - 0.004 + 0.06, 0.06, 15.0)
    loop = Loop(15.0, 100.0, measurement_noise_rad=math.radians(0.053))
    assert learning_lag_s(fluoro, loop) == pytest.approx(0.13)
    stereo = Plant(4.03e4, 12.27, 0.517, 0.0134, 0.004)
    assert learning_lag_s(stereo, Loop(15.0, 100.0)) == pytest.approx(0.08)
    assert learning_lag_s(stereo, Loop(100.0, 100.0)) == pytest.approx(0.02)
    a = design_attitude(fluoro, loop, models=("constant_acceleration",))
    lag = learning_lag_s(fluoro, loop)
    rc = design_repetitive(fluoro, loop, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model, lag_s=lag)
    assert rc.lag_ms == pytest.approx(130.0)
    f = np.geomspace(0.05, 0.499 * loop.loop_rate_hz, 1500)
    w = 2 * np.pi * f
    true = mr.harmonic_response(lifted(fluoro, loop, "constant_acceleration"), f, a.kp_nm_per_rad, a.kd_nms_per_rad,
                                1.0, "torque", "true")
    d_s = 1e-3 * (rc.lead_ms + rc.lag_ms)
    q = np.abs(q_response(f, rc.window, loop.t_s))
    rho = max(float(np.max(q * np.abs(1 - s * rc.gain * a.kp_nm_per_rad * true * np.exp(1j * w * (d_s - lag)))))
              for s in GAIN_SCALES)
    print(f"lagged learner: g {rc.gain:.3f} lead {rc.lead_ms} ms N_q {rc.window}, rho {rho:.4f} "
          f"(design {rc.rho_max:.4f})")
    assert rho <= 0.95 + 1e-3
    assert rho == pytest.approx(rc.rho_max, abs=5e-3)
