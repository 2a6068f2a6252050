"""Each fault knob produces the fault it names; batch runs with the same seed are identical."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config, load_config
from control.twin.clock import SimClock
from control.twin.system import TwinSystem


def _hold(s: TwinSystem, i: np.ndarray, t0: float, t1: float) -> float:
    t = t0
    while t < t1 - 1e-9:
        t = round(t + 0.01, 6)
        s.coils.write(i, t)
    return t


def test_amplifier_fault_coil(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    t = _hold(s, np.array([10.0, 10.0, 10.0]), 0.0, 0.3)
    s.faults.set(amplifier_fault_coil=1)
    w = s.coils.write(np.array([10.0, 10.0, 10.0]), t + 0.01)
    assert not w.status.ok
    t = _hold(s, np.array([10.0, 10.0, 10.0]), t + 0.01, t + 0.2)
    r = s.coils.read(t)
    assert r.coil_faults == ("", "amplifier fault", "")
    assert not r.status.ok and "coil 1" in r.status.message
    i = s.true_currents_a()
    assert abs(i[1]) < 0.01 and np.allclose(i[[0, 2]], 10.0, atol=1e-3)
    s.faults.clear()
    t = _hold(s, np.array([10.0, 10.0, 10.0]), t, t + 0.2)
    assert s.coils.read(t).status.ok and np.allclose(s.true_currents_a(), 10.0, atol=1e-3)


def test_stuck_coil(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    t = _hold(s, np.array([10.0, -5.0, 3.0]), 0.0, 0.3)
    s.faults.set(stuck_coil=0)
    t = _hold(s, np.array([0.0, 0.0, 0.0]), t, t + 0.3)
    r = s.coils.read(t)
    assert r.status.ok                      # silent: only commanded vs measured reveals it
    assert abs(r.measured_a[0] - 10.0) < 0.1 and np.allclose(s.true_currents_a()[1:], 0.0, atol=1e-3)


def test_command_loss_trips_the_watchdog(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    t = _hold(s, np.array([10.0, 0.0, 0.0]), 0.0, 0.3)
    s.faults.set(command_loss=True)
    t1 = _hold(s, np.array([20.0, 0.0, 0.0]), t, t + 0.04)
    assert s.true_currents_a()[0] == pytest.approx(10.0, abs=1e-3)   # new commands never arrive
    assert s.coils.read(t1).status.ok
    t2 = _hold(s, np.array([20.0, 0.0, 0.0]), t1, t + 0.5)
    r = s.coils.read(t2)
    assert r.coil_faults[0] == "watchdog" and abs(s.true_currents_a()[0]) < 0.01


def test_loop_stall_advances_the_sim_clock_and_delays_the_command(config: Config) -> None:
    clock = SimClock()
    s = TwinSystem(config, seed=0, clock=clock, cameras=False)
    clock.sleep_until(0.2)
    s.coils.write(np.zeros(3), clock.now())
    s.faults.set(loop_stall_s=0.03)
    s.coils.write(np.array([5.0, 0.0, 0.0]), clock.now())
    assert clock.now() == pytest.approx(0.23)
    assert s.faults.loop_stall_s == 0.0      # one shot
    s.sync(0.23)
    assert abs(s.true_currents_a()[0]) < 1e-6           # the command arrives only after the stall
    s.sync(0.26)
    assert s.true_currents_a()[0] > 4.0


def test_camera_dropout_freeze_and_outliers_on_the_pose_path(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    f = s.pose_frame(0.1)
    assert f is not None
    s.faults.set(camera_dropout=True)
    assert s.pose_frame(0.2) is None
    s.faults.set(camera_dropout=False, camera_freeze=True)
    assert s.pose_frame(0.3).t_capture_s == s.pose_frame(0.2).t_capture_s
    s.faults.set(camera_freeze=False, pose_outlier_prob=1.0, pose_outlier_offset_m=0.01)
    g = s.pose_frame(0.4)
    p_true, _ = s.true_tip_pose_holder(g.t_capture_s)
    assert np.linalg.norm(g.p_h_m - p_true) == pytest.approx(0.01)


def test_faults_from_config() -> None:
    cfg = load_config(extra={"twin": {"faults": {"stuck_coil": 2, "command_loss": True}}})
    s = TwinSystem(cfg, seed=0, cameras=False)
    assert s.faults.stuck_coil == 2 and s.faults.command_loss
    s.faults.set(stuck_coil=7)
    with pytest.raises(ValueError, match="stuck_coil"):
        s.sync(0.1)
    with pytest.raises(ValueError, match="unknown fault knob"):
        s.faults.set(no_such_knob=True)


def _run(config: Config, seed: int) -> np.ndarray:
    s = TwinSystem(config, seed=seed, cameras=False)
    rng = np.random.default_rng(5)
    out = []
    for j in range(1, 80):
        t = j * 0.01
        s.coils.write(rng.uniform(-20, 20, 3), t)
        s.advancer.write(5.0, t)
        out.append(np.concatenate([s.coils.read(t).measured_a, s.mocap.read(t).markers_w_m.ravel(),
                                   *s.true_tip_pose_w(), [s.insertion_mm]]))
    return np.array(out)


def test_same_seed_identical_runs(config: Config) -> None:
    a, b = _run(config, 11), _run(config, 11)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _run(config, 12))
