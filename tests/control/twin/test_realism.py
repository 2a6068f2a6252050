"""The realistic twin's knobs (docs/architecture.md §3), each measured against the ideal twin or
with the knob off: the true field, the true lever arm, Coulomb friction with stick-slip and a
drifting level, the vessel wall, and the delivered-current offset and noise.  Oracles: the truth
field model evaluated directly, the friction band |k θ| ≤ s τ_f, the wall angle
asin((r − r_magnet)/ℓ), and sample statistics of the delivered current."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import CONFIG_DIR, Config, load_config
from control.magnetics import load_mpem
from control.twin.system import TwinSystem

from .conftest import pinv_currents_for_body_torque

IDEAL = CONFIG_DIR / "overlays" / "ideal_twin.yaml"


def _cfg(extra: dict, ideal: bool = True) -> Config:
    return load_config([IDEAL] if ideal else [], extra=extra)


def _preset(name: str, **kw: object) -> dict:
    base = load_config([IDEAL]).twin.guidewire.presets[name].model_dump()
    return {"twin": {"guidewire": {"presets": {name: {**base, **kw}}}}}


def _hold_torque(s: TwinSystem, tau_b: np.ndarray, t0: float, t1: float) -> None:
    """Body torque τ_B (x: β, y: α) through pinv with the TRUE model, every 10 ms on [t0, t1)."""
    truth = s.truth
    for t in np.arange(t0, t1, 0.01):
        s.coils.write(pinv_currents_for_body_torque(s, truth, tau_b), float(t))
    s.sync(t1)


def test_true_field_differs_from_the_controllers_model(config: Config) -> None:
    # Same currents, same pose: the default twin's torque is that of the fitted model, not of the
    # controller's calibration (the ideal twin's); at 437 mm they differ by ~10 %.
    torques = {}
    for name, cfg in (("real", config), ("ideal", load_config([IDEAL]))):
        s = TwinSystem(cfg, seed=0, preset="water", cameras=False)
        s.place_tip_at_distance(0.437)
        for j in range(30):                                  # every 10 ms (the amplifiers' watchdog)
            s.coils.write(np.array([20.0, -10.0, 5.0]), j * 0.01)
        s.sync(0.3)
        s.set_tip_state(np.array([0.05, -0.03, 1.0]))       # the same pose in both
        torques[name] = s.true_torque_w()
    rel = np.linalg.norm(torques["real"] - torques["ideal"]) / np.linalg.norm(torques["ideal"])
    print(f"true torque, fitted vs calibration field at 437 mm: {100 * rel:.1f} % apart")
    assert 0.03 < rel < 0.4


def test_true_lever_arm_scales_the_force_moment(config: Config) -> None:
    # τ_c = |m| n × b + ℓ n × f: at the same magnet pose and currents the force moment scales with
    # the TRUE lever arm (12 mm by default, the controller's 10 mm on the ideal twin).
    out = {}
    for lever in (0.010, 0.012):
        s = TwinSystem(_cfg({"twin": {"tip": {"lever_m": lever}}}), seed=0, preset="water", cameras=False)
        s.place_tip_at_distance(0.30)
        for j in range(30):
            s.coils.write(np.array([30.0, 25.0, -20.0]), j * 0.01)
        s.sync(0.3)
        s.set_tip_state(np.array([0.05, -0.03, 1.0]))
        p_w, n_w = s.true_tip_pose_w()
        b, _ = s.true_field_at_tip()
        out[lever] = (s.true_torque_w() - s.cfg.tip.m_abs_am2 * np.cross(n_w, b), p_w, n_w)
        assert np.linalg.norm(p_w - s.world_from_holder.apply(s.pivot_h())) == pytest.approx(lever)
    (f10, p10, n10), (f12, p12, n12) = out[0.010], out[0.012]
    assert np.allclose(n10, n12) and np.allclose(p10, p12, atol=2e-4)   # placed at the same magnet pose
    assert np.linalg.norm(f10) > 0
    assert np.linalg.norm(f12 - 1.2 * f10) < 0.02 * np.linalg.norm(f12)
    assert config.twin.tip.lever_m == 0.012 and config.tip.lever_m == 0.010


def _beta_deg(s: TwinSystem) -> float:
    return math.degrees(s.true_tip_angles_rad()[1])


def test_coulomb_friction_sticks_within_its_band() -> None:
    # Torque held, then released: without friction the tip returns to rest; with a Coulomb
    # torque τ_0 (breakaway 1.5 τ_0) it sticks off rest, within |k Δθ| ≤ 1.5 τ_0.
    tau0 = 1e-7
    res = {}
    for name, kw in (("none", {}), ("coulomb", {"friction_torque_nm": tau0, "stiction_ratio": 1.5})):
        s = TwinSystem(_cfg(_preset("water", **kw)), seed=0, preset="water", cameras=False)
        s.place_tip_at_distance(0.30)
        b_rest = _beta_deg(s)
        _hold_torque(s, np.array([6e-7, 0.0, 0.0]), 0.0, 1.5)
        held = _beta_deg(s) - b_rest
        _hold_torque(s, np.zeros(3), 1.5, 3.5)
        res[name] = (held, _beta_deg(s) - b_rest, s.preset.stiffness_nm_per_rad)
    k = res["none"][2]
    print("friction: held / released deflection (deg)", res)
    assert abs(res["none"][1]) < 0.02
    dev = abs(res["coulomb"][1])
    assert 0.3 * tau0 / k < math.radians(dev) <= 1.5 * tau0 / k * 1.05
    assert res["coulomb"][2] == k


def _cycle_spread_deg(cfg: Config, cycles: int = 6) -> float:
    """RMS difference (°) between consecutive cycles of the angle under an open-loop periodic torque."""
    s = TwinSystem(cfg, seed=3, preset="vessel", cameras=False)
    s.place_tip_at_distance(0.30)
    f, amp = 0.5, 2.0e-6
    t = np.arange(0.0, cycles / f, 0.01)
    y = []
    for tk in t:
        s.coils.write(pinv_currents_for_body_torque(s, s.truth, np.array([amp * math.sin(2 * math.pi * f * tk),
                                                                          0.0, 0.0])), float(tk))
        s.sync(float(tk) + 0.01)
        y.append(_beta_deg(s))
    y = np.array(y).reshape(cycles, -1)[2:]
    return float(np.sqrt(np.mean(np.diff(y, axis=0) ** 2)))


def test_friction_level_drift_makes_the_error_non_repeatable() -> None:
    # With a drifting friction level the stick-slip differs from cycle to cycle (what repetitive
    # control cannot learn); with a constant level the periodic response repeats.
    quiet = {"twin": {"amplifier": {"output_noise_rms_a": 0.0}}}
    real = load_config([], extra=quiet).twin.guidewire.presets["vessel"]
    assert real.friction_coefficient > 0 and real.friction_variation > 0
    const = load_config([], extra={**quiet, **{"twin": {**quiet["twin"], **_preset(
        "vessel", **{**real.model_dump(), "friction_variation": 0.0})["twin"]}}})
    drift = load_config([], extra=quiet)
    spread_const, spread_drift = _cycle_spread_deg(const), _cycle_spread_deg(drift)
    print(f"cycle-to-cycle RMS: constant friction {spread_const:.2e} deg, drifting {spread_drift:.2e} deg")
    assert spread_drift > 5 * spread_const and spread_drift > 1e-3


def test_vessel_wall_stops_the_tip() -> None:
    # A torque that deflects the free wire by ~20°: the wall holds the magnet at
    # ψ_w = asin((r_vessel − r_magnet)/ℓ) (3 mm root, 0.3 mm magnet, 12 mm lever: 13.0°).
    out = {}
    for wall in (False, True):
        s = TwinSystem(_cfg({**_preset("water", wall_contact=wall), "twin": {
            **_preset("water", wall_contact=wall)["twin"], "tip": {"lever_m": 0.012}}}), seed=0, preset="water",
            cameras=False)
        s.place_tip_at_distance(0.30)
        k = s.preset.stiffness_nm_per_rad
        _hold_torque(s, np.array([k * math.radians(20.0), 0.0, 0.0]), 0.0, 2.0)
        out[wall] = abs(_beta_deg(s))
    psi_w = math.degrees(math.asin((3.0e-3 - 0.3e-3) / 0.012))
    print(f"deflection without / with the wall: {out[False]:.2f} / {out[True]:.2f} deg (wall at {psi_w:.2f})")
    assert out[False] > 18.0
    assert psi_w - 0.05 < out[True] < psi_w + 0.5


def test_delivered_current_has_offset_and_noise_the_readback_misses(config: Config) -> None:
    amp = config.twin.amplifier
    s = TwinSystem(config, seed=4, preset="water", cameras=False)
    cmd = np.array([10.0, -5.0, 2.0])
    for j in range(30):
        s.coils.write(cmd, j * 0.01)
    s.sync(0.3)
    err, read = [], []
    for k in range(1, 2001):
        t = 0.3 + k * 1e-3
        if k % 10 == 0:
            s.coils.write(cmd, t)
        s.sync(t)
        err.append(s.delivered_currents_a() - s.true_currents_a())
        if k % 10 == 0:
            read.append(s.coils.read(t).measured_a)
    err = np.array(err)
    offset = err.mean(axis=0)
    print("delivered − regulated: offset", offset, "noise std", err.std(axis=0))
    assert np.all(np.abs(offset) > 1e-3) and np.all(np.abs(offset) < 5 * amp.output_offset_rms_a)
    assert np.allclose(err.std(axis=0), amp.output_noise_rms_a, rtol=0.1)
    # the readback follows the regulated current, not the delivered one
    assert np.allclose(np.mean(read, axis=0), cmd, atol=4 * amp.noise_rms_a / math.sqrt(len(read)) + 1e-3)
    s2 = TwinSystem(config, seed=4, preset="water", cameras=False)
    assert np.allclose(s2.delivered_currents_a() - s2.true_currents_a(), s._out_offset_a)   # drawn per seed
    ideal = TwinSystem(load_config([IDEAL]), seed=4, preset="water", cameras=False)
    assert not np.any(ideal.delivered_currents_a() - ideal.true_currents_a())
    assert load_mpem(config.resolve(config.twin.truth_model_file)).n_coils == 3
