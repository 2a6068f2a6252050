"""Scripted trials (docs/architecture.md §7.2): a spec, a driver that runs inside the loop, metrics and outputs.

The same ``TrialDriver`` runs in the batch runner (``run_trial``: a fresh twin built from the
spec, as fast as possible) and inside the live loop (``Runtime.start_trial``).  Outputs in the
trial directory: ``metrics.json``, ``timeseries.csv`` (one row per control period),
``figure.png`` (like the paper's figures: angles vs reference, currents with ±limit and the
pinv solution, residuals, active-constraint intervals shaded) and ``recording.mcap``.
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from control.config import Config, SafetyConfig, config_from_dict, deep_merge, load_config_dict, pose_loss_floor_ms
from control.schema import StrictModel
from control.telemetry import TelemetryFrame, TrialStatus, encode_frame
from control.trial_hooks import HookDefaults, TrialOverrides
from control.trial_outputs import TIMESERIES_COLUMNS, compute_metrics, write_outputs
from control.twin.physiology import PhysiologyConfig

# What only a batch run can choose (it builds its own twin); the live system keeps its own.
LIVE_FIXED_FIELDS = ("environment", "tip_distance_m", "tip_position_m", "pose_rate_hz", "pose_source",
                     "estimator_model", "physiology")


class TrialCancelled(RuntimeError):  # noqa: N818 - the name the server and CLI catch
    """Raised by ``run_trial`` when its cancel event was set."""




class ReferenceSpec(StrictModel):
    """Sinusoidal tip-angle reference ``offset + amplitude sin(2π f t)`` on one axis (the other at its offset)."""

    axis: Literal["alpha", "beta"] = "alpha"
    amplitude_deg: float = Field(5.0, ge=0.0, le=45.0)
    offset_deg: float = Field(0.0, ge=-45.0, le=45.0)
    frequency_hz: float = Field(0.75, gt=0.0, le=10.0)
    other_offset_deg: float = Field(0.0, ge=-45.0, le=45.0)

    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    def angles_rad(self, t_s: float) -> tuple[float, float]:
        v = math.radians(self.offset_deg + self.amplitude_deg * math.sin(2 * math.pi * self.frequency_hz * t_s))
        o = math.radians(self.other_offset_deg)
        return (v, o) if self.axis == "alpha" else (o, v)


class RepetitiveSpec(StrictModel):
    """Repetitive-control overrides; ``None``: the configuration's (designed from the plant)."""

    enabled: bool = True
    gain: float | None = Field(None, ge=0.0, le=100.0)
    lead_ms: float | None = Field(None, ge=0.0, le=1000.0)
    window: int | None = Field(None, ge=1, le=101)
    learn_lag_ms: float | None = Field(None, ge=0.0, le=500.0)   # controllers.repetitive.learn_lag_ms
    period_source: Literal["reference", "estimated"] | None = None
    # the respiratory learner beside the cardiac one (period_source: estimated); None: the config's
    respiratory: bool | None = None


class IntegralSpec(StrictModel):
    """Integral action on the attitude error (``control.controllers.integral``).  ``None``: on
    exactly when repetitive control is off (the loop never combines them: under a learner its DC
    bin is the integral action, ρ(0) < 1 on the P loop, and the paper's figures grade P(D))."""

    enabled: bool | None = None


class FieldAlignmentSpec(StrictModel):
    field_mt: float = Field(3.0, gt=0.0, le=50.0)


class GainsSpec(StrictModel):
    """Attitude gains; ``kp_match_field_mt`` sets k_p = |m| ‖b‖ (stiffness of a field-alignment run)."""

    kp_nm_per_rad: float | None = Field(None, gt=0.0)
    kd_nms_per_rad: float | None = Field(None, ge=0.0)
    kp_match_field_mt: float | None = Field(None, gt=0.0)


class TorqueProfileSpec(StrictModel):
    """Open-loop body torque for ``controller: manual`` (β is driven by τ_x, α by τ_y)."""

    shape: Literal["step", "sine", "multisine"] = "step"
    axis: Literal["alpha", "beta"] = "beta"
    amplitude_nm: float = Field(1e-7, ge=-1e-4, le=1e-4)
    frequency_hz: float = Field(1.0, gt=0.0, le=20.0)
    t0_s: float = Field(0.5, ge=0.0)
    period_s: float = Field(10.0, gt=0.0)
    f_max_hz: float = Field(10.0, gt=0.0, le=50.0)
    seed: int = 0

    def torque_fn(self, dt_s: float):
        """t → (τx, τy) N m."""
        k = 1 if self.axis == "alpha" else 0
        sig = self.multisine(dt_s) if self.shape == "multisine" else None
        n = 0 if sig is None else sig.size

        def fn(t_s: float) -> np.ndarray:
            out = np.zeros(2)
            if t_s < self.t0_s:
                return out
            tt = t_s - self.t0_s
            if self.shape == "step":
                out[k] = self.amplitude_nm
            elif self.shape == "sine":
                out[k] = self.amplitude_nm * math.sin(2 * math.pi * self.frequency_hz * tt)
            else:
                out[k] = sig[round(tt / dt_s) % n]
            return out

        return fn


    def multisine(self, dt_s: float) -> np.ndarray:
        """One period of a random-phase multisine (RMS ``amplitude_nm``, all lines up to ``f_max_hz``)."""
        from control.sysid.multisine import SysidConfig, excited_lines, multisine_period

        cfg = SysidConfig(dt_s=dt_s, period_s=self.period_s, f_max_hz=min(self.f_max_hz, 0.45 / dt_s),
                          amplitude_nm=abs(self.amplitude_nm), seed=self.seed, realisations=2)
        lines = excited_lines(cfg)
        phases = np.random.default_rng(self.seed).uniform(0.0, 2 * np.pi, lines.size)
        return multisine_period(cfg.samples_per_period, lines, phases, abs(self.amplitude_nm))


class TrialSpec(StrictModel):
    """A scripted trial (docs/architecture.md §7.2; same schema on the CLI and over REST)."""

    name: str = Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.\-]+$")
    description: str = Field("", max_length=2000)
    environment: str | None = Field(None, max_length=40)  # twin.guidewire preset: air | water | vessel
    tip_distance_m: float | None = Field(None, gt=0.05, lt=1.0)
    tip_position_m: tuple[float, float, float] | None = None
    controller: Literal["attitude", "field_alignment", "manual"] = "attitude"
    allocation: Literal["constrained", "pinv", "clip"] = "constrained"
    current_limit_a: float = Field(45.0, gt=0.0, le=60.0)
    pose_rate_hz: float | None = Field(None, ge=1.0, le=200.0)
    pose_source: Literal["images", "twin_pose", "fluoroscopy"] | None = None
    reference: ReferenceSpec = ReferenceSpec()
    repetitive: RepetitiveSpec = RepetitiveSpec()
    field_alignment: FieldAlignmentSpec = FieldAlignmentSpec()
    gains: GainsSpec = GainsSpec()
    integral: IntegralSpec = IntegralSpec()
    torque_profile: TorqueProfileSpec | None = None
    estimator_model: Literal["constant_velocity", "constant_acceleration", "second_order"] | None = None
    # The batch twin's physiological disturbances (twin.physiology; None: the configuration's, off)
    physiology: PhysiologyConfig | None = None
    duration_s: float = Field(40.0, gt=0.0, le=3600.0)
    rmse_periods: int = Field(5, ge=1, le=1000)
    seed: int = Field(1, ge=0)
    realtime: bool = False

    @model_validator(mode="after")
    def _consistent(self) -> TrialSpec:
        if self.controller == "manual" and self.torque_profile is None:
            raise ValueError("controller: manual needs a torque_profile")
        if self.tip_distance_m is not None and self.tip_position_m is not None:
            raise ValueError("give tip_distance_m or tip_position_m, not both")
        if self.realtime:
            fixed = [k for k in LIVE_FIXED_FIELDS if getattr(self, k) is not None]
            if fixed:
                raise ValueError(f"a realtime trial runs on the live system as it is: remove {', '.join(fixed)} "
                                 "(they shape a batch twin only)")
            if self.repetitive.period_source is not None:
                raise ValueError("a realtime trial uses the live system's controllers.repetitive.period_source: "
                                 "remove repetitive.period_source")
        return self

    def integral_enabled(self) -> bool:
        """Integral action in this trial (``IntegralSpec``'s rule for ``None``)."""
        if self.integral.enabled is not None:
            return self.integral.enabled
        return not self.repetitive.enabled

    def tip_position_w(self) -> np.ndarray | None:
        if self.tip_position_m is not None:
            return np.array(self.tip_position_m, dtype=float)
        if self.tip_distance_m is not None:
            return np.array([0.0, 0.0, self.tip_distance_m])
        return None

    def config_overlay(self) -> dict[str, Any]:
        """What the spec changes in the system configuration of a batch run."""
        ov: dict[str, Any] = {
            "coils": {"current_limit_a": self.current_limit_a},
            "allocation": {"method": self.allocation},
            "controllers": {
                "repetitive": {k: ({"enabled": v} if k == "respiratory" else v)
                               for k, v in self.repetitive.model_dump().items() if v is not None},
                "field_alignment": {"field_mt": self.field_alignment.field_mt},
                "integral": {"enabled": self.integral_enabled()},
            },
            "loop": {"reference_period_s": self.reference.period_s()},
        }
        if self.pose_rate_hz is not None:
            ov["cameras"] = {"rate_hz": self.pose_rate_hz}
            if self.pose_source == "fluoroscopy":
                ov["fluoroscopy"] = {"frame_rate_hz": self.pose_rate_hz}
        if self.pose_source is not None:
            ov["loop"]["pose_source"] = self.pose_source
        if self.estimator_model is not None:
            ov["estimator"] = {"model": self.estimator_model}
        if self.physiology is not None:
            ov["twin"] = {"physiology": self.physiology.model_dump(mode="json")}
        att: dict[str, Any] = {}
        if self.gains.kp_nm_per_rad is not None:
            att["kp_nm_per_rad"] = self.gains.kp_nm_per_rad
        if self.gains.kd_nms_per_rad is not None:
            att["kd_nms_per_rad"] = self.gains.kd_nms_per_rad
        if att:
            ov["controllers"]["attitude"] = att
        return ov


def load_spec(path: str | Path) -> TrialSpec:
    """A trial spec from YAML or JSON."""
    import yaml

    data = yaml.safe_load(Path(path).read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a trial spec must be a mapping")
    return TrialSpec.model_validate(data)


class TrialDriver:
    """Drives the runtime for one trial (a :class:`~control.trial_hooks.TrialHooks`) and records
    one row per period."""

    def __init__(self, spec: TrialSpec, out_dir: Path | None = None, recorder=None) -> None:
        self.spec = spec
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.recorder = recorder
        self.rows: list[dict] = []
        self.state = "queued"
        self.progress = 0.0
        self.result: dict | None = None
        self.error: str | None = None
        self._torque = None
        self._dt_s: float | None = None
        self._t0 = 0.0

    # --- TrialHooks ---------------------------------------------------------------------------
    def overrides(self, cfg: Config) -> TrialOverrides:
        """What the trial sets for its duration (the live system keeps its own twin environment
        and placement: those shape a batch twin only)."""
        spec = self.spec
        dt = 1.0 / cfg.loop.rate_hz
        if spec.torque_profile is not None and dt != self._dt_s:
            self._torque, self._dt_s = spec.torque_profile.torque_fn(dt), dt
        kp = spec.gains.kp_nm_per_rad
        if spec.gains.kp_match_field_mt is not None:
            kp = cfg.tip.m_abs_am2 * spec.gains.kp_match_field_mt * 1e-3
        self.state = "running"
        return TrialOverrides(
            mode=spec.controller, allocation_method=spec.allocation, current_limit_a=spec.current_limit_a,
            kp_nm_per_rad=kp, kd_nms_per_rad=spec.gains.kd_nms_per_rad, repetitive_enabled=spec.repetitive.enabled,
            repetitive_gain=spec.repetitive.gain, field_t=spec.field_alignment.field_mt * 1e-3,
            reference_period_s=spec.reference.period_s(), integral_enabled=spec.integral_enabled())

    def reference_rad(self, elapsed_s: float) -> tuple[float, float]:
        return self.spec.reference.angles_rad(elapsed_s)

    def torque_body_nm(self, elapsed_s: float) -> np.ndarray | None:
        return None if self._torque is None else self._torque(elapsed_s)

    def finished(self, elapsed_s: float) -> bool:
        self.progress = min(1.0, elapsed_s / self.spec.duration_s)
        return self.state == "running" and elapsed_s >= self.spec.duration_s - 1e-9

    def record(self, frame: TelemetryFrame) -> None:
        if self.state != "running":
            return
        if not self.rows:
            self._t0 = frame.t_s
        self.rows.append(frame_to_row(frame, self._t0))
        if self.recorder is not None:
            self.recorder.write("/telemetry", encode_frame(frame))

    def status(self) -> TrialStatus:
        return TrialStatus(self.spec.name, round(self.progress, 4), self.state)

    def cancel(self) -> None:
        self.state = "cancelled"

    def fail(self, error: str) -> None:
        """The system left the running state (fault, e-stop): the data would be meaningless."""
        self.error = error
        self.state = "failed"

    def finish(self, overruns: int, loop_stats: dict | None = None) -> dict:
        self.state = "done"
        self.progress = 1.0
        stats = loop_stats if loop_stats is not None else {"overruns": overruns}
        self.result = {"metrics": compute_metrics(self.rows, self.spec, stats)}
        if self.out_dir is not None:
            self.result["paths"] = write_outputs(self.out_dir, self.spec, self.rows, self.result["metrics"])
        return self.result


def frame_to_row(frame: TelemetryFrame, t0_s: float) -> dict:
    """One timeseries row (TIMESERIES_COLUMNS) from a telemetry frame."""
    tip, cur, fld, tq, al, truth = frame.tip, frame.currents, frame.field, frame.torque, frame.allocation, frame.truth
    nan = float("nan")
    row = {
        "t_s": round(frame.t_s - t0_s, 5),
        "alpha_deg": tip.alpha_deg if tip.alpha_deg is not None else nan,
        "beta_deg": tip.beta_deg if tip.beta_deg is not None else nan,
        "alpha_ref_deg": frame.ref.alpha_deg,
        "beta_ref_deg": frame.ref.beta_deg,
        "residual_rel": tq.residual_rel,
        "clip_residual_rel": tq.clip_residual_rel,
        "constraint_active": int(al.active_constraint),
        "pinv_violation": int(al.pinv_violation),
        "pose_valid": int(tip.valid),
        "state": frame.state,
        "field_dipole_deg": fld.field_dipole_deg,
        "force_moment_ratio": tq.force_moment_ratio,
        "alpha_true_deg": truth.alpha_deg if truth is not None else nan,
        "beta_true_deg": truth.beta_deg if truth is not None else nan,
        "compute_ms": frame.timing.compute_ms,
        "tau_x_nm": tq.cmd_body_nm[0],
        "tau_y_nm": tq.cmd_body_nm[1],
        "disturbance_period_s": nan if frame.controller.disturbance_period_s is None
        else frame.controller.disturbance_period_s,
        "compensation_engaged": int(frame.controller.compensation_engaged),
        "respiratory_period_s": nan if frame.controller.respiratory_period_s is None
        else frame.controller.respiratory_period_s,
        "respiratory_engaged": int(frame.controller.respiratory_engaged),
        "cardiac_phase_true": nan if truth is None or truth.cardiac_phase is None else truth.cardiac_phase,
        "heart_period_true_s": nan if truth is None or truth.heart_period_s is None else truth.heart_period_s,
        "respiratory_phase_true": nan if truth is None or truth.respiratory_phase is None else truth.respiratory_phase,
    }
    for k in range(3):
        row[f"i{k}_a"] = cur.cmd_a[k]
        row[f"i{k}_meas_a"] = cur.meas_a[k]
        row[f"i{k}_pinv_a"] = cur.pinv_a[k]
    for k, ax in enumerate("xyz"):
        row[f"b_{ax}_t"] = fld.b_w_t[k]
    return row


def spec_config(spec: TrialSpec, overlays: list | None = None) -> Config:
    """The system configuration a batch run of ``spec`` uses (default ← overlays ← spec).

    With a pose slower than the loop (15 Hz cameras, fluoroscopy) the pose-loss limit is at least
    the pose's own age between frames plus one frame: one missed frame is tolerated, two are a pose
    loss (at 15 Hz one rejected frame leaves a 133 ms gap, past the default 100 ms)."""
    data = deep_merge(load_config_dict(overlays), spec.config_overlay())
    floor_ms = pose_loss_floor_ms(data)
    if floor_ms > 0.0:
        safety = data.setdefault("safety", {})
        safety["pose_loss_ms"] = max(float(safety.get("pose_loss_ms", SafetyConfig().pose_loss_ms)), floor_ms)
    return config_from_dict(data)



def run_trial(spec: TrialSpec, cfg_overlays: list | None = None, out_dir: Path | str | None = None,
              progress=None, cancel: threading.Event | None = None, cfg: Config | None = None,
              keep_rows: bool = False) -> dict:
    """Run a trial on a fresh batch twin (as fast as possible); returns its result (metrics, paths,
    ``timing_s``: wall time of start-up, the loop and the outputs, and with ``keep_rows`` the
    per-period rows)."""
    import time

    from control.foxglove_messages import SceneStatic
    from control.recording import McapRecorder
    from control.runners import BatchRunner
    from control.runtime import build_runtime

    t0 = time.perf_counter()
    if cfg is None:
        cfg = spec_config(spec, cfg_overlays)
    rt = build_runtime(cfg, seed=spec.seed, realtime=False, preset=spec.environment)
    p_w = spec.tip_position_w()
    if p_w is not None:
        rt.backend.twin.place_tip(p_w)
    recorder = None
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        # Foxglove channels at 10 Hz beside every JSON frame: the 3D and plot panels open the trial.
        recorder = McapRecorder(out_dir / "recording.mcap", foxglove=SceneStatic.from_config(cfg), foxglove_hz=10.0)
        recorder.write("/events", {"kind": "trial_start", "message": spec.name,
                                   "data": json.loads(spec.model_dump_json())})
    driver = TrialDriver(spec, None, recorder)
    timing = {"start_up": 0.0, "loop": 0.0, "outputs": 0.0}
    try:
        rt.start_trial(driver)
        runner = BatchRunner(rt)
        # settle one period for the first pose, then the trial's duration
        n = round(spec.duration_s / rt.period_s) + 2
        t1 = time.perf_counter()
        timing["start_up"] = t1 - t0
        runner.run(n, progress=progress, cancel=cancel)
        timing["loop"] = time.perf_counter() - t1
        if cancel is not None and cancel.is_set() and driver.state == "running":
            rt.cancel_trial()
            raise TrialCancelled(spec.name)
        if driver.state == "running":
            driver.finish(rt.overruns, runner.stats())
            rt.end_trial()
        driver.result["metrics"]["loop"] = runner.stats()
    finally:
        if recorder is not None:
            recorder.write("/events", {"kind": "trial_end", "message": driver.state, "data": {}})
            recorder.close()
        rt.close()
    if out_dir is not None:
        driver.result["paths"] = write_outputs(out_dir, spec, driver.rows, driver.result["metrics"])
    # metrics, the recording closed, files and figure written
    timing["outputs"] = time.perf_counter() - t0 - timing["start_up"] - timing["loop"]
    driver.result["timing_s"] = {k: round(v, 4) for k, v in timing.items()}
    if keep_rows:
        driver.result["rows"] = driver.rows
    return driver.result


class _SysidHooks(HookDefaults):
    """Open-loop torque sequences about one axis on the manual controller, for ever."""

    def __init__(self, axis: str) -> None:
        self.k_axis = 1 if axis == "alpha" else 0
        self.u = np.zeros(1)
        self.k = 0

    def overrides(self, cfg: Config) -> TrialOverrides:
        return TrialOverrides(mode="manual")

    def torque_body_nm(self, elapsed_s: float) -> np.ndarray:
        out = np.zeros(2)
        out[self.k_axis] = self.u[self.k] if self.k < self.u.size else 0.0
        return out

    def status(self) -> TrialStatus:
        return TrialStatus("sysid", 0.0, "running")


def make_sysid_plant(cfg: Config, env: str, axis: str, seed: int = 0, distance_m: float = 0.30):
    """A torque → angle plant on the batch twin for ``control.sysid``: ``apply_torque(u)``
    applies the torque sequence (N m, one sample per control period) about ``axis`` as the
    manual body-torque command through the normal allocation path and returns the MEASURED tip
    angle (rad; the newest tracked measurement at each period, not the Kalman estimate, so the
    identified delay includes the measurement chain).  State carries over between calls."""
    from control.runners import BatchRunner
    from control.runtime import build_runtime

    cfg = config_from_dict(deep_merge(cfg.model_dump(mode="json"), {"loop": {"pose_source": "twin_pose"}}))
    rt = build_runtime(cfg, seed=seed, realtime=False, preset=env)
    rt.backend.twin.place_tip(np.array([0.0, 0.0, distance_m]))
    hooks = _SysidHooks(axis)
    rt.start_trial(hooks)
    # settle: let the first pose arrive and the estimator initialise
    BatchRunner(rt).run(20)

    def apply_torque(u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        y = np.empty(u.size)
        hooks.u = u
        for k in range(u.size):
            hooks.k = k
            rt.clock.sleep_until(rt.clock.now() + rt.period_s)
            frame = rt.step()
            if frame.state != "running":
                raise RuntimeError(f"sysid plant left the running state: {frame.state} {frame.faults}")
            y[k] = math.radians(frame.tip.meas_alpha_deg if axis == "alpha" else frame.tip.meas_beta_deg)
        return y

    return apply_torque


__all__ = [
    "LIVE_FIXED_FIELDS", "TIMESERIES_COLUMNS", "TrialCancelled", "TrialDriver", "TrialSpec", "compute_metrics",
    "frame_to_row", "load_spec", "make_sysid_plant", "run_trial", "spec_config", "write_outputs",
]
