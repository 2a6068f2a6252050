import numpy as np
import pytest
from scipy import signal
from scipy.spatial.transform import Rotation

from control.controllers.attitude import ReducedAttitudeController, damping_matrix
from control.frames import body_rotation, n_from_angles
from tests.control.controllers.plant import R_WH_DEFAULT, WATER, make_state, stiffened

KP = 3e-5


def _holders(rng, n=4):
    return [R_WH_DEFAULT] + [Rotation.random(random_state=rng.integers(1 << 31)).as_matrix() for _ in range(n)]


def test_small_error_closed_form(rng):
    """First order: τ_Bx = k_p δβ and τ_By = k_p cos β δα (derived by hand from R_y, R_x)."""
    c = ReducedAttitudeController(KP)
    for r_wh in _holders(rng):
        for _ in range(5):
            a, b = rng.uniform(-0.5, 0.5, 2)
            da, db = rng.uniform(-1e-4, 1e-4, 2)
            tau = c.step(make_state(0.0, a, b, a + da, b + db, r_wh), 0.01).tau_body_nm
            expected = KP * np.array([db, np.cos(b) * da])
            assert tau == pytest.approx(expected, abs=KP * 1e-7)


def test_axis_sign_convention_near_rest():
    """Positive α error → positive τ_By, positive β error → positive τ_Bx, k_p (φ_ref − φ)."""
    c = ReducedAttitudeController(KP)
    tau = c.step(make_state(0.0, 0.0, 0.0, 1e-4, 0.0), 0.01).tau_body_nm
    assert tau[1] == pytest.approx(KP * 1e-4, rel=1e-6) and abs(tau[0]) < 1e-12 * KP
    tau = c.step(make_state(0.0, 0.0, 0.0, 0.0, -2e-4), 0.01).tau_body_nm
    assert tau[0] == pytest.approx(-KP * 2e-4, rel=1e-6) and abs(tau[1]) < 1e-12 * KP


def test_large_angle_is_the_exact_rotation(rng):
    """At large errors ‖τ‖ = k_p sin θ and rotating n by θ about R_WB τ̂ lands on n_SP."""
    c = ReducedAttitudeController(KP)
    for r_wh in _holders(rng):
        for _ in range(5):
            a, b, ar, br = rng.uniform(-1.2, 1.2, 4)
            tau = c.step(make_state(0.0, a, b, ar, br, r_wh), 0.01).tau_body_nm
            n = n_from_angles(a, b, r_wh)
            n_sp = n_from_angles(ar, br, r_wh)
            theta = np.arccos(np.clip(n @ n_sp, -1, 1))
            assert np.linalg.norm(tau) == pytest.approx(KP * np.sin(theta), rel=1e-9)
            axis_w = body_rotation(a, b, r_wh) @ np.array([tau[0], tau[1], 0.0]) / np.linalg.norm(tau)
            assert Rotation.from_rotvec(theta * axis_w).apply(n) == pytest.approx(n_sp, abs=1e-9)


def test_damping_term(rng):
    kd = np.array([[2e-7, 5e-8], [5e-8, 1e-7]])
    c = ReducedAttitudeController(KP, kd)
    w = rng.normal(size=3)
    tau = c.step(make_state(0.0, 0.2, -0.1, 0.2, -0.1, omega_body=w), 0.01).tau_body_nm
    assert tau == pytest.approx(-kd @ w[:2], abs=1e-20)
    assert np.array_equal(damping_matrix(3.0), 3.0 * np.eye(2))
    assert np.array_equal(damping_matrix(np.diag([1.0, 2.0, 3.0])), np.diag([1.0, 2.0]))
    with pytest.raises(ValueError):
        damping_matrix(np.array([[1.0, 0.0], [0.0, -1.0]]))
    with pytest.raises(ValueError):
        damping_matrix(np.ones(4))
    for bad in (0.0, -1.0, np.inf):
        with pytest.raises(ValueError):
            ReducedAttitudeController(bad)


def _closed_loop_step(plant, kp, r, n):
    """Independent linear oracle: T(z) = k_p G(z) / (1 + k_p G(z)), G with its delay (scipy)."""
    num, den = plant.transfer_function()
    num_cl = kp * num
    den_cl = np.polyadd(den, num_cl)
    _, y = signal.dlsim((num_cl, den_cl, plant.dt_s), np.full(n, r))
    return y[:, 0]


def test_step_response_matches_linear_closed_loop():
    """Stiffened water plant (K/20), P control: the loop equals the linear closed-loop model."""
    plant_a, plant_b = stiffened(WATER, 20.0), stiffened(WATER, 20.0)
    kp = 1.5e-5                                  # loop gain k_p K/20 = 0.62
    c = ReducedAttitudeController(kp)
    r = 1e-3                                     # small step: sin(e) = e to 2e-7 relative
    n = 400
    y = np.zeros(n)
    for k in range(n):
        a, b = plant_a.y, plant_b.y
        y[k] = a
        tau = c.step(make_state(k * 0.01, a, b, r, 0.0), 0.01).tau_body_nm
        plant_b.step(tau[0])
        plant_a.step(tau[1])
    y_lin = _closed_loop_step(stiffened(WATER, 20.0), kp, r, n)
    assert np.max(np.abs(y - y_lin)) < 1e-5 * r
    loop_gain = kp * WATER["K"] / 20.0
    final = r * loop_gain / (1.0 + loop_gain)    # P control leaves the static error 1/(1+k_p K)
    assert y[-100:] == pytest.approx(final, rel=1e-3)
    assert np.max(y) <= np.max(y_lin) * (1 + 1e-6)
    assert abs(plant_b.y) < 1e-12                # no cross-coupling into β
