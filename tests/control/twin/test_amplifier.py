"""Amplifier truth: −3 dB at 24.5 Hz for 5 A, ±45 A, watchdog, gain-saturation curve."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config
from control.twin.amplifier import effective_current_a
from control.twin.system import TwinSystem

from .conftest import fit_sines


def _gain(config: Config, f_hz: float, amp_a: float, duration_s: float = 0.4) -> float:
    """|measured / commanded| of coil 0 for a sine written at 1 kHz (measured = read())."""
    s = TwinSystem(config, seed=3, cameras=False)
    t = np.arange(1, int(duration_s * 1000) + 1) * 1e-3
    y = np.empty_like(t)
    for j, tj in enumerate(t):
        s.coils.write(np.array([amp_a * np.sin(2 * np.pi * f_hz * tj), 0.0, 0.0]), tj)
        y[j] = s.coils.read(tj).measured_a[0]
    keep = t > 0.15
    return float(abs(fit_sines(t[keep], y[keep], np.array([f_hz]))[0]) / amp_a)


def test_minus_3db_at_24_5_hz_for_5_a(config: Config) -> None:
    freqs = np.array([2.0, 20.0, 23.0, 24.5, 26.0, 29.0])
    g = np.array([_gain(config, f, 5.0) for f in freqs])
    rel = g / g[0]
    assert abs(g[0] - 1.0) < 0.01
    # −3 dB crossing by interpolation between the measured frequencies.
    f3 = float(np.interp(-1 / np.sqrt(2), -rel[1:], freqs[1:]))
    assert abs(f3 - 24.5) < 1.0, (f3, rel)


def test_bandwidth_drops_at_large_amplitude(config: Config) -> None:
    # The bus voltage limits di/dt: at 30 A amplitude, 24.5 Hz is attenuated more than 3 dB.
    assert _gain(config, 24.5, 30.0) < 0.65


def test_command_clamp_and_output_limit(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    for j in range(1, 101):
        w = s.coils.write(np.array([60.0, -80.0, 10.0]), j * 0.01)
        assert np.allclose(w.applied_a, [45.0, -45.0, 10.0])
        assert np.all(np.abs(s.true_currents_a()) <= 45.0 + 1e-12)
    assert np.allclose(s.true_currents_a(), [45.0, -45.0, 10.0], atol=1e-6)
    with pytest.raises(ValueError, match="finite"):
        s.coils.write(np.array([np.nan, 0.0, 0.0]), 1.01)
    with pytest.raises(ValueError, match="shape"):
        s.coils.write(np.zeros(2), 1.01)


def test_measurement_noise_rms(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    s.coils.write(np.array([5.0, 0.0, 0.0]), 0.0)
    r = np.array([s.coils.read(0.5 + 1e-3 * k).measured_a - s.true_currents_a() for k in range(400)])
    assert 0.017 < r.std() < 0.023


def test_watchdog_ramps_to_zero_after_50_ms(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    for j in range(1, 31):
        s.coils.write(np.array([20.0, -10.0, 0.0]), j * 0.01)
    t_arrival = 0.30 + s.delays.command_s       # the last command reaches the amplifiers here
    s.sync(t_arrival + 0.045)
    assert np.allclose(s.true_currents_a(), [20.0, -10.0, 0.0], atol=1e-3)
    assert s.coils.read(t_arrival + 0.045).status.ok
    ramp = config.twin.amplifier.watchdog_ramp_a_per_s
    s.sync(t_arrival + 0.050 + 0.040)
    # Setpoint 20 − 200 A/s × 40 ms = 12 A (the loop lags the ramp by its ≈ 9 ms delay).
    assert s.setpoint_currents_a()[0] == pytest.approx(20.0 - ramp * 0.040, abs=0.25)
    assert 12.0 < s.true_currents_a()[0] < 14.5
    r = s.coils.read(t_arrival + 0.09)
    assert not r.status.ok and r.coil_faults == ("watchdog",) * 3
    s.sync(t_arrival + 0.05 + 20.0 / ramp + 0.1)
    assert np.allclose(s.true_currents_a(), 0.0, atol=1e-3)
    # A new command resumes normal operation.
    s.coils.write(np.array([1.0, 0.0, 0.0]), t_arrival + 0.3)
    assert s.coils.read(t_arrival + 0.345).status.ok
    assert s.true_currents_a()[0] == pytest.approx(1.0, abs=0.02)
    assert not s.coils.read(t_arrival + 0.4).status.ok          # and trips again without commands


def test_gain_saturation_curve() -> None:
    i = np.linspace(-50.0, 50.0, 20001)
    e = effective_current_a(i, 40.0, 4.5)
    inside = np.abs(i) <= 40.0
    assert np.array_equal(e[inside], i[inside])
    assert np.all(np.diff(e) > 0)                                   # strictly monotonic
    slope = np.diff(e) / np.diff(i)
    assert np.max(np.abs(np.diff(slope))) < 1e-3                    # no kink at the knee
    loss = 1.0 - effective_current_a(np.array([45.0]), 40.0, 4.5)[0] / 45.0
    assert 0.02 < loss < 0.05


@pytest.mark.parametrize("order", [1, 2])
def test_small_step_follows_the_closed_loop(config: Config, order: int) -> None:
    # 1 A step (far below the bus-voltage rate limit): the twin's current is the loop's closed-form
    # step response, i(t) = 1 − exp(−ωc t) (order 1) or the Butterworth's (order 2).
    from control.twin.amplifier import loop_equivalent_delay_s

    amp = config.twin.amplifier.model_copy(update={"order": order})
    cfg = config.model_copy(update={"twin": config.twin.model_copy(update={"amplifier": amp})})
    s = TwinSystem(cfg, seed=0, cameras=False)
    s.coils.write(np.array([1.0, 0.0, 0.0]), 0.0)
    t0 = s.delays.command_s
    wc = 2 * np.pi * 24.5
    zeta = amp.damping_ratio
    wd = wc * np.sqrt(1 - zeta**2)
    for dt in (0.002, 0.005, 0.010, 0.030):
        s.sync(t0 + dt)
        if order == 1:
            want = 1 - np.exp(-wc * dt)
        else:
            want = 1 - np.exp(-zeta * wc * dt) * (np.cos(wd * dt) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * dt))
        assert s.true_currents_a()[0] == pytest.approx(want, abs=1e-6)
    assert s.delays.amplifier_s == pytest.approx(loop_equivalent_delay_s(24.5, zeta, order))
