"""The multirate (lifted) loop model against an independent closed-loop simulation.

Oracle: an event-driven simulation of one axis with the project's real delay-aware Kalman
filter (``control.estimation.DelayAwareKalman``, fusing each frame at its capture time and
predicting to the tick) and the exact plant: between events (ticks, captures, the delayed torque
switching) the tip is propagated by the matrix exponential of its continuous model.  Frames come
at k/15 s as the twin's cameras deliver them; the tick torque is ``g·(−k_p α̂ − k_d α̂̇)``.
The loop-gain factor ``g`` that destabilises the simulated loop must be the one the lifted model's
gain margin names; and at 100 Hz the lifted margins are those of the classical discrete loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from control.controllers import multirate as mr
from control.controllers.design import (
    GAIN_SCALES,
    KINEMATIC_MODELS,
    Loop,
    Plant,
    _max_kp,
    design_attitude,
    lifted,
    robustness_loops,
)
from control.estimation import DelayAwareKalman
from tests.control.controllers.test_design import PLANTS, T_S, _eig_gain_margin_db, discrete_loop


def _simulate(plant: Plant, loop: Loop, kp: float, kd: float, model: str, g: float, duration_s: float,
              alpha0_rad: float = 0.01, ki: float = 0.0, ref_rad: float = 0.0, law=None) -> np.ndarray:
    """True α (rad) at every tick of the closed loop started ``alpha0_rad`` off its set point
    ``ref_rad``; with ``ki`` the tick torque integrates the error (z += T_s (r − α̂) after the tick
    used k_i z); ``law(α̂, α̂̇) -> torque`` replaces the tick torque (g, k_p, k_d, k_i unused)."""
    w0 = 2 * math.pi * plant.f0_hz
    a = np.array([[0.0, 1.0, 0.0], [-(w0**2), -2 * plant.damping * w0, plant.K_rad_per_nm * w0**2], [0.0, 0.0, 0.0]])
    cache: dict[float, np.ndarray] = {}

    def advance(x: np.ndarray, u: float, dt: float) -> np.ndarray:
        if dt <= 1e-12:
            return x
        key = round(dt, 12)
        if key not in cache:
            cache[key] = expm(a * dt)
        return (cache[key] @ np.array([x[0], x[1], u]))[:2]

    q = loop.process_noise(model)
    so = loop.second_order_plant or (plant.K_rad_per_nm, plant.f0_hz, plant.damping)
    kf = DelayAwareKalman(q, loop.measurement_noise_rad, 1.0, model, *so)
    t_act, t_lat, tp = plant.actuation_delay_s(loop.t_s), plant.pose_latency_s, loop.t_pose_s
    n_ticks = round(duration_s / loop.t_s)
    x = np.array([alpha0_rad, 0.0])
    t, applied, u_prev, next_cap, zi = 0.0, 0.0, 0.0, 0, 0.0
    out = np.empty(n_ticks)
    pending: list[tuple[float, float]] = []     # (capture time, measured α) not yet delivered
    scheduled: list[tuple[float, float]] = []   # (time the plant sees it, torque)
    for k in range(n_ticks):
        t_tick = k * loop.t_s
        events = [(te, "act", u) for te, u in scheduled if te <= t_tick + 1e-9]
        scheduled = [e for e in scheduled if e[0] > t_tick + 1e-9]
        while next_cap * tp <= t_tick + 1e-9:
            events.append((next_cap * tp, "cap", 0.0))
            next_cap += 1
        for te, kind, u in sorted(events):
            x = advance(x, applied, te - t)
            t = max(t, te)
            if kind == "cap":
                pending.append((te, float(x[0])))
            else:
                applied = u
        x = advance(x, applied, t_tick - t)
        t = t_tick
        out[k] = x[0]
        for tc, z in [p for p in pending if p[0] + t_lat <= t_tick + 1e-9]:
            kf.update(z, 0.0, tc)
            pending.remove((tc, z))
        u = 0.0
        if kf.initialized:
            kf.predict_to(t_tick, u=np.array([u_prev, 0.0]))
            alpha, _b, rate, _br = kf.estimate(t_tick)
            if law is not None:
                u = law(alpha, rate)
            else:
                u = g * (kp * (ref_rad - alpha) - kd * rate + ki * zi)
                zi += loop.t_s * (ref_rad - alpha)
        u_prev = u
        if t_act < 1e-12:
            applied = u
        else:
            scheduled.append((t_tick + t_act, u))
    return out


def _grows(y: np.ndarray, t_s: float) -> float:
    """Ratio of the peak |α| over the last second to the peak over the second after the first."""
    n = round(1.0 / t_s)
    return float(np.max(np.abs(y[-n:])) / np.max(np.abs(y[n:2 * n])))


@pytest.mark.parametrize("env", ["air", "water", "vessel"])
def test_lifted_gain_margin_is_where_the_simulated_15hz_loop_goes_unstable(env: str) -> None:
    """Kinematic filters (the gain margin is what limits them at 15 Hz)."""
    plant, loop = PLANTS[env], Loop(pose_rate_hz=15.0)
    d = design_attitude(plant, loop, models=KINEMATIC_MODELS)
    gm = d.gain_margin_db
    assert math.isfinite(gm)
    below = _simulate(plant, loop, d.kp_nm_per_rad, d.kd_nms_per_rad, d.estimator_model,
                      10 ** ((gm - 1.0) / 20), 8.0)
    above = _simulate(plant, loop, d.kp_nm_per_rad, d.kd_nms_per_rad, d.estimator_model,
                      10 ** ((gm + 1.0) / 20), 8.0)
    r_below, r_above = _grows(below, loop.t_s), _grows(above, loop.t_s)
    print(f"{env} 15 Hz: GM {gm:.2f} dB ({d.estimator_model}, k_p K = {d.loop_gain:.3g}); peak ratio "
          f"at GM - 1 dB {r_below:.3g}, at GM + 1 dB {r_above:.3g}")
    assert r_below < 0.7
    assert r_above > 1.4


def test_simulated_loop_agrees_with_the_lifted_model_at_the_designed_gain() -> None:
    """Vessel, 15 Hz: the decay per hyperperiod of the simulated loop is the lifted ρ(M)."""
    plant, loop = PLANTS["vessel"], Loop(pose_rate_hz=15.0)
    d = design_attitude(plant, loop, models=KINEMATIC_MODELS)
    ll = lifted(plant, loop, d.estimator_model)
    g = 10 ** ((d.gain_margin_db - 0.5) / 20)            # slow decay: the dominant mode shows
    rho = float(mr.spectral_radius(ll, np.array([g]), d.kp_nm_per_rad, d.kd_nms_per_rad)[0])
    y = _simulate(plant, loop, d.kp_nm_per_rad, d.kd_nms_per_rad, d.estimator_model, g, 16.0)
    n = ll.timing.ticks
    # peak |α| per hyperperiod, over the last 10 s
    peaks = np.abs(y[600:600 + n * (len(y[600:]) // n)]).reshape(-1, n).max(axis=1)
    slope = np.polyfit(np.arange(peaks.size), np.log(peaks), 1)[0]
    print(f"lifted rho {rho:.4f}, simulated decay per hyperperiod {math.exp(slope):.4f}")
    assert math.exp(slope) == pytest.approx(rho, abs=0.03)


@pytest.mark.parametrize("env,rate", [("water", 100.0), ("vessel", 15.0)])
def test_second_order_gain_holds_when_the_plant_gain_is_off_its_model(env: str, rate: float) -> None:
    """The model-based filter keeps the identified plant; the largest k_p the rule admits for it
    on the scaled plants (margins only) gives a simulated loop, true gain 0.5x and 1.5x the
    model's, that decays at that k_p and at 6 dB more loop gain."""
    plant = PLANTS[env]
    fixed = Loop(pose_rate_hz=rate, second_order_plant=(plant.K_rad_per_nm, plant.f0_hz, plant.damping))
    kp = _max_kp(robustness_loops(plant, fixed, "second_order"), 0.0, plant.K_rad_per_nm, 45.0, 6.0)
    assert kp is not None
    for sc in (GAIN_SCALES[0], GAIN_SCALES[-1]):
        p = Plant(plant.K_rad_per_nm * sc, plant.f0_hz, plant.damping, plant.delay_s, plant.pose_latency_s)
        for g in (1.0, 2.0):
            y = _simulate(p, fixed, kp, 0.0, "second_order", g, 4.0)
            print(f"{env} {rate:g} Hz: k_p K = {kp * plant.K_rad_per_nm:.3g}, plant gain x{sc}, loop gain x{g}: "
                  f"peak ratio {_grows(y, fixed.t_s):.3g}")
            assert _grows(y, fixed.t_s) < 0.5


@pytest.mark.parametrize("env", ["air", "water", "vessel"])
def test_lifted_margins_at_100hz_are_those_of_the_discrete_loop(env: str) -> None:
    plant, loop = PLANTS[env], Loop(pose_rate_hz=100.0)
    kp = 0.5 / plant.K_rad_per_nm if env != "air" else 0.02 / plant.K_rad_per_nm
    ll = lifted(plant, loop, "constant_velocity")
    gm = mr.gain_margin_db(ll, kp, 0.0)
    gm_eig = _eig_gain_margin_db(discrete_loop(plant, kp, 0.0, "constant_velocity", loop))
    assert gm == pytest.approx(gm_eig, abs=0.02)
    assert ll.timing.ticks == 1 and ll.timing.delta_s == pytest.approx(T_S)


def test_timing_of_the_hyperperiod() -> None:
    t = mr.multirate_timing(0.01, 1 / 15)
    assert (t.m, t.p, t.ticks, t.frames) == (3, 20, 20, 3)
    t = mr.multirate_timing(0.01, 0.04)
    assert (t.m, t.p, t.ticks, t.frames) == (1, 4, 4, 1)
