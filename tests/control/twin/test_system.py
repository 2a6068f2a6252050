"""TwinSystem plumbing: device factory, sync, pose history, placement, delay budget, clocks,
configuration errors, and the camera device built through the registry."""

from __future__ import annotations

import time

import numpy as np
import pytest

from control.config import Config, ConfigError, load_config
from control.devices import make_device
from control.twin.amplifier import loop_equivalent_delay_s
from control.twin.clock import MonotonicClock, SimClock
from control.twin.delays import trigger_phase_s
from control.twin.system import TwinSystem, delay_budget


def test_make_device_returns_the_systems_devices(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    assert make_device("coils", "twin", twin=s) is s.coils
    assert make_device("mocap", "twin", twin=s) is s.mocap
    assert make_device("advancer", "twin", twin=s) is s.advancer
    assert make_device("cameras", "twin", twin=s) is s.device("cameras")
    with pytest.raises(ValueError, match="twin="):
        make_device("coils", "twin")


def test_sync_never_goes_backwards_and_history_interpolates(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    s.coils.write(np.array([20.0, 0.0, 0.0]), 0.0)
    s.sync(0.3)
    s.sync(0.1)
    assert s.t_s == pytest.approx(0.3)
    p1, _ = s.true_tip_pose_holder(0.120)
    p2, _ = s.true_tip_pose_holder(0.121)
    pm, nm = s.true_tip_pose_holder(0.1205)
    assert np.allclose(pm, 0.5 * (p1 + p2)) and abs(np.linalg.norm(nm) - 1.0) < 1e-12
    p_now, n_now = s.true_tip_pose_holder(0.3)
    p_w, n_w = s.true_tip_pose_w()
    h = s.world_from_holder
    assert np.allclose(h.apply(p_now), p_w) and np.allclose(h.apply_vector(n_now), n_w)
    assert np.linalg.norm(p_now - s.pivot_h()) == pytest.approx(config.twin.tip.lever_m)
    with pytest.raises(ValueError, match="sync first"):
        s.true_tip_pose_holder(0.5)
    s.sync(3.0)
    with pytest.raises(ValueError, match="older than the history"):
        s.true_tip_pose_holder(0.1)


def test_place_tip(config: Config) -> None:
    s = TwinSystem(config, seed=0, preset="water", cameras=False)  # the free wire rests at α = β = 0
    s.place_tip_at_distance(0.549)
    p_w, _ = s.true_tip_pose_w()
    assert np.allclose(p_w, [0.0, 0.0, 0.549])
    s.place_tip(np.array([0.01, -0.02, 0.3]))
    assert np.allclose(s.true_tip_pose_w()[0], [0.01, -0.02, 0.3])
    with pytest.raises(ValueError):
        s.place_tip(np.array([0.0, np.inf, 0.3]))


@pytest.mark.parametrize("preset", ["air", "water", "vessel"])
def test_delay_budget_realises_the_preset_delay(config: Config, preset: str) -> None:
    s = TwinSystem(config, seed=0, preset=preset, cameras=False)
    d = s.delays
    assert d.realised_s == pytest.approx(s.preset.delay_s, abs=0.5 * config.twin.substep_s + 1e-9)
    assert d.amplifier_s == pytest.approx(1 / (2 * np.pi * 24.5))        # first-order 24.5 Hz loop
    # the configured camera latency holds; the frame reaches the loop at a tick, that old
    assert d.camera_latency_s == d.frame_age_s == config.cameras.latency_s
    assert d.command_s >= 0


def test_delay_budget_values() -> None:
    amp = loop_equivalent_delay_s(24.5, 1 / np.sqrt(2), order=1)
    air = delay_budget(0.048, 0.01, amp, 0.001, 0.004)
    assert (air.frame_age_s, air.camera_latency_s, air.command_s) == pytest.approx((0.004, 0.004, 0.033))
    water = delay_budget(0.015, 0.01, amp, 0.001, 0.004)
    assert (water.frame_age_s, water.camera_latency_s, water.command_s) == pytest.approx((0.004, 0.004, 0.0))
    assert water.realised_s == pytest.approx(0.015, abs=1e-5)
    # A second-order (Butterworth) 24.5 Hz amplifier, 9.2 ms, leaves no room for a 4 ms camera in T_d.
    amp2 = loop_equivalent_delay_s(24.5, 1 / np.sqrt(2), order=2)
    assert amp2 == pytest.approx(0.0092, abs=1e-4)
    water2 = delay_budget(0.015, 0.01, amp2, 0.001, 0.004)
    assert water2.command_s == 0.0 and water2.realised_s == pytest.approx(0.0177, abs=1e-4)
    tiny = delay_budget(0.001, 0.01, amp, 0.001, 0.0)
    assert tiny.command_s == 0.0 and tiny.realised_s > tiny.total_s     # floor at 0
    with pytest.raises(ValueError, match="latency"):
        delay_budget(0.015, 0.01, amp, 0.001, -0.001)


def test_trigger_phase_delivers_on_the_tick_grid() -> None:
    assert trigger_phase_s(0.004, 100.0) == pytest.approx(-0.004)
    assert trigger_phase_s(0.030, 100.0) == 0.0
    assert trigger_phase_s(0.0, 100.0) == 0.0
    ph = trigger_phase_s(0.004, 15.0)
    assert ph == pytest.approx(-0.004)
    for k in range(5):   # capture + latency on k'/rate
        x = (k / 15 + ph + 0.004) * 15
        assert x == pytest.approx(round(x))


@pytest.mark.parametrize("latency_s", [0.004, 0.013])
def test_pose_frame_delivers_with_the_camera_latency(config: Config, latency_s: float) -> None:
    cfg = config.model_copy(update={"cameras": config.cameras.model_copy(update={"latency_s": latency_s})})
    s = TwinSystem(cfg, seed=0, preset="water", cameras=False)
    assert s.delays.camera_latency_s == latency_s
    for t in (0.5, 0.51, 0.52):                  # at every 100 Hz tick: the frame is exactly that old
        f = s.pose_frame(t)
        assert t - f.t_capture_s == pytest.approx(latency_s, abs=1e-9)
    p, n = s.true_tip_pose_holder(f.t_capture_s)
    assert np.allclose(f.p_h_m, p) and np.allclose(f.n_h, n)


def test_sim_clock() -> None:
    c = SimClock()
    c.sleep_until(1.5)
    c.sleep_until(1.0)
    assert c.now() == 1.5
    c.advance(0.25)
    assert c.now() == 1.75
    with pytest.raises(ValueError):
        c.advance(-1.0)


def test_monotonic_clock_sleeps_at_least_to_the_deadline() -> None:
    c = MonotonicClock()
    for dt in (0.0005, 0.003):
        deadline = c.now() + dt
        c.sleep_until(deadline)
        assert c.now() >= deadline
    t0 = time.monotonic()
    c.sleep_until(c.now() - 1.0)          # a past deadline returns at once
    assert time.monotonic() - t0 < 0.5


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match="preset"):
        load_config(extra={"twin": {"guidewire": {"preset": "honey"}}})
    with pytest.raises(ConfigError, match="coplanar"):
        load_config(extra={"twin": {"mocap": {"markers_h_m": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]}}})
    with pytest.raises(ConfigError, match="must start"):
        load_config(extra={"twin": {"vessel": {"branches": [
            {"name": "root", "points_h_mm": [[0, 0, 0], [0, 0, 1]]},
            {"name": "b", "parent": "root", "points_h_mm": [[1, 0, 1], [2, 0, 2]]}]}}})
    cfg = load_config()
    with pytest.raises(ValueError, match="unknown guidewire preset"):
        TwinSystem(cfg, preset="honey")


def test_camera_device_is_built_by_the_registry(config: Config) -> None:
    s = TwinSystem(config, seed=0, preset="air")
    cam = make_device("cameras", "twin", twin=s)
    cam.connect()
    frame = cam.grab(0.2)
    assert frame is not None and frame.left.shape == (1080, 1440)
    assert frame.t_capture_s == pytest.approx(0.2 - s.delays.frame_age_s)
    assert s.t_s == pytest.approx(0.2)
