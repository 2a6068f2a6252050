import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from control.controllers.field_alignment import FieldAlignmentController, field_setpoint, matched_kp
from control.frames import angles_from_n, body_rotation
from tests.control.controllers.plant import R_WH_DEFAULT, WATER, AxisPlant, make_state

M_ABS = 5.5e-4
DT = 0.01


def test_matched_kp():
    assert matched_kp(3e-3, M_ABS) == pytest.approx(1.65e-6, rel=1e-12)
    for bad in ((0.0, M_ABS), (3e-3, -1.0), (np.nan, M_ABS)):
        with pytest.raises(ValueError):
            matched_kp(*bad)


def test_setpoint_magnitude_and_direction(rng):
    holders = [R_WH_DEFAULT, Rotation.random(random_state=7).as_matrix()]
    for r_wh in holders:
        c = FieldAlignmentController(3e-3, M_ABS)                 # plain field alignment
        for _ in range(5):
            ar, br = rng.uniform(-1.0, 1.0, 2)
            out = c.step(make_state(0.0, 0.1, -0.2, ar, br, r_wh), DT)
            assert out.tau_body_nm is None
            assert np.linalg.norm(out.b_sp_w_t) == pytest.approx(3e-3, rel=1e-12)
            assert angles_from_n(out.b_sp_w_t, r_wh) == pytest.approx((ar, br), abs=1e-12)
    b = field_setpoint(2e-3, 0.0, 0.0, R_WH_DEFAULT)
    assert b == pytest.approx(2e-3 * R_WH_DEFAULT[:, 2])       # rest direction e_Hz


def test_field_torque_is_matched_stiffness_for_small_errors():
    """The physical torque m × b_SP on the tip equals k_p (φ_SP − φ) to first order."""
    c = FieldAlignmentController(3e-3, M_ABS)
    a, b, da, db = 0.1, 0.05, 2e-4, -1e-4
    out = c.step(make_state(0.0, a, b, a + da, b + db), DT)
    r_wb = body_rotation(a, b, R_WH_DEFAULT)
    tau_b = r_wb.T @ np.cross(M_ABS * r_wb[:, 2], out.b_sp_w_t)
    kp = matched_kp(3e-3, M_ABS)
    assert tau_b == pytest.approx([kp * db, kp * np.cos(b) * da, 0.0], abs=kp * 1e-7)


def _run(gain: float, cycles: int, f_hz: float = 0.75, amp: float = np.radians(5.0)):
    """Water plant driven by the true dipole torque m × b_SP (body x → β, body y → α)."""
    pa = AxisPlant(WATER["K"], WATER["f0_hz"], WATER["D"], WATER["Td_s"], DT)
    pb = AxisPlant(WATER["K"], WATER["f0_hz"], WATER["D"], WATER["Td_s"], DT)
    c = FieldAlignmentController(3e-3, M_ABS, 1.0 / f_hz, DT, gain, 0.065, 17)
    n = round(cycles / f_hz / DT)
    err = np.zeros((n, 2))
    for k in range(n):
        t = k * DT
        ar, br = amp * np.sin(2 * np.pi * f_hz * t), -0.5 * amp * np.sin(2 * np.pi * f_hz * t)
        a, b = pa.y, pb.y
        out = c.step(make_state(t, a, b, ar, br), DT)
        r_wb = body_rotation(a, b, R_WH_DEFAULT)
        tau_b = r_wb.T @ np.cross(M_ABS * r_wb[:, 2], out.b_sp_w_t)
        pb.step(tau_b[0])
        pa.step(tau_b[1])
        err[k] = ar - a, br - b
    edges = [round(j / f_hz / DT) for j in range(cycles + 1)]
    return np.array([np.sqrt(np.mean(err[edges[j]:edges[j + 1]] ** 2, axis=0)) for j in range(cycles)]), c


def test_learned_direction_correction_improves_tracking():
    rms_fa, _ = _run(0.0, 11)
    rms, c = _run(0.5, 11)
    reduction = rms_fa[10] / rms[10]
    print(f"field alignment RMS {np.degrees(rms_fa[10])} deg, with learning {np.degrees(rms[10])} deg, "
          f"reduction {reduction}")
    assert np.all(reduction >= 5.0)
    assert c.cycle_index == 10 and c.u_rc_rad.shape == (2, 133)
    c.reset()
    assert not np.any(c.u_rc_rad)
