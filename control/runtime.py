"""The 100 Hz control loop: one ``step()`` per period, read as its block diagram.

Every period (docs/architecture.md §1): read (commands, devices) → track (newest pose, jump
gate) → estimate (delay-aware Kalman) → control (state decided once; active mode) → allocate
(Λ(n, p) = J M A, constrained) → safety (every supervisor check, then the current filter) →
write (coils, advancer) → telemetry (one :class:`~control.telemetry.TelemetryFrame`,
docs/architecture.md §7.4).  Each section is one method returning a small frozen dataclass,
timed by name (:class:`~control.cycle_timer.CycleTimer`).

The same ``step`` serves the real-time and the batch runner (``control.runners``).  Commands
arrive through the thread-safe ``submit`` and apply at the start of the next period; only the
owner of the currents may drive them, and the owner changes only through ``claim``.  Trials
drive the runtime through :class:`~control.trial_hooks.TrialHooks`.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from control.actuation_cache import ActuationCache
from control.allocation import QpAllocator, allocate, allocate_field, body_torque_m
from control.backend import Backend, build_backend
from control.commands import CommandInbox, GainsCommand, RevertGainsCommand
from control.config import Config
from control.controller_bank import ControllerBank, Gains
from control.controllers.base import ControlState
from control.controllers.manual import limit_radial
from control.controllers.resolve import resolve_design
from control.cycle_timer import CycleTimer
from control.estimation import DelayAwareKalman, omega_body_from_rates
from control.frames import angles_from_n, n_from_angles
from control.loop_state import (
    ActiveTrial,
    Allocation,
    Control,
    Estimate,
    LoopState,
    OperatorState,
    Reading,
    Safety,
    Track,
    Written,
)
from control.magnetics import MpemModel, load_mpem
from control.magnetics.wrench import allocation_from_actuation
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
from control.pose_track import PoseTrack
from control.runtime_frame import build_frame_body, headroom_due
from control.safety import Supervisor
from control.schema import format_validation_error
from control.telemetry import TelemetryFrame, TimingTelemetry
from control.trial_hooks import TrialHooks, TrialOverrides

SECTIONS = ("read", "track", "estimate", "control", "allocate", "safety", "write", "telemetry")
_E_Z = np.array([0.0, 0.0, 1.0])


class Runtime:
    """One control period per ``step()``; see the module docstring."""

    def __init__(self, cfg: Config, backend: Backend, model: MpemModel) -> None:
        # gains the config leaves null: designed from the run's identified plant (docs/architecture.md §2)
        preset = getattr(getattr(backend, "twin", None), "preset_name", None)
        cfg = resolve_design(cfg, preset)
        co = cfg.coils
        self.cfg = cfg
        self.backend = backend
        self.clock = backend.clock
        self.model = model
        self.actuation = ActuationCache(model, cfg.allocation.model_cache_tol_m)
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.supervisor = Supervisor(cfg.safety, co.n_coils, co.current_limit_a, co.slew_limit_a_per_s, self.period_s,
                                     co.resistance_ohm, co.inductance_h, co.bus_voltage_v, co.voltage_headroom)
        self.controllers = ControllerBank(cfg, self.period_s, preset)
        self.estimator = DelayAwareKalman.from_config(cfg.estimator)
        self.qp = QpAllocator(co.n_coils)
        self.allocation_method = cfg.allocation.method
        self._w2m = cfg.mpem_to_world.inverse()
        self._r_mw = self._w2m.rotation.tolist()
        self.commands = CommandInbox()
        self.operator = OperatorState()
        self.pose = PoseTrack(cfg.tracking, cfg.world_from_holder.rotation)
        self.loop = LoopState(co.n_coils)
        self.timer = CycleTimer(SECTIONS)
        self.events: deque[dict[str, Any]] = deque(maxlen=256)
        self.last_frame: TelemetryFrame | None = None
        self._trial: ActiveTrial | None = None
        self.last_trial: TrialHooks | None = None

    # --- commands and ownership ---------------------------------------------------------------
    @property
    def owner(self) -> str | None:
        return self.commands.owner

    @property
    def trial(self) -> TrialHooks | None:
        return None if self._trial is None else self._trial.hooks

    @property
    def overruns(self) -> int:
        return self.loop.overruns

    def note_overrun(self) -> None:
        """The runner saw this period end after the next deadline."""
        self.loop.overruns += 1

    def claim(self, owner: str | None) -> None:
        """Give the currents to ``owner`` (operator, trial or None); its side effects (operator
        state cleared, mode idle) follow at the next period."""
        self.commands.claim(owner)

    def submit(self, cmd: dict | BaseModel, source: str = "operator") -> dict:
        """Validate and queue a command (thread-safe).  Returns ``{ok, error, seq}``."""
        try:
            msg = cmd if isinstance(cmd, BaseModel) else parse_command(cmd)
        except ValidationError as exc:
            return {"ok": False, "error": f"invalid command: {format_validation_error(exc)}", "seq": None}
        seq = getattr(msg, "seq", None)
        err = self.commands.refusal(msg, source, self.supervisor.latched, self.state)
        if not err and isinstance(msg, GainsCommand | RevertGainsCommand):
            err = self._gains_refusal(msg)
        if err:
            return {"ok": False, "error": err, "seq": seq}
        self.commands.offer(msg, source, self.clock.now())
        return {"ok": True, "error": None, "seq": seq}

    def _apply_commands(self) -> None:
        for q in self.commands.drain():
            self._apply(q.msg, q.t_rx_s)
        self._claim_effects()

    def _claim_effects(self) -> None:
        if self.commands.take_claim_change():
            self.operator = OperatorState()
            self.set_mode("idle")
            self._event("claim", f"owner {self.owner}")

    def _apply(self, msg: BaseModel, t_rx: float) -> None:
        if isinstance(msg, EstopCommand):
            self.supervisor.estop(msg.reason, t_rx)
            self._event("estop", msg.reason)
        elif isinstance(msg, ResetCommand):
            cleared = self.supervisor.reset()
            self.set_mode("idle")
            self._event("reset", f"cleared {cleared}")
        elif isinstance(msg, ClaimCommand):
            self._claim_effects()
        elif isinstance(msg, ModeCommand):
            self.set_mode(msg.mode)
        elif isinstance(msg, SetpointCommand):
            self.set_reference(math.radians(msg.alpha_deg), math.radians(msg.beta_deg))
        elif isinstance(msg, GainsCommand | RevertGainsCommand):
            self._apply_gains(msg)
        elif isinstance(msg, RepetitiveCommand):
            self.controllers.set_repetitive(msg.enabled)
            self._event("repetitive", "on" if msg.enabled else "off")
        elif isinstance(msg, OperatorCommand):
            op, max_nm = self.operator, self.controllers.manual.max_torque_nm
            op.seq, op.enable, op.t_received_s = msg.seq, msg.enable, t_rx
            if msg.torque_body_nm is not None:
                tau = np.array(msg.torque_body_nm, dtype=float)
            elif msg.torque_norm is not None:
                tau = np.array(msg.torque_norm, dtype=float) * max_nm
            else:
                tau = np.zeros(2)
            op.tau_body_nm = limit_radial(tau, max_nm)
            op.advancer_mm_s = msg.advancer_mm_s
            if msg.field_mt is not None:
                op.field_t = msg.field_mt * 1e-3
                self.controllers.field_alignment.field_t = op.field_t

    def _gains_refusal(self, msg: GainsCommand | RevertGainsCommand) -> str | None:
        """An estimator model changes only while nothing is driven (a new filter starts empty)."""
        bank = self.controllers
        if isinstance(msg, RevertGainsCommand):
            if bank.previous_gains is None:
                return "no earlier gains to revert to"
            model = bank.previous_gains.estimator_model
        else:
            model = msg.estimator_model
        if model != self.estimator.model and self.state() in ("running", "hold"):
            return (f"the estimator model would change ({self.estimator.model} -> {model}): go idle first "
                    "(a new filter starts from the next pose)")
        return None

    def _apply_gains(self, msg: GainsCommand | RevertGainsCommand) -> None:
        """Between two periods: the new gains (and estimator model) in one step."""
        bank = self.controllers
        if isinstance(msg, RevertGainsCommand):
            if bank.previous_gains is None:
                return
            g = bank.revert_gains()
        else:
            g = Gains(msg.kp_nm_per_rad, msg.kd_nms_per_rad, msg.repetitive_gain, msg.repetitive_lead_ms,
                      msg.repetitive_window, msg.estimator_model, msg.proposal_id, msg.ki_nm_per_rad_s)
            bank.set_gains(g)
        if g.estimator_model != self.estimator.model:
            self.estimator = DelayAwareKalman.from_config(self.cfg.estimator.model_copy(
                update={"model": g.estimator_model}))
        self._event("gains", f"{g.source}: k_p {g.kp_nm_per_rad:.4g} N m/rad, k_d {g.kd_nms_per_rad:.4g} N m s/rad, "
                             f"k_i {g.ki_nm_per_rad_s:.4g} N m/(rad s), repetitive {g.repetitive_gain:.3g}/"
                             f"{g.repetitive_lead_ms:g} ms/{g.repetitive_window}, {g.estimator_model}")

    def set_mode(self, mode: str) -> None:
        if mode != self.controllers.mode:
            self._event("mode", f"{self.controllers.mode} -> {mode}")
        self.controllers.set_mode(mode)

    def set_reference(self, alpha_ref_rad: float, beta_ref_rad: float) -> None:
        """A new setpoint: the repetitive memories are reset (paper: reset on reference change)."""
        self.loop.alpha_ref_rad, self.loop.beta_ref_rad = alpha_ref_rad, beta_ref_rad
        self.controllers.new_setpoint()

    def _event(self, code: str, message: str) -> None:
        self.events.append({"t": round(self.clock.now(), 4), "code": code, "message": message})

    # --- state ----------------------------------------------------------------------------------
    def state(self, t_s: float | None = None) -> str:
        """idle | running | hold | fault | estop at ``t_s`` (default: now)."""
        sup = self.supervisor
        if sup.estopped:
            return "estop"
        if sup.faults:
            return "fault"
        owner = self.owner
        if self.controllers.mode == "idle" or owner is None:
            return "idle"
        if owner == "operator":
            t = self.clock.now() if t_s is None else t_s
            if not sup.deadman_ok(self.operator.enable, t - self.operator.t_received_s):
                return "hold"
        return "running"

    # --- the period -----------------------------------------------------------------------------
    def step(self, period_error_s: float | None = None) -> TelemetryFrame:
        """Run one control period and return its telemetry frame (``period_error_s``: how late
        the runner started it, reported in the frame)."""
        headroom_due(self)   # left by the previous period when its runner had no slack for it
        tm = self.timer
        tm.start()
        t = self.clock.now()
        with tm.section("read"):
            rd = self._read(t)
        with tm.section("track"):
            tr = self._track(t)
        with tm.section("estimate"):
            es = self._estimate(t, tr)
        with tm.section("control"):
            ct = self._control(t, es)
        with tm.section("allocate"):
            al = self._allocate(es, ct)
        with tm.section("safety"):
            sf = self._safety(t, rd, es, ct, al)
        with tm.section("write"):
            wr = self._write(t, sf)
        with tm.section("telemetry"):
            body = build_frame_body(self, t, rd, tr, es, ct, al, sf, wr)
        return self._close_period(body, period_error_s)

    def slack_work(self, refresh_model: bool = False) -> bool:
        """Work a period leaves for after its frame (the headroom, ``control.runtime_frame``):
        the runners call it in slack time; ``step`` does it first otherwise.  True if it did any.
        ``refresh_model`` (the real-time runner): also re-expand the actuation cache at the
        period's pose (``ActuationCache.refresh``), keeping the model's evaluation out of the
        periods."""
        did = headroom_due(self)
        return (self.actuation.refresh() if refresh_model else False) or did

    def _read(self, t: float) -> Reading:
        """Commands queued since the last period, the trial's schedule, then the devices."""
        gap = 0.0 if self.loop.t_prev_s is None else t - self.loop.t_prev_s
        self.loop.t_prev_s = t
        if self.loop.t_first_s is None:
            self.loop.t_first_s = t
        self._apply_commands()
        if self._trial is not None:
            self._trial_period(t)
        return Reading(self.backend.coils.read(t), self.backend.advancer.read(t), gap)

    def _track(self, t: float) -> Track:
        meas, note = self.pose.update(self.backend.pose.poll(t))
        if note:
            self._event("pose_reacquired", note)
        return Track(meas)

    def _estimate(self, t: float, tr: Track) -> Estimate:
        est, pose, meas = self.estimator, self.pose, tr.meas
        if meas is not None and meas.valid:
            a_m, b_m = angles_from_n(meas.n_w, pose.r_wh)
            self.loop.meas_angles_rad = (a_m, b_m)
            est.update(a_m, b_m, meas.t_capture_s)
        if est.initialized:
            # input since the previous period: (τ_α, τ_β) = (τ_By, τ_Bx), used by the second-order model
            u = self.loop.tau_body_prev_nm
            est.predict_to(t, u=np.array([u[1], u[0]]))
            alpha, beta, alpha_rate, beta_rate = est.estimate(t)
        else:
            alpha = beta = alpha_rate = beta_rate = 0.0
        age = t - pose.last_valid_capture_s
        have = pose.last_valid is not None and est.initialized
        n_w = n_from_angles(alpha, beta, pose.r_wh) if have else _E_Z
        p_w = pose.last_valid.p_w_m if pose.last_valid is not None else np.zeros(3)
        fresh = have and age <= self.cfg.safety.pose_loss_ms * 1e-3
        return Estimate(alpha, beta, alpha_rate, beta_rate, n_w, p_w, age, have, fresh)

    def _control(self, t: float, es: Estimate) -> Control:
        """The period's state (computed once here), then the active controller when running."""
        state = self.state(t)
        driving = state == "running"
        lp = self.loop
        if not driving:
            lp.driving_since_s = None
            self.controllers.hold()          # the integral term starts from zero when driving resumes
        elif lp.driving_since_s is None:
            lp.driving_since_s = t
        profile = None
        if self._trial is not None and self._trial.t0_s is not None:
            elapsed = t - self._trial.t0_s
            ref = self._trial.hooks.reference_rad(elapsed)
            if ref is not None:
                lp.alpha_ref_rad, lp.beta_ref_rad = ref
            profile = self._trial.hooks.torque_body_nm(elapsed)
        out = None
        if driving and es.pose_fresh:
            meas = self.pose.last_meas
            cs = ControlState(
                t_s=t, alpha_rad=es.alpha_rad, beta_rad=es.beta_rad, alpha_rate_rad_s=es.alpha_rate_rad_s,
                beta_rate_rad_s=es.beta_rate_rad_s, n_w=es.n_w,
                omega_body_rad_s=omega_body_from_rates(es.alpha_rad, es.beta_rad, es.alpha_rate_rad_s,
                                                       es.beta_rate_rad_s, self.pose.r_wh),
                r_wh=self.pose.r_wh, p_w_m=es.p_w_m, alpha_ref_rad=lp.alpha_ref_rad, beta_ref_rad=lp.beta_ref_rad,
                pose_valid=bool(meas is not None and meas.valid) or es.pose_age_s < 2 * self.period_s,
                lagged_rad=self._lagged(t),
            )
            out = self.controllers.step(cs, self.operator.tau_body_nm, profile)
        tau = out.tau_body_nm if out is not None and out.tau_body_nm is not None else np.zeros(2)
        lp.tau_body_prev_nm = tau
        return Control(state, driving, out, tau)

    def _lagged(self, t: float) -> tuple[float, float] | None:
        """The filter's smoothed (α, β) at ``t`` − the repetitive learner's lag (None: it wants
        none, or that time is outside the filter's history)."""
        lag = self.controllers.learn_lag_s
        if lag <= 0.0 or not self.estimator.initialized:
            return None
        try:
            a, b, _, _ = self.estimator.smoothed(t - lag)
        except ValueError:
            return None
        return (a, b)

    def _allocate(self, es: Estimate, ct: Control) -> Allocation:
        """Currents for the command, in the model's MPEM frame (no solve without a command, no
        model evaluation either while the coils are at zero)."""
        n = self.cfg.coils.n_coils
        if not es.have_pose or (ct.out is None and not self.supervisor.last_written_a.any()):
            # no command and nothing flowing (the supervisor keeps zero at zero): no field to report
            return Allocation(None, None, _E_Z, None, np.zeros(3), np.zeros(n))
        w2m, tip = self._w2m, self.cfg.tip
        tau_m = body_torque_m(es.alpha_rad, es.beta_rad, self.pose.r_wh, self._r_mw, ct.tau_body_nm)
        n_m = w2m.apply_vector(es.n_w)
        a_mat = self.actuation.actuation_matrix(w2m.apply(es.p_w_m))
        lam = allocation_from_actuation(a_mat, n_m, tip.m_abs_am2, tip.lever_m)
        out = ct.out
        if out is None:
            return Allocation(a_mat, lam, n_m, None, tau_m, np.zeros(n))
        limit = float(self.supervisor.limit_a().min())
        if out.b_sp_w_t is not None:
            res = allocate_field(a_mat[:3], w2m.apply_vector(out.b_sp_w_t), limit)
        else:
            res = allocate(lam, tau_m, limit, method=self.allocation_method, eps=self.cfg.allocation.epsilon,
                           solver=self.qp)
            self.controllers.note_allocation(res.residual_rel, res.active_constraint)   # integral anti-windup
        return Allocation(a_mat, lam, n_m, res, tau_m, res.currents_a)

    def _safety(self, t: float, rd: Reading, es: Estimate, ct: Control, al: Allocation) -> Safety:
        """Every supervisor check of the period, the final state, then the current filter."""
        sup, lp = self.supervisor, self.loop
        # Start-up: while idle during the first arm_delay_s, slow first periods (imports, first
        # renders, caches) and the amplifier watchdog they trip are not faults; nothing is driven.
        arming = self.controllers.mode == "idle" and t - lp.t_first_s < self.cfg.safety.arm_delay_s
        if not arming:
            sup.note_period(rd.gap_s > 1.5 * self.period_s, rd.gap_s, t)
            sup.check_amplifiers(rd.coil.status.ok, rd.coil.status.message, rd.coil.coil_faults, t)
        sup.note_measured(rd.coil.measured_a, t)
        sup.check_current_tracking(rd.coil.measured_a, t)
        # Pose loss counts from the newer of the last valid capture and the start of driving.
        since = self.pose.last_valid_capture_s
        if lp.driving_since_s is not None:
            since = max(since, lp.driving_since_s)
        sup.check_pose(t - since, ct.driving, t)
        state = ct.state if not sup.latched else ("estop" if sup.estopped else "fault")
        currents = sup.filter_currents(al.wanted_a, t)
        adv = self.operator.advancer_mm_s if self.owner == "operator" and state == "running" else 0.0
        return Safety(state, currents, adv)

    def _write(self, t: float, sf: Safety) -> Written:
        wrote = self.backend.coils.write(sf.currents_a, t)
        adv = self.backend.advancer.write(sf.advancer_mm_s, t)
        self.backend.pose.prepare(t, self.period_s)   # exposures before the next tick (never waits)
        self.loop.currents_cmd_a = wrote.applied_a
        self.loop.advancer_cmd_mm_s = adv
        return Written(wrote.applied_a, adv)

    def _close_period(self, body: dict[str, Any], period_error_s: float | None) -> TelemetryFrame:
        total_us = self.timer.end()
        timing = TimingTelemetry(self.period_s * 1e3, total_us * 1e-3, self.loop.overruns, self.timer.marks_us,
                                 None if period_error_s is None else period_error_s * 1e3)
        frame = TelemetryFrame(**body, timing=timing)
        self.loop.seq += 1
        self.last_frame = frame
        if self._trial is not None:
            self._trial.hooks.record(frame)
        return frame

    # --- trials ---------------------------------------------------------------------------------
    def start_trial(self, hooks: TrialHooks) -> None:
        """Run a trial inside this loop (owner ``trial``); refused while an operator owns it."""
        if self.owner == "operator":
            raise ValueError("an operator holds the system: release it before starting a trial")
        if self.supervisor.latched:
            raise ValueError(f"system is in {self.state()}: reset first")
        ov = hooks.overrides(self.cfg)
        self.claim("trial")
        self._configure(ov)
        self._trial = ActiveTrial(hooks, ov)
        self.last_trial = hooks

    def _trial_period(self, t: float) -> None:
        tr = self._trial
        assert tr is not None
        if tr.t0_s is None:
            tr.t0_s = t
            self.set_mode(tr.overrides.mode)
            ref = tr.hooks.reference_rad(0.0)
            if ref is not None:
                self.set_reference(*ref)
            self.controllers.lock_reference(tr.overrides.reference_period_s or self.cfg.loop.reference_period_s, t)
        if tr.hooks.finished(t - tr.t0_s):
            tr.hooks.finish(self.loop.overruns)
            self.end_trial()

    def _configure(self, ov: TrialOverrides | None) -> None:
        """Apply a trial's overrides, or (None) restore the configured settings."""
        lim = self.cfg.coils.current_limit_a
        self.supervisor.current_limit_a = lim if ov is None or ov.current_limit_a is None else min(ov.current_limit_a,
                                                                                                    lim)
        self.allocation_method = (self.cfg.allocation.method if ov is None or ov.allocation_method is None
                                  else ov.allocation_method)
        self.controllers.configure(ov)

    def trial_result(self) -> dict | None:
        """The last trial's state, result (metrics, paths) and error, or None if none ran."""
        d = self.last_trial
        if d is None:
            return None
        return {"name": d.spec.name, "state": d.state, "result": d.result, "error": d.error}  # type: ignore[attr-defined]

    def cancel_trial(self) -> None:
        if self._trial is not None:
            self._trial.hooks.cancel()
            self.end_trial()

    def end_trial(self) -> None:
        """The trial is over: configured settings back, nobody owns the currents, idle."""
        self._trial = None
        self._configure(None)
        self.claim(None)
        self.set_mode("idle")

    def close(self) -> None:
        try:
            self.backend.coils.write(np.zeros(self.cfg.coils.n_coils), self.clock.now())
        finally:
            self.backend.close()


def build_runtime(cfg: Config, *, seed: int = 0, realtime: bool, preset: str | None = None) -> Runtime:
    """A runtime on the configured backend, allocating with ``cfg.magnetics.model_file``."""
    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    backend = build_backend(cfg, seed=seed, realtime=realtime, preset=preset)
    return Runtime(cfg, backend, model)


# The runners live in control.runners; re-exported for existing imports.
from control.runners import BatchRunner, RealTimeRunner, loop_stats  # noqa: E402

__all__ = ["SECTIONS", "BatchRunner", "RealTimeRunner", "Runtime", "build_runtime", "loop_stats"]
