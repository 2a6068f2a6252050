"""The 100 Hz runtime on the batch twin: control behaviour and every safety path (docs/architecture.md §6),
each fault injected through the twin's fault knobs."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from control.config import Config, config_from_dict, deep_merge, load_config_dict
from control.runners import BatchRunner
from control.runtime import Runtime, build_runtime
from control.telemetry import TelemetryFrame, TrialStatus
from control.trial_hooks import HookDefaults, TrialOverrides
from control.trials import TrialSpec, load_spec, run_trial

FAST = {"loop": {"pose_source": "twin_pose"}}


def _runtime(extra: dict | None = None, preset: str = "vessel", seed: int = 0, distance_m: float = 0.437) -> Runtime:
    cfg = config_from_dict(deep_merge(load_config_dict(), deep_merge(FAST, extra or {})))
    rt = build_runtime(cfg, seed=seed, realtime=False, preset=preset)
    rt.backend.twin.place_tip(np.array([0.0, 0.0, distance_m]))
    return rt


def _steps(rt: Runtime, n: int) -> list[TelemetryFrame]:
    out = []
    for _ in range(n):
        rt.clock.sleep_until(rt.clock.now() + rt.period_s)
        out.append(rt.step())
    return out


def _operator(rt: Runtime, mode: str = "manual") -> None:
    assert rt.submit({"type": "claim", "owner": "operator"}, source="server")["ok"]
    _steps(rt, 1)
    assert rt.submit({"type": "mode", "mode": mode}, source="operator")["ok"]
    _steps(rt, 1)


def _drive(rt: Runtime, tau=(0.0, 1e-6), n: int = 1, seq0: int = 0) -> list[TelemetryFrame]:
    frames = []
    for k in range(n):
        ack = rt.submit({"type": "command", "seq": seq0 + k, "enable": True, "torque_body_nm": list(tau)})
        assert ack["ok"], ack
        frames += _steps(rt, 1)
    return frames


# --- commands and ownership -----------------------------------------------------------------------


def test_commands_need_the_owner_and_valid_input() -> None:
    rt = _runtime()
    ack = rt.submit({"type": "mode", "mode": "manual"}, source="operator")
    assert not ack["ok"] and "claim" in ack["error"]
    assert not rt.submit({"type": "claim", "owner": "operator"}, source="operator")["ok"]
    _operator(rt)
    for bad in ({"type": "command", "torque_body_nm": [float("nan"), 0.0]},
                {"type": "command", "torque_body_nm": [1.0, 0.0]},
                {"type": "command", "bogus": 1}, {"type": "nope"}, "junk", {"type": "mode", "mode": "fly"}):
        ack = rt.submit(bad)
        assert not ack["ok"] and ack["error"], bad
    assert not rt.submit({"type": "mode", "mode": "idle"}, source="trial")["ok"]
    assert rt.state() in ("hold", "running")


def test_manual_torque_reaches_the_tip() -> None:
    """The commanded body torque is realised: Λ i = τ (residual ~1e-15) and the twin's true
    effective torque matches it within the model mismatch and amplifier lag."""
    rt = _runtime(preset="water", distance_m=0.30)
    _operator(rt)
    tau = np.array([4e-7, -3e-7])
    frames = _drive(rt, tau, 40)
    f = frames[-1]
    assert f.state == "running" and f.mode == "manual"
    np.testing.assert_allclose(f.torque.cmd_body_nm, tau)
    assert f.torque.residual_rel < 1e-9
    assert np.abs(f.currents.cmd_a).max() > 1.0
    # the twin's true torque, in body axes of the true pose
    from control.frames import body_rotation

    a, b = rt.backend.twin.true_tip_angles_rad()
    r_wb = body_rotation(a, b, rt.backend.twin.world_from_holder.rotation)
    tau_true_b = r_wb.T @ rt.backend.twin.true_torque_w()
    assert np.linalg.norm(tau_true_b[:2] - tau) < 0.1 * np.linalg.norm(tau)


def test_trial_overrides_hold_for_the_trial_and_are_restored() -> None:
    """A trial declares its settings up front; the runtime applies them for the trial's duration
    and restores the configured ones when it ends.  Ownership moves only through claims."""
    from control.trials import TrialDriver

    rt = _runtime(preset="water", distance_m=0.30)
    cfg_kp, cfg_method = rt.controllers.attitude.kp_nm_per_rad, rt.allocation_method
    spec = TrialSpec(name="ov", controller="attitude", allocation="pinv", current_limit_a=30.0,
                     gains={"kp_nm_per_rad": 3.3e-6}, duration_s=0.3)
    d = TrialDriver(spec)
    rt.start_trial(d)
    with pytest.raises(AttributeError):
        rt.owner = "operator"  # type: ignore[misc]
    frames = _steps(rt, 10)
    assert rt.owner == "trial" and rt.controllers.mode == "attitude" and frames[-1].state == "running"
    assert rt.controllers.attitude.kp_nm_per_rad == 3.3e-6 and rt.allocation_method == "pinv"
    assert frames[-1].currents.limit_a == 30.0 and frames[-1].controller.kp_nm_per_rad == 3.3e-6
    frames = _steps(rt, 30)
    assert d.state == "done" and d.result["metrics"]["samples"] == 30
    assert rt.owner is None and rt.controllers.mode == "idle" and rt.trial is None
    assert rt.controllers.attitude.kp_nm_per_rad == cfg_kp and rt.allocation_method == cfg_method
    assert frames[-1].currents.limit_a == 45.0 and frames[-1].state == "idle"
    assert any(e.code == "claim" for f in frames for e in f.events)
    # an operator's claim refuses a trial; releasing it lets one start
    assert rt.submit({"type": "claim", "owner": "operator"}, source="server")["ok"]
    with pytest.raises(ValueError, match="operator"):
        rt.start_trial(TrialDriver(spec))
    assert rt.submit({"type": "claim", "owner": None}, source="server")["ok"]
    rt.start_trial(TrialDriver(spec))
    assert rt.owner == "trial"


# --- safety paths ----------------------------------------------------------------------------------


def test_deadman_stale_commands_and_release() -> None:
    rt = _runtime(preset="water", distance_m=0.30)
    _operator(rt)
    _drive(rt, (0.0, 5e-7), 10)
    # enable released → zero torque in the very next period
    rt.submit({"type": "command", "seq": 99, "enable": False, "torque_body_nm": [0.0, 5e-7]})
    f = _steps(rt, 1)[0]
    assert f.state == "hold" and f.torque.cmd_body_nm == (0.0, 0.0)
    _drive(rt, (0.0, 5e-7), 5, 100)
    # commands stop: honoured for 250 ms, then hold (zero torque, advancer stop) within one period
    frames = _steps(rt, 30)
    held = [k for k, fr in enumerate(frames) if fr.state == "hold"]
    # frame k is (k + 2) periods after the last command: hold at an age in [250 ms, 250 ms + T]
    assert held and 250.0 - 1e-6 <= (held[0] + 2) * 10.0 <= 260.0
    assert frames[held[0]].torque.cmd_body_nm == (0.0, 0.0)
    assert frames[held[0]].advancer.cmd_mm_s == 0.0
    # fresh commands resume (hold is not latched)
    assert _drive(rt, (0.0, 5e-7), 2, 200)[-1].state == "running"


def test_estop_zero_within_one_period_and_latched() -> None:
    rt = _runtime(preset="water", distance_m=0.30)
    _operator(rt)
    _drive(rt, (0.0, 8e-7), 20)
    assert rt.submit({"type": "estop", "reason": "test"}, source="anyone")["ok"]
    f = _steps(rt, 1)[0]
    assert f.state == "estop" and f.currents.cmd_a == (0.0, 0.0, 0.0)
    frames = _drive(rt, (0.0, 8e-7), 20, 50)
    assert all(fr.state == "estop" and fr.currents.cmd_a == (0.0, 0.0, 0.0) for fr in frames)
    assert not rt.submit({"type": "mode", "mode": "manual"})["ok"]
    rt.submit({"type": "reset"})
    f = _steps(rt, 1)[0]
    assert f.state == "idle" and f.faults == ()


def _fault_after(rt: Runtime, knob: dict, n: int = 60) -> tuple[int, list[TelemetryFrame]]:
    _operator(rt)
    _drive(rt, (0.0, 6e-7), 30)
    rt.backend.twin.faults.set(**knob)
    frames = _drive(rt, (0.0, 6e-7), n, 1000)
    first = next((k for k, f in enumerate(frames) if f.state == "fault"), None)
    assert first is not None, (knob, frames[-1].faults)
    return first, frames


def test_pose_loss_latched_fault_and_ramp() -> None:
    rt = _runtime(preset="water", distance_m=0.30)
    first, frames = _fault_after(rt, {"camera_dropout": True})
    # no valid pose for 100 ms → fault within one period after that
    assert 9 <= first <= 11
    assert frames[first].faults[0].code == "pose_loss"
    i = [np.abs(f.currents.cmd_a).max() for f in frames[first:]]
    assert i[-1] == 0.0 and all(b <= a + 1e-9 for a, b in itertools.pairwise(i))
    rt.backend.twin.faults.set(camera_dropout=False)
    later = _drive(rt, (0.0, 6e-7), 20, 5000)
    assert all(f.state == "fault" for f in later)  # latched until reset
    rt.submit({"type": "reset"})
    assert _steps(rt, 1)[0].state == "idle"


def test_camera_freeze_is_pose_loss() -> None:
    rt = _runtime(preset="water", distance_m=0.30)
    first, frames = _fault_after(rt, {"camera_freeze": True})
    assert first <= 12 and frames[first].faults[0].code == "pose_loss"


def test_amplifier_fault() -> None:
    rt = _runtime(preset="water", distance_m=0.30)
    first, frames = _fault_after(rt, {"amplifier_fault_coil": 1})
    assert first <= 1 and frames[first].faults[0].code == "amplifier"


@pytest.mark.parametrize("knob", [{"stuck_coil": 0}, {"command_loss": True}])
def test_coil_not_following_its_command(knob: dict) -> None:
    """A stuck coil or lost commands (the amplifier watchdog then ramps to 0 and reports it)."""
    rt = _runtime(preset="water", distance_m=0.30)
    rt.backend.twin.faults.set(**knob)
    _operator(rt)
    frames = _drive(rt, (0.0, 1.5e-6), 60)
    faulted = [f for f in frames if f.state == "fault"]
    assert faulted, frames[-1]
    assert faulted[0].faults[0].code in ("current_tracking", "amplifier")


def test_loop_stall() -> None:
    rt = _runtime(preset="water", distance_m=0.30)
    first, frames = _fault_after(rt, {"loop_stall_s": 0.2}, n=5)
    assert first <= 2 and any(x.code == "loop_stall" for x in frames[first].faults)


def test_pose_outliers_are_rejected() -> None:
    """1 cm outliers on 30 % of frames: rejected by the jump gate, no fault, tracking continues."""
    rt = _runtime(preset="water", distance_m=0.30)
    _operator(rt)
    _drive(rt, (0.0, 0.0), 20)
    rt.backend.twin.faults.set(pose_outlier_prob=0.3, pose_outlier_offset_m=0.01)
    frames = _drive(rt, (0.0, 0.0), 200, 100)
    assert all(f.state == "running" for f in frames)
    truth = np.array(frames[-1].truth.p_w_m)
    assert np.linalg.norm(np.array(frames[-1].tip.p_w_m) - truth) < 1e-3
    assert any("jump" in f.tip.reason for f in frames)


def test_batch_runs_are_deterministic() -> None:
    def run() -> list:
        rt = _runtime(preset="water", distance_m=0.30, seed=3)
        _operator(rt)
        return [(f.currents.cmd_a, f.tip.p_w_m, f.truth.n_w) for f in _drive(rt, (2e-7, 3e-7), 50)]

    assert run() == run()


class _Setpoint(HookDefaults):
    """Trial hooks holding a settable setpoint (for ever), for control-behaviour tests."""

    def __init__(self, mode: str) -> None:
        self.mode = mode
        self.ref_rad = (0.0, 0.0)

    def overrides(self, cfg: Config) -> TrialOverrides:
        return TrialOverrides(mode=self.mode)

    def reference_rad(self, elapsed_s: float) -> tuple[float, float]:
        return self.ref_rad

    def status(self) -> TrialStatus:
        return TrialStatus("setpoint", 0.0, "running")


# --- control behaviour -----------------------------------------------------------------------------


def test_attitude_step_matches_the_linear_closed_loop() -> None:
    """P-only reduced attitude on the water preset: the α step settles to k_p K/(1 + k_p K) of the
    setpoint with the overshoot of the independent linear closed loop (G(s) with delay, scipy)."""
    kp = 1.0e-6
    # the ideal twin (truth = the controller's field model): the oracle knows the plant exactly
    rt = _runtime({"controllers": {"repetitive": {"enabled": False}, "attitude": {"kp_nm_per_rad": kp},
                                   "integral": {"enabled": False}},      # the paper's P law
                   "twin": {"truth_model_file": "navion/Navion_2_Calibration_24-02-2020.yaml"}},
                  preset="water", distance_m=0.30)
    hooks = _Setpoint("attitude")
    rt.start_trial(hooks)
    _steps(rt, 100)
    a0 = rt.last_frame.tip.alpha_deg
    hooks.ref_rad = (math.radians(a0 + 2.0), 0.0)
    frames = _steps(rt, 300)
    a = np.array([f.truth.alpha_deg for f in frames]) - a0
    pr = rt.backend.twin.preset
    y = _linear_closed_loop_step(pr.K_rad_per_nm, 2 * math.pi * pr.f0_hz, pr.damping, pr.delay_s, kp, 2.0, 300)
    K = pr.K_rad_per_nm
    final = 2.0 * kp * K / (1 + kp * K)
    assert a[-50:].mean() == pytest.approx(final, rel=0.1)
    assert a.max() <= y.max() + 0.1 * 2.0  # no overshoot beyond what the gains imply
    assert np.sqrt(np.mean((a - y) ** 2)) < 0.15 * 2.0


def _linear_closed_loop_step(K: float, w0: float, D: float, Td: float, kp: float, step: float, n: int) -> np.ndarray:
    """Independent oracle: G(s) = e^(−sT_d) K ω0²/(s² + 2Dω0 s + ω0²) (exact 1 ms discretisation),
    sampled every 10 ms by a P controller with zero-order hold; the angle at each 10 ms tick."""
    from scipy.linalg import expm

    h = 1e-3
    a = np.array([[0.0, 1.0], [-(w0**2), -2 * D * w0]])
    bvec = np.array([0.0, K * w0**2])
    m = expm(np.block([[a, bvec[:, None]], [np.zeros((1, 3))]]) * h)
    ad, bd = m[:2, :2], m[:2, 2]
    lag = round(Td / h)
    x = np.zeros(2)
    hist = [0.0] * (lag + 1)
    u = 0.0
    out = []
    for k in range(n * 10):
        if k % 10 == 0:
            u = kp * (step - hist[-lag - 1] if lag else step - x[0])
            out.append(x[0])
        x = ad @ x + bd * u
        hist.append(x[0])
    return np.array(out)


def test_repetitive_control_reduces_error_five_fold() -> None:
    spec = TrialSpec(name="rc", environment="vessel", tip_distance_m=0.30, controller="attitude",
                     reference={"axis": "alpha", "amplitude_deg": 5.0, "frequency_hz": 0.75},
                     repetitive={"enabled": True, "gain": 0.5}, gains={"kp_nm_per_rad": 2.3e-5},  # k_p K ≈ 1 (vessel)
                     duration_s=12 / 0.75, pose_source="twin_pose", seed=7)
    res = _cycle_rmse(spec)
    assert res[10] < res[0] / 5.0, res


def _cycle_rmse(spec: TrialSpec) -> list[float]:
    from control.trials import TrialDriver, spec_config

    rt = build_runtime(spec_config(spec), seed=spec.seed, realtime=False, preset=spec.environment)
    rt.backend.twin.place_tip(spec.tip_position_w())
    d = TrialDriver(spec)
    rt.start_trial(d)
    BatchRunner(rt).run(round(spec.duration_s / rt.period_s) + 2)
    t = np.array([r["t_s"] for r in d.rows])
    e = np.array([r["alpha_deg"] - r["alpha_ref_deg"] for r in d.rows])
    per = 1 / spec.reference.frequency_hz
    return [float(np.sqrt(np.mean(e[(t >= k * per) & (t < (k + 1) * per)] ** 2))) for k in range(int(t[-1] / per))]


@pytest.fixture(scope="module")
def alpha_437_metrics() -> dict:
    spec = load_spec("config/trials/alpha_437mm.yaml")
    spec = spec.model_copy(update={"pose_source": "twin_pose", "duration_s": 30.0})
    return run_trial(spec)["metrics"]  # 30 s: the repetitive controller has converged (≈ 20 cycles)


def test_alpha_437mm_constrained_allocation(alpha_437_metrics: dict) -> None:
    m = alpha_437_metrics
    assert m["rmse_deg"]["alpha"] < 0.25
    assert m["pinv_violation_fraction"] > 0
    assert m["max_abs_current_a"] <= 45.0 + 1e-9
    # ε = 1e-6 regularisation leaves a relative residual of order 1e-6–1e-5 (paper: ≈ 7e-6)
    assert m["torque_residual_rel_median_active"] <= 1e-5
    assert m["torque_residual_rel_max_active"] <= 5e-5
    assert m["clip_residual_rel_median_active"] >= 1e-2


def test_fifteen_hz_pose_feedback_still_tracks() -> None:
    spec = load_spec("config/trials/alpha_437mm_15hz.yaml")
    spec = spec.model_copy(update={"pose_source": "twin_pose", "duration_s": 30.0})
    m = run_trial(spec)["metrics"]
    assert m["rmse_deg"]["alpha"] < 0.5
    assert m["pose_valid_fraction"] == 1.0


def test_field_alignment_needs_more_current_for_comparable_tracking() -> None:
    fa = run_trial(load_spec("config/trials/fa_3mt_100hz.yaml").model_copy(
        update={"pose_source": "twin_pose", "duration_s": 20.0}))["metrics"]
    tq = run_trial(load_spec("config/trials/torque_matched_100hz.yaml").model_copy(
        update={"pose_source": "twin_pose", "duration_s": 20.0}))["metrics"]
    assert fa["rmse_deg"]["alpha"] < 2.0 * tq["rmse_deg"]["alpha"] + 0.1  # comparable tracking
    assert fa["mean_current_norm_a"] > 1.5 * tq["mean_current_norm_a"]


def test_image_pipeline_in_the_loop() -> None:
    """Cameras → tracker → registration → loop, on rendered images: the measured pose agrees
    with the twin's truth and the loop tracks."""
    rt = build_runtime(config_from_dict(load_config_dict()), seed=1, realtime=False, preset="water")
    rt.backend.twin.place_tip(np.array([0.0, 0.0, 0.30]))
    _operator(rt)
    frames = _drive(rt, (0.0, 3e-7), 60)
    f = frames[-1]
    assert f.state == "running" and f.tip.valid
    assert np.linalg.norm(np.array(f.tip.p_w_m) - np.array(f.truth.p_w_m)) < 5e-4
    assert abs(f.tip.meas_alpha_deg - f.truth.alpha_deg) < 1.0
