"""The 100 Hz control loop: one ``step()`` pipeline, a real-time runner and a batch runner.

Every period (docs/architecture.md §1): read devices → track (newest pose) → estimate (delay-aware Kalman)
→ control (active mode) → allocate (Λ(n, p) = J M A, constrained) → safety (supervisor) →
write (coils, advancer) → one telemetry frame (docs/architecture.md §7.4).  Sections are timed by name.

The same ``Runtime.step`` serves the real-time runner (monotonic clock, no drift, overruns
counted, never bursts to catch up) and the batch runner (the twin's simulated clock, as fast as
possible).  Commands (``control.messages``) arrive through the thread-safe ``submit`` and are
applied at the start of the next period; only the owner of the currents (operator or trial) may
drive them.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ValidationError

from control.allocation import QpAllocator, allocate, allocate_field
from control.backend import Backend, build_backend
from control.config import Config, LoopConfig
from control.controllers.attitude import ReducedAttitudeController
from control.controllers.base import ControlOutput, ControlState
from control.controllers.field_alignment import FieldAlignmentController
from control.controllers.manual import ManualTorqueController, limit_radial
from control.controllers.repetitive import RepetitiveController
from control.estimation import DelayAwareKalman, omega_body_from_rates
from control.frames import RigidTransform, angles_from_n, body_rotation, cross3, n_from_angles, rotation_angle_deg
from control.magnetics import MpemModel, load_mpem
from control.magnetics.wrench import allocation_from_actuation, effective_torque
from control.messages import (
    ClaimCommand,
    EstopCommand,
    ModeCommand,
    OperatorCommand,
    RepetitiveCommand,
    ResetCommand,
    SetpointCommand,
    parse_command,
)
from control.pose_source import PoseMeasurement
from control.safety import Supervisor
from control.schema import format_validation_error

SECTIONS = ("read", "track", "estimate", "control", "allocate", "safety", "write", "telemetry")


@dataclass
class OperatorState:
    seq: int = 0
    enable: bool = False
    tau_body_nm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    advancer_mm_s: float = 0.0
    field_t: float | None = None
    t_received_s: float = -math.inf


@dataclass
class CycleTimer:
    """Named section timing of one period (µs), LeRobot-style."""

    marks: dict[str, float] = field(default_factory=dict)
    _t: float = 0.0

    def start(self) -> None:
        self.marks.clear()
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.marks[name] = (now - self._t) * 1e6
        self._t = now

    @property
    def total_us(self) -> float:
        return float(sum(self.marks.values()))


class Runtime:
    """One control period per ``step()``; see the module docstring."""

    def __init__(self, cfg: Config, backend: Backend, model: MpemModel) -> None:
        self.cfg = cfg
        self.backend = backend
        self.clock = backend.clock
        self.model = model
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.limit_a = cfg.coils.current_limit_a
        co = cfg.coils
        self.supervisor = Supervisor(cfg.safety, co.n_coils, self.limit_a, co.slew_limit_a_per_s, self.period_s,
                                     co.resistance_ohm, co.inductance_h, co.bus_voltage_v, co.voltage_headroom)
        self.m_abs = cfg.tip.m_abs_am2
        self.lever_m = cfg.tip.lever_m
        self._w2m: RigidTransform = cfg.mpem_to_world.inverse()
        self.qp = QpAllocator(cfg.coils.n_coils)
        ccfg = cfg.controllers
        self.manual = ManualTorqueController(ccfg.manual.max_torque_nm)
        self.attitude = ReducedAttitudeController(ccfg.attitude.kp_nm_per_rad, ccfg.attitude.kd_nms_per_rad)
        self.repetitive_enabled = ccfg.repetitive.enabled
        self.reference_period_s = cfg.loop.reference_period_s
        self.repetitive = RepetitiveController(self.attitude, self.reference_period_s, self.period_s,
                                               ccfg.repetitive.gain, ccfg.repetitive.lead_ms * 1e-3,
                                               ccfg.repetitive.window)
        self.field_alignment = FieldAlignmentController(
            ccfg.field_alignment.field_mt * 1e-3, self.m_abs, self.reference_period_s, self.period_s,
            ccfg.repetitive.gain if ccfg.repetitive.enabled else 0.0, ccfg.repetitive.lead_ms * 1e-3,
            ccfg.repetitive.window)
        self.estimator = DelayAwareKalman.from_config(cfg.estimator)
        self.allocation_method = cfg.allocation.method
        self.epsilon = cfg.allocation.epsilon
        # Command state.
        self.mode = "idle"
        self.owner: str | None = None
        self.operator = OperatorState()
        self.alpha_ref = 0.0
        self.beta_ref = 0.0
        self.reference_fn = None  # optional callable t -> (alpha_ref, beta_ref), set by a trial
        self.torque_profile_fn = None  # optional callable t -> tau_body_nm (2,), manual trials
        self._inbox: deque = deque()
        self._lock = threading.Lock()
        self.events: deque = deque(maxlen=256)
        # Pose state.
        self.last_meas: PoseMeasurement | None = None
        self.last_valid: PoseMeasurement | None = None
        self.last_valid_capture_s = -math.inf
        self.r_wh: np.ndarray = cfg.world_from_holder.rotation
        # Loop state.
        self.seq = 0
        self.t_prev: float | None = None
        self.overruns = 0
        self.timer = CycleTimer()
        self.last_frame: dict | None = None
        self.trial = None
        self._advancer_cmd = 0.0
        self._currents_cmd = np.zeros(cfg.coils.n_coils)
        self._meas_angles = (0.0, 0.0)
        self._driving_since: float | None = None
        self._rejected = 0
        self._tau_body_prev = np.zeros(2)
        self._claim_changed = False
        self._t_first: float | None = None
        self.last_trial = None

    # --- commands ---------------------------------------------------------------------------
    def submit(self, cmd: dict | BaseModel, source: str = "operator") -> dict:
        """Validate and queue a command (thread-safe).  Returns ``{ok, error, seq}``."""
        try:
            msg = cmd if isinstance(cmd, BaseModel) else parse_command(cmd)
        except ValidationError as exc:
            return {"ok": False, "error": f"invalid command: {format_validation_error(exc)}", "seq": None}
        seq = getattr(msg, "seq", None)
        err = self._check_permission(msg, source)
        if err:
            return {"ok": False, "error": err, "seq": seq}
        t = self.clock.now()
        with self._lock:
            if isinstance(msg, ClaimCommand):
                # Ownership takes effect at once, so the new owner's next command is accepted;
                # its side effects (operator state cleared, mode idle) follow at the next period.
                self._claim_changed = self._claim_changed or msg.owner != self.owner
                self.owner = msg.owner
            self._inbox.append((msg, source, t))
        return {"ok": True, "error": None, "seq": seq}

    def _check_permission(self, msg: BaseModel, source: str) -> str | None:
        if isinstance(msg, EstopCommand):
            return None  # stopping is always allowed
        if isinstance(msg, ClaimCommand):
            return None if source in ("server", "trial", "cli") else "only the server assigns the owner"
        if self.owner is None:
            return "no command source owns the currents: claim the operator role first"
        if source != self.owner:
            return f"the currents are owned by {self.owner!r}, not {source!r}"
        if isinstance(msg, ModeCommand) and self.supervisor.latched and msg.mode != "idle":
            return f"cannot change mode while in {self.state()}: reset first"
        return None

    def _apply(self, msg: BaseModel, source: str, t_rx: float) -> None:
        if isinstance(msg, EstopCommand):
            self.supervisor.estop(msg.reason, t_rx)
            self._event("estop", msg.reason)
        elif isinstance(msg, ResetCommand):
            cleared = self.supervisor.reset()
            self.set_mode("idle")
            self._event("reset", f"cleared {cleared}")
        elif isinstance(msg, ClaimCommand):
            if self._claim_changed:
                self._claim_changed = False
                self.operator = OperatorState()
                self.set_mode("idle")
                self._event("claim", f"owner {msg.owner}")
        elif isinstance(msg, ModeCommand):
            self.set_mode(msg.mode)
        elif isinstance(msg, SetpointCommand):
            self.set_reference(math.radians(msg.alpha_deg), math.radians(msg.beta_deg))
        elif isinstance(msg, RepetitiveCommand):
            self.repetitive_enabled = msg.enabled
            self.repetitive.reset()
            self._event("repetitive", "on" if msg.enabled else "off")
        elif isinstance(msg, OperatorCommand):
            op = self.operator
            op.seq, op.enable, op.t_received_s = msg.seq, msg.enable, t_rx
            if msg.torque_body_nm is not None:
                tau = np.array(msg.torque_body_nm, dtype=float)
            elif msg.torque_norm is not None:
                tau = np.array(msg.torque_norm, dtype=float) * self.manual.max_torque_nm
            else:
                tau = np.zeros(2)
            op.tau_body_nm = limit_radial(tau, self.manual.max_torque_nm)
            op.advancer_mm_s = msg.advancer_mm_s
            if msg.field_mt is not None:
                op.field_t = msg.field_mt * 1e-3
                self.field_alignment.field_t = op.field_t

    def set_mode(self, mode: str) -> None:
        if mode != self.mode:
            self._event("mode", f"{self.mode} -> {mode}")
        self.mode = mode
        for c in (self.manual, self.attitude, self.repetitive, self.field_alignment):
            c.reset()

    def set_reference(self, alpha_ref_rad: float, beta_ref_rad: float) -> None:
        """A new setpoint: the repetitive memories are reset (paper: reset on reference change)."""
        self.alpha_ref, self.beta_ref = alpha_ref_rad, beta_ref_rad
        self.repetitive.reset()
        self.field_alignment.reset()

    def _event(self, code: str, message: str) -> None:
        self.events.append({"t": round(self.clock.now(), 4), "code": code, "message": message})

    # --- state ------------------------------------------------------------------------------
    def state(self) -> str:
        sup = self.supervisor
        if sup.estopped:
            return "estop"
        if sup.faults:
            return "fault"
        if self.mode == "idle" or self.owner is None:
            return "idle"
        if self.owner == "operator":
            age = self.clock.now() - self.operator.t_received_s
            if not sup.deadman_ok(self.operator.enable, age):
                return "hold"
        return "running"

    # --- the period -------------------------------------------------------------------------
    def step(self) -> dict:
        """Run one control period and return its telemetry frame."""
        tm = self.timer
        tm.start()
        t = self.clock.now()
        gap = 0.0 if self.t_prev is None else t - self.t_prev
        self.t_prev = t
        with self._lock:
            inbox = list(self._inbox)
            self._inbox.clear()
        for msg, source, t_rx in inbox:
            self._apply(msg, source, t_rx)
        if self.trial is not None:
            self.trial.before_step(self, t)
        sup = self.supervisor
        if self._t_first is None:
            self._t_first = t
        # Start-up: while idle during the first arm_delay_s, slow first periods (imports, first
        # renders, caches) and the amplifier watchdog they trip are not faults; nothing is driven.
        arming = self.mode == "idle" and t - self._t_first < self.cfg.safety.arm_delay_s
        if not arming:
            sup.note_period(gap > 1.5 * self.period_s, gap, t)

        # read
        coil = self.backend.coils.read(t)
        if not arming:
            sup.check_amplifiers(coil.status.ok, coil.status.message, coil.coil_faults, t)
        sup.note_measured(coil.measured_a, t)
        sup.check_current_tracking(coil.measured_a, t)
        adv = self.backend.advancer.read(t)
        tm.lap("read")

        # track
        meas = self.backend.pose.poll(t)
        if meas is not None and meas.valid:
            meas = self._gate(meas)
        if meas is not None:
            self.last_meas = meas
            if meas.world_from_holder is not None:
                self.r_wh = meas.world_from_holder.rotation
            if meas.valid:
                self.last_valid = meas
                self.last_valid_capture_s = meas.t_capture_s
        tm.lap("track")

        # estimate
        est = self.estimator
        if meas is not None and meas.valid:
            a_m, b_m = angles_from_n(meas.n_w, self.r_wh)
            self._meas_angles = (a_m, b_m)
            est.update(a_m, b_m, meas.t_capture_s)
        if est.initialized:
            # input since the previous period: (τ_α, τ_β) = (τ_By, τ_Bx), used by the second-order model
            est.predict_to(t, u=np.array([self._tau_body_prev[1], self._tau_body_prev[0]]))
            alpha, beta, alpha_rate, beta_rate = est.estimate(t)
        else:
            alpha = beta = alpha_rate = beta_rate = 0.0
        pose_age = t - self.last_valid_capture_s
        have_pose = self.last_valid is not None and est.initialized
        n_w = n_from_angles(alpha, beta, self.r_wh) if have_pose else np.array([0.0, 0.0, 1.0])
        p_w = self.last_valid.p_w_m if self.last_valid is not None else np.zeros(3)
        tm.lap("estimate")

        # control
        state = self.state()
        driving = state == "running" and self.mode != "idle"
        if not driving:
            self._driving_since = None
        elif self._driving_since is None:
            self._driving_since = t
        # Pose loss counts from the newer of the last valid capture and the start of driving.
        since = self.last_valid_capture_s if self._driving_since is None else max(self.last_valid_capture_s,
                                                                                   self._driving_since)
        sup.check_pose(t - since, driving, t)
        state = self.state()
        driving = state == "running" and self.mode != "idle"
        pose_fresh = have_pose and pose_age <= self.cfg.safety.pose_loss_ms * 1e-3
        if self.reference_fn is not None:
            self.alpha_ref, self.beta_ref = self.reference_fn(t)
        out: ControlOutput | None = None
        if driving and pose_fresh:
            cs = ControlState(
                t_s=t, alpha_rad=alpha, beta_rad=beta, alpha_rate_rad_s=alpha_rate, beta_rate_rad_s=beta_rate,
                n_w=n_w, omega_body_rad_s=omega_body_from_rates(alpha, beta, alpha_rate, beta_rate, self.r_wh),
                r_wh=self.r_wh, p_w_m=p_w, alpha_ref_rad=self.alpha_ref, beta_ref_rad=self.beta_ref,
                pose_valid=bool(meas is not None and meas.valid) or pose_age < 2 * self.period_s,
            )
            out = self._control(cs)
        tm.lap("control")

        # allocate (in the model's MPEM frame)
        r_wb = body_rotation(alpha, beta, self.r_wh)
        tau_body = np.zeros(2) if out is None or out.tau_body_nm is None else out.tau_body_nm
        tau_w = r_wb @ np.array([tau_body[0], tau_body[1], 0.0])
        self._tau_body_prev = tau_body
        alloc = None
        lam = None
        a_mat = None
        if have_pose:
            p_m = self._w2m.apply(p_w)
            a_mat = self.model.actuation_matrix(p_m)
            n_m = self._w2m.apply_vector(n_w)
            lam = allocation_from_actuation(a_mat, n_m, self.m_abs, self.lever_m)
            if out is not None and out.b_sp_w_t is not None:
                alloc = allocate_field(a_mat[:3], self._w2m.apply_vector(out.b_sp_w_t), sup.limit_a().min())
            else:
                alloc = allocate(lam, self._w2m.apply_vector(tau_w), float(sup.limit_a().min()),
                                 method=self.allocation_method, eps=self.epsilon, solver=self.qp)
        wanted = alloc.currents_a if (alloc is not None and out is not None) else np.zeros(self.cfg.coils.n_coils)
        tm.lap("allocate")

        # safety
        currents = sup.filter_currents(wanted, t)
        adv_cmd = 0.0
        if self.owner == "operator" and state in ("running",) and self.mode != "idle":
            adv_cmd = self.operator.advancer_mm_s
        elif self.owner == "operator" and state == "idle" and self.mode == "idle":
            adv_cmd = 0.0
        tm.lap("safety")

        # write
        wrote = self.backend.coils.write(currents, t)
        self._currents_cmd = wrote.applied_a
        self._advancer_cmd = self.backend.advancer.write(adv_cmd, t)
        tm.lap("write")

        frame = self._frame(t, state, meas, alpha, beta, n_w, p_w, pose_age, have_pose, coil, adv, alloc, lam,
                            a_mat, tau_body, tau_w, out)
        if self.trial is not None:
            self.trial.after_step(self, frame)
        tm.lap("telemetry")
        frame["timing"]["compute_ms"] = round(tm.total_us * 1e-3, 4)
        frame["timing"]["sections_us"] = {k: round(v, 1) for k, v in tm.marks.items()}
        self.seq += 1
        self.last_frame = frame
        return frame

    def _gate(self, meas: PoseMeasurement) -> PoseMeasurement:
        """Reject a pose that jumps further than the tip can move since the last valid one
        (outliers: bubbles, refraction, a wrong blob).  After ``jump_reset_frames`` consecutive
        rejections the new pose is accepted (the tip really is there)."""
        last = self.last_valid
        if last is None:
            return meas
        trk = self.cfg.tracking
        dt = max(meas.t_capture_s - last.t_capture_s, 0.0)
        jump = float(np.linalg.norm(meas.p_w_m - last.p_w_m))
        if jump <= trk.max_jump_m + trk.max_speed_m_s * dt:
            self._rejected = 0
            return meas
        self._rejected += 1
        if self._rejected >= trk.jump_reset_frames:
            self._rejected = 0
            self._event("pose_reacquired", f"accepted a {jump * 1e3:.1f} mm jump after repeated rejections")
            return meas
        return PoseMeasurement(meas.p_w_m, meas.n_w, meas.t_capture_s, False,
                               f"jump too large ({jump * 1e3:.1f} mm)", meas.reprojection_px, meas.world_from_holder)

    def _control(self, cs: ControlState) -> ControlOutput:
        if self.mode == "manual":
            if self.torque_profile_fn is not None:
                self.manual.set_command(limit_radial(self.torque_profile_fn(cs.t_s), self.manual.max_torque_nm))
            else:
                self.manual.set_command(self.operator.tau_body_nm)
            return self.manual.step(cs, self.period_s)
        if self.mode == "attitude":
            ctl = self.repetitive if self.repetitive_enabled else self.attitude
            return ctl.step(cs, self.period_s)
        if self.mode == "field_alignment":
            return self.field_alignment.step(cs, self.period_s)
        raise ValueError(f"no controller for mode {self.mode!r}")

    def _frame(self, t, state, meas, alpha, beta, n_w, p_w, pose_age, have_pose, coil, adv, alloc, lam, a_mat,
               tau_body, tau_w, out) -> dict:
        i_cmd = self._currents_cmd
        b_w = np.zeros(3)
        g5 = np.zeros(5)
        residual = 0.0
        clip_residual = 0.0
        force_ratio = 0.0
        i_pinv = np.zeros_like(i_cmd)
        if a_mat is not None:
            m2w = self.cfg.mpem_to_world
            b_m = a_mat[:3] @ i_cmd
            b_w = m2w.apply_vector(b_m)
            g5 = a_mat[3:] @ i_cmd  # MPEM frame gradient 5-vector
            if alloc is not None:
                i_pinv = alloc.currents_pinv_a
                residual = alloc.residual_rel
            tau_m = self._w2m.apply_vector(tau_w)
            tn = float(np.linalg.norm(tau_m))
            if tn > 0 and lam is not None:
                i_clip = np.clip(i_pinv, -self.limit_a, self.limit_a)
                clip_residual = float(np.linalg.norm(lam @ i_clip - tau_m) / tn)
                n_m = self._w2m.apply_vector(n_w)
                tau_c, _tau_mag, f = effective_torque(n_m, self.m_abs, self.lever_m, b_m, g5)
                tc = float(np.linalg.norm(tau_c))
                force_ratio = float(np.linalg.norm(self.lever_m * cross3(n_m, f)) / tc) if tc > 0 else 0.0
        field_dipole_deg = rotation_angle_deg(b_w, n_w) if np.linalg.norm(b_w) > 0 and have_pose else 0.0
        twin = self.backend.twin
        truth = None
        if twin is not None:
            tp, tn_ = twin.true_tip_pose_w()
            ta, tb = angles_from_n(tn_, self.cfg.world_from_holder.rotation)
            truth = {"p": _r(tp, 6), "n": _r(tn_, 6), "alpha_deg": round(math.degrees(ta), 5),
                     "beta_deg": round(math.degrees(tb), 5)}
        info = {} if out is None else {k: _jsonable(v) for k, v in out.info.items()}
        frame = {
            "seq": self.seq,
            "t": round(t, 5),
            "state": state,
            "mode": self.mode,
            "owner": self.owner,
            "faults": self.supervisor.fault_list(),
            "hold_reason": self.supervisor.hold_reason if state == "hold" else "",
            "tip": {
                "p": _r(p_w, 6), "n": _r(n_w, 6),
                "alpha_deg": round(math.degrees(alpha), 4) if have_pose else None,
                "beta_deg": round(math.degrees(beta), 4) if have_pose else None,
                # the pose in use is a valid measurement no older than the pose-loss limit
                "valid": bool(have_pose and pose_age <= self.cfg.safety.pose_loss_ms * 1e-3
                              and (meas is None or meas.valid)),
                "age_ms": round(pose_age * 1e3, 2) if math.isfinite(pose_age) else None,
                "reason": "" if meas is None or meas.valid else meas.reason,
                "reprojection_px": round(float(meas.reprojection_px), 3) if meas is not None else None,
                "meas_alpha_deg": round(math.degrees(self._meas_angles[0]), 5),
                "meas_beta_deg": round(math.degrees(self._meas_angles[1]), 5),
                "meas_t": round(self.last_valid_capture_s, 5) if math.isfinite(self.last_valid_capture_s) else None,
            },
            "ref": {"alpha_deg": round(math.degrees(self.alpha_ref), 4),
                    "beta_deg": round(math.degrees(self.beta_ref), 4)},
            "currents": {
                "cmd": _r(i_cmd, 4), "meas": _r(coil.measured_a, 4), "pinv": _r(i_pinv, 4),
                "limit": round(float(self.supervisor.limit_a().min()), 3),
            },
            "field": {"b": _r(b_w, 9), "g": _r(g5, 9), "field_dipole_deg": round(field_dipole_deg, 3)},
            "torque": {
                "cmd_body_nm": _r(tau_body, 12), "residual_rel": float(f"{residual:.3e}"),
                "clip_residual_rel": float(f"{clip_residual:.3e}"), "force_moment_ratio": round(force_ratio, 5),
            },
            "allocation": {
                "method": alloc.method if alloc is not None else "none",
                "active_constraint": bool(alloc.active_constraint) if alloc is not None and out is not None else False,
                "pinv_violation": bool(alloc.pinv_violation) if alloc is not None and out is not None else False,
                "solve_us": round(float(alloc.solve_us), 1) if alloc is not None else 0.0,
            },
            "advancer": {"speed_mm_s": round(float(adv.speed_mm_s), 3),
                         "insertion_mm": round(float(adv.insertion_mm), 3),
                         "cmd_mm_s": round(float(self._advancer_cmd), 3)},
            "thermal": {"i2t_frac": _r(self.supervisor.theta, 4)},
            "timing": {"period_ms": round(self.period_s * 1e3, 3), "compute_ms": 0.0, "overruns": self.overruns},
            "operator": {
                "seq": self.operator.seq, "enable": self.operator.enable,
                "cmd_age_ms": round((t - self.operator.t_received_s) * 1e3, 1)
                if math.isfinite(self.operator.t_received_s) else None,
            },
            "controller": {**info, "repetitive_enabled": self.repetitive_enabled,
                           "field_mt": round(self.field_alignment.field_t * 1e3, 4),
                           "kp_nm_per_rad": self.attitude.kp_nm_per_rad},
            "trial": self.trial.status() if self.trial is not None else None,
            "truth": truth,
            "events": list(self.events)[-5:],
        }
        return frame

    # --- trials -----------------------------------------------------------------------------
    def start_trial(self, driver) -> None:
        """Run a trial driver inside this loop (owner 'trial'); refused while an operator owns it."""
        if self.owner == "operator":
            raise ValueError("an operator holds the system: release it before starting a trial")
        if self.supervisor.latched:
            raise ValueError(f"system is in {self.state()}: reset first")
        self.owner = "trial"
        self.trial = driver
        self.last_trial = driver
        driver.attach(self)

    def trial_result(self) -> dict | None:
        """The last trial's state, result (metrics, paths) and error, or None if none ran."""
        d = self.last_trial
        if d is None:
            return None
        return {"name": d.spec.name, "state": d.state, "result": d.result, "error": d.error}

    def cancel_trial(self) -> None:
        if self.trial is not None:
            self.trial.cancel(self)

    def end_trial(self) -> None:
        self.trial = None
        self.reference_fn = None
        self.torque_profile_fn = None
        self.owner = None
        self.set_mode("idle")

    def close(self) -> None:
        try:
            self.backend.coils.write(np.zeros(self.cfg.coils.n_coils), self.clock.now())
        finally:
            self.backend.close()


def _r(v, nd: int) -> list[float]:
    return [round(float(x), nd) for x in np.asarray(v).ravel()]


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return [float(x) for x in v.ravel()]
    if isinstance(v, (np.floating, np.integer)):
        return float(v)
    return v


# --- runners ------------------------------------------------------------------------------------


class RealTimeRunner:
    """Runs ``runtime.step`` every period on the runtime's (monotonic) clock.

    Deadlines are ``t0 + k T`` (no drift); a period that starts late counts as an overrun and
    missed periods are skipped (never burst to catch up).  ``stats()`` gives period-error and
    compute-time percentiles over a sliding window.
    """

    def __init__(self, runtime: Runtime, on_frame=None, window: int = 6000) -> None:
        self.rt = runtime
        self.on_frame = on_frame
        self.period_errors_ms: deque = deque(maxlen=window)
        self.compute_ms: deque = deque(maxlen=window)
        self.periods = 0
        self.skipped = 0

    def run(self, stop: threading.Event, max_periods: int | None = None) -> None:
        rt, clock, T = self.rt, self.rt.clock, self.rt.period_s
        t0 = clock.now()
        k = 0
        while not stop.is_set() and (max_periods is None or self.periods < max_periods):
            deadline = t0 + k * T
            clock.sleep_until(deadline)
            start = clock.now()
            frame = rt.step()
            end = clock.now()
            self.periods += 1
            self.period_errors_ms.append((start - deadline) * 1e3)
            self.compute_ms.append((end - start) * 1e3)
            k += 1
            if end > t0 + k * T:
                rt.overruns += 1
                k_next = math.ceil((end - t0) / T)
                self.skipped += k_next - k
                k = k_next
            if self.on_frame is not None:
                self.on_frame(frame)

    def stats(self) -> dict:
        return loop_stats(self.period_errors_ms, self.compute_ms, self.rt.overruns, self.periods, self.skipped)


class BatchRunner:
    """Runs the same step on the simulated clock: period k at exactly k T, as fast as possible."""

    def __init__(self, runtime: Runtime) -> None:
        self.rt = runtime
        self.compute_ms: list[float] = []

    def run(self, n_periods: int, on_frame=None, progress=None, cancel: threading.Event | None = None) -> None:
        rt, clock, T = self.rt, self.rt.clock, self.rt.period_s
        t0 = clock.now()
        every = max(1, n_periods // 100)
        for k in range(n_periods):
            if cancel is not None and cancel.is_set():
                break
            clock.sleep_until(t0 + k * T)
            w0 = time.perf_counter()
            frame = rt.step()
            self.compute_ms.append((time.perf_counter() - w0) * 1e3)
            if on_frame is not None:
                on_frame(frame)
            if progress is not None and (k % every == 0 or k == n_periods - 1):
                progress((k + 1) / n_periods)

    def stats(self) -> dict:
        return loop_stats([0.0] * len(self.compute_ms), self.compute_ms, self.rt.overruns, len(self.compute_ms), 0)


def loop_stats(period_errors_ms, compute_ms, overruns: int, periods: int, skipped: int) -> dict:
    pe = np.asarray(period_errors_ms, dtype=float)
    cm = np.asarray(compute_ms, dtype=float)

    def pct(a: np.ndarray, q: float) -> float:
        return round(float(np.percentile(a, q)), 4) if a.size else 0.0

    return {
        "periods": periods,
        "overruns": overruns,
        "skipped_periods": skipped,
        "period_error_ms": {"p50": pct(pe, 50), "p99": pct(pe, 99), "max": pct(pe, 100)},
        "compute_ms": {"p50": pct(cm, 50), "p99": pct(cm, 99), "max": pct(cm, 100)},
    }


# --- construction -------------------------------------------------------------------------------


def build_runtime(cfg: Config, *, seed: int = 0, realtime: bool, preset: str | None = None) -> Runtime:
    """A runtime on the configured backend, allocating with ``cfg.magnetics.model_file``."""
    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    backend = build_backend(cfg, seed=seed, realtime=realtime, preset=preset)
    return Runtime(cfg, backend, model)


__all__ = [
    "SECTIONS",
    "Backend",
    "BatchRunner",
    "LoopConfig",
    "RealTimeRunner",
    "Runtime",
    "build_backend",
    "build_runtime",
    "loop_stats",
]
