"""Safety supervisor: clamps, slew, thermal model, latches (docs/architecture.md §6), against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import SafetyConfig
from control.safety import (
    Supervisor,
    clamp_currents,
    drive_slew_step_a,
    slew_limit,
    thermal_derating,
    thermal_step,
)


def _sup(**kw) -> Supervisor:
    return Supervisor(SafetyConfig(**kw), n_coils=3, current_limit_a=45.0, slew_a_per_s=3000.0, period_s=0.01)


def test_clamp_and_nan() -> None:
    out = clamp_currents(np.array([50.0, -60.0, np.nan]), 45.0)
    np.testing.assert_array_equal(out, [45.0, -45.0, 0.0])


def test_slew_limit() -> None:
    np.testing.assert_allclose(slew_limit(np.array([40.0, -40.0, 1.0]), np.zeros(3), 30.0), [30.0, -30.0, 1.0])


def test_thermal_step_matches_closed_form() -> None:
    """Constant current: θ(t) = θ∞ (1 − e^(−t/τ)) with θ∞ = (i/i_cont)², stepped exactly."""
    theta = np.zeros(1)
    for _ in range(1000):
        theta = thermal_step(theta, np.array([30.0]), 35.0, 120.0, 0.01)
    expect = (30 / 35) ** 2 * (1 - np.exp(-10.0 / 120.0))
    assert theta[0] == pytest.approx(expect, rel=1e-12)


def test_derating_monotone_and_zero_at_limit() -> None:
    th = np.linspace(0, 1.2, 50)
    d = thermal_derating(th, 0.85)
    assert np.all(np.diff(d) <= 0) and d[0] == 1.0 and d[-1] == 0.0
    assert thermal_derating(np.array([0.85]), 0.85)[0] == pytest.approx(1.0)


def test_drive_slew_step_closed_form() -> None:
    """L di/dt = v − R i, |v| ≤ 400 V, 80 % of the voltage above R i, L = 0.15 H, R = 7.5 Ω, over 10 ms."""
    prev = np.array([0.0, 40.0, 40.0, -40.0])
    want = np.array([10.0, 45.0, 0.0, -45.0])
    step = drive_slew_step_a(prev, want, 7.5, 0.15, 400.0, 0.8, 0.01)
    np.testing.assert_allclose(step, 0.8 * np.array([400, 400 - 300, 400 + 300, 400 - 300]) / 0.15 * 0.01)


def test_filter_clamps_then_estop_zero_in_same_period() -> None:
    s = _sup(continuous_current_a=1e3)
    out = s.filter_currents(np.array([100.0, -100.0, 10.0]), 0.0)
    np.testing.assert_allclose(out, [21.333333, -21.333333, 10.0], rtol=1e-6)  # drive: 0.8·400 V/0.15 H at 0 A
    for _ in range(40):
        out = s.filter_currents(np.array([100.0, -100.0, 10.0]), 0.0)
    np.testing.assert_allclose(out, [45.0, -45.0, 10.0])  # the hard clamp, reached within the drive's limits
    s.estop("test", 1.0)
    np.testing.assert_array_equal(s.filter_currents(np.array([40.0, 40.0, 40.0]), 1.0), 0.0)
    assert s.latched and s.fault_list()[0]["code"] == "estop"
    assert s.reset() == ["estop"] and not s.latched


def test_fault_ramps_to_zero_and_latches() -> None:
    s = _sup(fault_ramp_a_per_s=900.0)
    for _ in range(10):
        s.filter_currents(np.array([45.0, 0.0, -45.0]), 0.0)
    s.check_pose(0.2, driving=True, t_s=1.0)
    assert [f["code"] for f in s.fault_list()] == ["pose_loss"]
    seen = [s.filter_currents(np.array([45.0, 0.0, -45.0]), 1.0) for _ in range(6)]
    np.testing.assert_allclose(seen[0], [36.0, 0.0, -36.0])  # 9 A per 10 ms
    np.testing.assert_array_equal(seen[-1], 0.0)
    s.check_pose(0.0, driving=True, t_s=2.0)
    assert s.latched  # stays latched when the pose returns
    s.reset()
    assert not s.latched


def test_pose_loss_only_while_driving() -> None:
    s = _sup()
    s.check_pose(10.0, driving=False, t_s=0.0)
    assert not s.latched
    s.check_pose(0.099, driving=True, t_s=0.0)
    assert not s.latched


def test_thermal_fault_when_a_coil_does_not_follow() -> None:
    """A stuck coil at 45 A heats past θ = 1 whatever is commanded → latched fault, just past 1."""
    s = _sup(thermal_time_constant_s=1.0, continuous_current_a=20.0)
    for _ in range(300):
        s.filter_currents(np.zeros(3), 0.0)
        s.note_measured(np.array([45.0, 0.0, 0.0]), 0.0)
        if s.latched:
            break
    assert [f["code"] for f in s.fault_list()] == ["thermal"]
    assert 1.0 <= s.theta[0] < 1.05


def test_derating_keeps_a_following_coil_below_the_fault() -> None:
    """Commanding 45 A continuously on a coil rated 20 A: derating settles θ below 1, no fault."""
    s = _sup(thermal_time_constant_s=1.0, continuous_current_a=20.0)
    for _ in range(2000):
        out = s.filter_currents(np.array([45.0, 0.0, 0.0]), 0.0)
        s.note_measured(out, 0.0)
    # closed-form equilibrium of θ = (45 √((1−θ)/0.15) / 20)²  →  θ = 33.75 (1 − θ)
    assert s.theta[0] == pytest.approx(33.75 / 34.75, rel=1e-3)
    assert s.limit_a()[0] < 45.0 and not s.latched


def test_overruns_and_stall() -> None:
    s = _sup(overrun_window=20, overrun_fault_count=5)
    for k in range(4):
        s.note_period(True, 0.02, k)
    assert not s.latched
    s.note_period(True, 0.02, 5)
    assert s.fault_list()[0]["code"] == "overruns"
    s2 = _sup()
    s2.note_period(False, 0.2, 0.0)
    assert s2.fault_list()[0]["code"] == "loop_stall"


def test_amplifier_error_and_deadman() -> None:
    s = _sup()
    s.check_amplifiers(True, "", ("", "overcurrent", ""), 0.0)
    assert "coil 1: overcurrent" in s.fault_list()[0]["message"]
    assert not s.deadman_ok(False, 0.0) and s.hold_reason == "enable released"
    assert not s.deadman_ok(True, 0.26)
    assert s.deadman_ok(True, 0.1)


def test_current_tracking_fault_after_sustained_deviation() -> None:
    s = _sup(current_tracking_a=6.0, current_tracking_ms=150.0)
    s.filter_currents(np.array([20.0, 0.0, 0.0]), 0.0)
    s.check_current_tracking(np.array([12.0, 0.0, 0.0]), 0.0)  # 8 A off: starts the timer
    s.check_current_tracking(np.array([16.0, 0.0, 0.0]), 0.05)  # back within 6 A: timer cleared
    s.check_current_tracking(np.array([0.0, 0.0, 0.0]), 0.10)
    s.check_current_tracking(np.array([0.0, 0.0, 0.0]), 0.24)
    assert not s.latched
    s.check_current_tracking(np.array([0.0, 0.0, 0.0]), 0.25)
    assert s.fault_list()[0]["code"] == "current_tracking"
