"""The twin's small-angle torque → angle response matches each preset's identified G(s).

Path measured (as the paper's identification): the commanded body torque τ_B (x → β, y → α),
held for each 10 ms loop period and realised by pinv allocation with the TRUE model at the
TRUE pose of the write, through the coil driver, amplifiers, true field and tip dynamics, to
the angle of the pose the camera path delivers at each loop tick (``pose_frame``: newest capture
delivered by then, noise-free).  A multisine on 0.5, 1, 2, 4, 8 Hz, steady state fitted by
least squares, compared with G(s) = e^{−sT_d} K ω0² / (s² + 2Dω0 s + ω0²) of the preset times
the amplifier loop's magnitude (its phase is in T_d).
"""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config
from control.magnetics import MpemModel, load_mpem
from control.twin.amplifier import loop_response
from control.twin.system import TwinSystem

from .conftest import fit_sines, pinv_currents_for_body_torque

F_HZ = np.array([0.5, 1.0, 2.0, 4.0, 8.0])


def _g(preset, f_hz: np.ndarray) -> np.ndarray:
    w0 = 2 * np.pi * preset.f0_hz
    s = 2j * np.pi * f_hz
    return np.exp(-s * preset.delay_s) * preset.K_rad_per_nm * w0**2 / (s**2 + 2 * preset.damping * w0 * s + w0**2)


def _measure(config: Config, truth: MpemModel, preset: str, axis: int) -> np.ndarray:
    s = TwinSystem(config, seed=1, preset=preset, cameras=False)
    p = s.preset
    # Per-line torque amplitude: at most ~0.15° per line at the response peak.
    peak = np.max(np.abs(_g(p, np.linspace(0.2, 9.0, 400))))
    u0 = np.radians(0.15) / peak
    phases = np.random.default_rng(0).uniform(0, 2 * np.pi, F_HZ.size)
    period = 1.0 / config.loop.rate_hz
    n = int(14.0 / period)
    t = np.arange(n) * period
    u = u0 * np.cos(2 * np.pi * F_HZ[None, :] * t[:, None] + phases[None, :]).sum(axis=1)
    y = np.empty(n)
    for j in range(n):
        frame = s.pose_frame(t[j])
        nh = frame.n_h if frame is not None else s.rest_direction_h()   # before the first delivery
        y[j] = np.arcsin(-nh[1]) if axis == 0 else np.arctan2(nh[0], nh[2])
        tau_b = np.zeros(3)
        tau_b[axis] = u[j]
        s.coils.write(pinv_currents_for_body_torque(s, truth, tau_b), t[j])
    keep = t >= 6.0
    return fit_sines(t[keep], y[keep], F_HZ) / fit_sines(t[keep], u[keep], F_HZ)


@pytest.mark.parametrize(("preset", "axis"), [("air", 0), ("water", 0), ("water", 1), ("vessel", 0)])
def test_frequency_response_matches_identified_model(config: Config, ideal_config: Config, preset: str,
                                                      axis: int) -> None:
    # The linear part, on the ideal twin (no friction, wall or delivered-current noise; the
    # default twin's knobs have their own tests, tests/control/twin/test_realism.py).
    cfg = ideal_config
    h = _measure(cfg, load_mpem(cfg.resolve(cfg.twin.truth_model_file)), preset, axis)
    # G(s) carries the amplifier as its equivalent delay; its magnitude roll-off (first order,
    # −0.4 dB at 8 Hz) is the closed form of the amplifier loop
    amp = cfg.twin.amplifier
    g = _g(config.twin.guidewire.presets[preset], F_HZ) * np.abs(
        loop_response(F_HZ, amp.bandwidth_hz, amp.damping_ratio, amp.order))
    gain_err = np.abs(np.abs(h) / np.abs(g) - 1.0)
    phase_err = np.degrees(np.abs(np.angle(h / g)))
    assert np.all(gain_err < 0.05), (preset, gain_err)
    assert np.all(phase_err < 5.0), (preset, phase_err)
