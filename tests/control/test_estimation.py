import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from control.estimation import DelayAwareKalman, omega_body_from_rates
from control.frames import body_rotation, skew
from tests.control.controllers.plant import AIR, R_WH_DEFAULT, AxisPlant

F_HZ, AMP = 0.75, np.radians(5.0)
W = 2 * np.pi * F_HZ


def _truth(t):
    return AMP * np.sin(W * t), 0.5 * AMP * np.cos(W * t)


# --- body angular velocity -----------------------------------------------------------------
def test_omega_body_matches_finite_differences(rng):
    h = 1e-6
    for r_wh in [R_WH_DEFAULT, Rotation.random(random_state=3).as_matrix()]:
        for _ in range(5):
            a, b = rng.uniform(-1.2, 1.2, 2)
            ad, bd = rng.normal(size=2)
            r = body_rotation(a, b, r_wh)
            dr = (body_rotation(a + ad * h, b + bd * h, r_wh) - body_rotation(a - ad * h, b - bd * h, r_wh)) / (2 * h)
            w = omega_body_from_rates(a, b, ad, bd, r_wh)
            assert skew(w) == pytest.approx(r.T @ dr, abs=1e-8)


# --- exact oracles -------------------------------------------------------------------------
def test_process_noise_matches_closed_form():
    """Constant velocity: Q = q [[dt³/3, dt²/2], [dt²/2, dt]] (the Van Loan result, by hand)."""
    q, r, dt = 7.0, 1e-3, 0.037
    kf = DelayAwareKalman(q, r, model="constant_velocity")
    kf.update(0.1, 0.2, 0.0)
    p0 = kf.covariance(0.0)[0]
    f = np.array([[1.0, dt], [0.0, 1.0]])
    expected = f @ p0 @ f.T + q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    assert kf.covariance(dt)[0] == pytest.approx(expected, rel=1e-10)
    assert kf.estimate(dt) == pytest.approx((0.1, 0.2, 0.0, 0.0))


def _inputs(k):
    return np.array([1e-7 * np.sin(0.3 * k), -2e-7 * np.cos(0.2 * k)])


@pytest.mark.parametrize("model", ["constant_velocity", "constant_acceleration", "second_order"])
def test_repropagation_equals_in_order_filter(model):
    """Delayed measurements fused late == the same measurements fused in capture order."""
    kw = {"model": model, "plant_static_gain_rad_per_nm": 9.8e5, "plant_natural_frequency_hz": 4.8,
          "plant_damping_ratio": 0.035}
    late = DelayAwareKalman(5.0, 2e-3, 1.0, **kw)
    ref = DelayAwareKalman(5.0, 2e-3, 1.0, **kw)
    meas = {0.0: (0.01, -0.02), 0.123: (0.015, -0.018), 0.187: (0.02, -0.01), 0.25: (0.018, -0.005)}
    # in-order oracle: every capture time is a node, measurement fused when time reaches it
    ticks = sorted(set([round(k * 0.01, 10) for k in range(31)]) | set(meas))
    u_of = {}
    for t in ticks:
        k = int(np.ceil(t / 0.01 - 1e-9))              # input of the 10 ms interval ending at tick k
        u_of[t] = _inputs(k)
    for t in ticks:
        ref.predict_to(t, u_of[t])
        if t in meas:
            ref.update(*meas[t], t)
    # delayed: measurements arrive 48 ms late and out of order (0.187 before 0.123)
    late.update(*meas[0.0], 0.0)
    arrivals = {0.24: [0.187], 0.25: [0.123], 0.30: [0.25]}
    for k in range(1, 31):
        t = round(k * 0.01, 10)
        late.predict_to(t, _inputs(k))
        for tc in arrivals.get(t, []):
            assert late.update(*meas[tc], tc)
    assert late.estimate(0.30) == pytest.approx(ref.estimate(0.30), rel=1e-9, abs=1e-13)
    assert late.covariance(0.30) == pytest.approx(ref.covariance(0.30), rel=1e-9, abs=1e-16)
    assert late.estimate(0.337) == pytest.approx(ref.estimate(0.337), rel=1e-9, abs=1e-13)


# --- delay and frame rate ------------------------------------------------------------------
def _sinusoid_run(kf_aware, kf_blind, rate_hz, delay_s, noise_rad, t_end=6.0, seed=1):
    """Truth sampled at capture times, available delay_s later; errors at the 100 Hz ticks (t > 1 s)."""
    rng = np.random.default_rng(seed)
    pending, err_aware, err_blind, err_hold = [], [], [], []
    next_capture, latest = 0.0, None
    for k in range(round(t_end / 0.01)):
        t = k * 0.01
        while next_capture <= t + 1e-9:
            z = np.array(_truth(next_capture)) + noise_rad * rng.standard_normal(2)
            pending.append((next_capture + delay_s, next_capture, z))
            next_capture += 1.0 / rate_hz
        kf_aware.predict_to(t)
        kf_blind.predict_to(t)
        for item in [p for p in pending if p[0] <= t + 1e-9]:
            pending.remove(item)
            kf_aware.update(*item[2], item[1])       # at its capture time
            kf_blind.update(*item[2], t)             # as if it had been captured now
            latest = item[2]
        if t > 1.0:
            truth = np.array(_truth(t))
            err_aware.append(np.array(kf_aware.estimate(t)[:2]) - truth)
            err_blind.append(np.array(kf_blind.estimate(t)[:2]) - truth)
            err_hold.append(latest - truth)
    rms = [float(np.degrees(np.sqrt(np.mean(np.square(e))))) for e in (err_aware, err_blind, err_hold)]
    return rms


def test_delay_aware_beats_delay_blind_at_100hz():
    noise = np.radians(0.05)
    aware, blind, hold = _sinusoid_run(DelayAwareKalman(3.0, noise), DelayAwareKalman(3.0, noise), 100.0, 0.048, noise)
    print(f"100 Hz, 48 ms: RMS aware {aware:.3f} deg, blind {blind:.3f} deg, held raw {hold:.3f} deg")
    assert aware < blind / 4.0
    assert aware < 0.2


def test_predicts_between_15hz_frames():
    noise = np.radians(0.05)
    aware, blind, hold = _sinusoid_run(DelayAwareKalman(3.0, noise), DelayAwareKalman(3.0, noise), 15.0, 0.048, noise)
    print(f"15 Hz, 48 ms: RMS aware {aware:.3f} deg, blind {blind:.3f} deg, held raw {hold:.3f} deg")
    assert aware < hold / 3.0
    assert aware < blind / 2.0


def test_second_order_model_with_torque_input_in_air():
    """Resonant air plant driven by a known torque; the model filter predicts through the delay."""
    nd, noise = round(AIR["Td_s"] / 0.01), np.radians(0.1)
    kw = {"model": "second_order", "plant_static_gain_rad_per_nm": AIR["K"],
          "plant_natural_frequency_hz": AIR["f0_hz"], "plant_damping_ratio": AIR["D"]}
    errs = {}
    for aware in (True, False):
        rng = np.random.default_rng(3)
        plant = AxisPlant(AIR["K"], AIR["f0_hz"], AIR["D"], 0.0)
        kf = DelayAwareKalman(0.1, noise, **kw)
        captured, u_prev, e = [], np.zeros(2), []
        for k in range(500):
            t = k * 0.01
            kf.predict_to(t, u_prev)
            captured.append((t, plant.y + noise * rng.standard_normal()))
            if len(captured) > nd:
                tc, z = captured[-1 - nd]
                kf.update(z, 0.0, tc if aware else t)
            if t > 1.0:
                e.append(kf.estimate(t)[0] - plant.y)
            u = 1e-7 * np.sin(2 * np.pi * 1.5 * t) + 0.5e-7 * np.sin(2 * np.pi * 4.1 * t)
            plant.step(u)
            u_prev = np.array([u, 0.0])
        errs[aware] = float(np.degrees(np.sqrt(np.mean(np.square(e)))))
    print(f"air, second-order model, 48 ms: RMS aware {errs[True]:.3f} deg, blind {errs[False]:.3f} deg")
    assert errs[True] < errs[False] / 20.0


# --- bookkeeping and bad input -------------------------------------------------------------
def test_history_limits_and_errors():
    kf = DelayAwareKalman(history_s=0.2)
    with pytest.raises(ValueError):
        kf.estimate(0.0)                               # nothing fused yet
    kf.predict_to(0.0)
    kf.update(0.01, 0.02, 0.0)
    for k in range(1, 51):
        kf.predict_to(k * 0.01)
    assert kf.update(0.0, 0.0, 0.1) is False           # older than the 0.2 s history: dropped
    assert kf.n_dropped == 1
    assert kf.update(0.01, 0.02, 0.35) is True
    with pytest.raises(ValueError):
        kf.predict_to(0.3)                             # time went backwards
    with pytest.raises(ValueError):
        kf.update(np.nan, 0.0, 0.4)
    with pytest.raises(ValueError):
        kf.predict_to(0.6, np.array([np.inf, 0.0]))
    with pytest.raises(ValueError):
        DelayAwareKalman(model="kinematic")
    with pytest.raises(ValueError):
        DelayAwareKalman(-1.0)
    kf.reset()
    assert not kf.initialized


def test_first_measurement_after_time_advanced():
    """A delayed first measurement initialises at its capture time and is predicted to now."""
    kf = DelayAwareKalman(model="constant_velocity")
    kf.predict_to(1.0)
    kf.update(0.05, -0.05, 0.95)
    assert kf.t_now_s == 1.0
    a, b, ad, bd = kf.estimate(1.0)
    assert (a, b, ad, bd) == pytest.approx((0.05, -0.05, 0.0, 0.0))


@pytest.mark.parametrize("n", [2, 3])
def test_closed_form_discretisation_equals_van_loan(n: int) -> None:
    from control.estimation import _discretise, discretise_kinematic

    a = np.diag(np.ones(n - 1), 1)
    for dt in (0.001, 0.0103, 0.0667):
        f1, _g1, q1 = _discretise(a, np.zeros(n), 3.0, dt)
        f2, g2, q2 = discretise_kinematic(n, 3.0, dt)
        np.testing.assert_allclose(f2, f1, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(q2, q1, rtol=1e-9, atol=1e-18)
        np.testing.assert_array_equal(g2, 0.0)


def _batch_smoothed(model: str, q: float, r: float, times: np.ndarray, z_at: dict[int, float],
                    m0: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """Oracle: the posterior mean of every state at ``times`` given every measurement, as the
    solution of the whole linear-Gaussian problem's normal equations (Van Loan discretisation)."""
    from control.estimation import _discretise

    n = 3 if model == "constant_acceleration" else 2
    a = np.diag(np.ones(n - 1), 1)
    k = len(times)
    rows, rhs, wts = [], [], []

    def add(coeffs: dict[int, np.ndarray], target: np.ndarray, cov: np.ndarray) -> None:
        info = np.linalg.inv(cov)
        blk = np.zeros((cov.shape[0], n * k))
        for i, c in coeffs.items():
            blk[:, n * i:n * i + n] = c
        rows.append(blk)
        rhs.append(target)
        wts.append(info)

    add({0: np.eye(n)}, m0, p0)
    for i in range(k - 1):
        f, _, qd = _discretise(a, np.zeros(n), q, times[i + 1] - times[i])
        add({i + 1: np.eye(n), i: -f}, np.zeros(n), qd)
    for i, z in z_at.items():
        add({i: np.eye(n)[:1]}, np.array([z]), np.array([[r]]))
    # whitened rows solved by least squares (QR), not the normal equations: a few-ms interval's
    # jerk noise is ~1e-14, which would square the condition number past double precision
    white = [np.linalg.cholesky(w).T for w in wts]
    lhs = np.vstack([c @ b for c, b in zip(white, rows, strict=True)])
    vec = np.concatenate([c @ y for c, y in zip(white, rhs, strict=True)])
    return np.linalg.lstsq(lhs, vec, rcond=None)[0].reshape(k, n)


@pytest.mark.parametrize("model", ["constant_velocity", "constant_acceleration"])
def test_smoothed_equals_batch_posterior(model: str) -> None:
    """The fixed-lag smoother (15 Hz frames fused 60 ms after capture, 100 Hz ticks, the history
    pruned to 0.5 s) against the posterior mean of the whole problem, at ticks, capture times and
    between them."""
    q, r_std = (3.0 if model == "constant_acceleration" else 20.0), 0.002
    kf = DelayAwareKalman(q, r_std, 0.5, model)
    rng = np.random.default_rng(4)
    captures = np.arange(0.0, 1.2, 1.0 / 15.0) + 0.003
    truth = lambda t: 0.05 * np.sin(2 * np.pi * 0.75 * t)  # noqa: E731
    zs = {float(c): (truth(c) + r_std * rng.standard_normal(), -truth(c)) for c in captures}
    pending = sorted(zs)
    t_end = 1.3
    for t in np.arange(0.0, t_end + 1e-9, 0.01):
        while pending and pending[0] + 0.06 <= t + 1e-12:
            c = pending.pop(0)
            kf.update(zs[c][0], zs[c][1], c)
        kf.predict_to(float(t), np.zeros(2))
    t_now = kf.t_now_s
    queries = [t_now - 0.14, t_now - 0.1234, float(captures[-1]), float(captures[-2]) + 0.021, t_now - 0.4]
    node_t = sorted({round(float(t), 12) for t in np.arange(0.0, t_end + 1e-9, 0.01) if t >= captures[0]}
                    | {round(c, 12) for c in zs} | {round(x, 12) for x in queries})
    times = np.array(node_t)
    idx = {round(c, 12): i for i, c in enumerate(node_t)}
    n = 3 if model == "constant_acceleration" else 2
    var0 = [1.0e4 * r_std**2, 1.0] + [100.0] * (n - 2)
    for axis in (0, 1):
        z_at = {idx[round(c, 12)]: zs[c][axis] for c in zs}
        z0 = zs[float(captures[0])][axis]
        m0 = np.zeros(n)
        m0[0] = z0
        oracle = _batch_smoothed(model, q, r_std**2, times, z_at, m0, np.diag(var0))
        for tq in queries:
            got = kf.smoothed(tq)
            ang, rate = got[axis], got[2 + axis]
            want = oracle[idx[round(tq, 12)]]
            assert ang == pytest.approx(want[0], abs=1e-9), (tq, ang, want[0])
            assert rate == pytest.approx(want[1], abs=1e-7), (tq, rate, want[1])
    # at the newest node there is nothing newer: the smoothed estimate is the filtered one
    assert kf.smoothed(t_now) == kf.estimate(t_now)
    with pytest.raises(ValueError):
        kf.smoothed(t_now - 1.0)
