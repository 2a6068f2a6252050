"""The runtime's controllers and the active mode (paper Sec. Control; docs/architecture.md §4).

Modes: ``idle`` (no output), ``manual`` (body torque from the operator or a trial's profile),
``attitude`` (reduced attitude, with repetitive control when enabled), ``field_alignment``.
Settings come from the configuration; a trial's :class:`~control.trial_hooks.TrialOverrides`
replace some for its duration and :meth:`ControllerBank.configure` with None restores them.
"""

from __future__ import annotations

import numpy as np

from control.config import Config
from control.controllers.adaptive_repetitive import AdaptiveRepetitiveController
from control.controllers.attitude import ReducedAttitudeController, damping_matrix
from control.controllers.base import ControlOutput, ControlState
from control.controllers.field_alignment import FieldAlignmentController
from control.controllers.manual import ManualTorqueController, limit_radial
from control.controllers.repetitive import RepetitiveController
from control.controllers.resolve import plant_of
from control.trial_hooks import TrialOverrides

MODES = ("idle", "manual", "attitude", "field_alignment")


class ControllerBank:
    """Every controller, the mode and the repetitive switch; one ``step`` per period."""

    def __init__(self, cfg: Config, period_s: float, preset: str | None = None) -> None:
        c = cfg.controllers
        self._cfg = cfg
        self.period_s = period_s
        self.manual = ManualTorqueController(c.manual.max_torque_nm)
        self.attitude = ReducedAttitudeController(c.attitude.kp_nm_per_rad, c.attitude.kd_nms_per_rad)
        ref_s = cfg.loop.reference_period_s
        rc = c.repetitive
        if rc.period_source == "estimated":
            p = plant_of(cfg, preset)
            self.repetitive: RepetitiveController | AdaptiveRepetitiveController = AdaptiveRepetitiveController(
                self.attitude, period_s, rc.gain, rc.lead_ms * 1e-3, rc.window,
                (p.K_rad_per_nm, p.f0_hz, p.damping, p.delay_s - p.pose_latency_s), rc.estimate, cfg.tip.lever_m)
        else:
            self.repetitive = RepetitiveController(self.attitude, ref_s, period_s, rc.gain, rc.lead_ms * 1e-3,
                                                   rc.window)
        self.field_alignment = FieldAlignmentController(
            c.field_alignment.field_mt * 1e-3, cfg.tip.m_abs_am2, ref_s, period_s,
            c.repetitive.gain if c.repetitive.enabled else 0.0, c.repetitive.lead_ms * 1e-3, c.repetitive.window)
        self.repetitive_enabled = c.repetitive.enabled
        self.mode = "idle"

    def configure(self, ov: TrialOverrides | None) -> None:
        """Apply a trial's overrides (None: the configured settings) to the controllers."""
        c = self._cfg.controllers
        ov = ov or TrialOverrides(mode="attitude")
        self.attitude.kp_nm_per_rad = ov.kp_nm_per_rad if ov.kp_nm_per_rad is not None else c.attitude.kp_nm_per_rad
        kd = ov.kd_nms_per_rad if ov.kd_nms_per_rad is not None else c.attitude.kd_nms_per_rad
        self.attitude.kd = damping_matrix(kd)
        self.repetitive_enabled = c.repetitive.enabled if ov.repetitive_enabled is None else ov.repetitive_enabled
        gain = c.repetitive.gain if ov.repetitive_gain is None else ov.repetitive_gain
        self.repetitive.gain = gain
        self.field_alignment.field_t = c.field_alignment.field_mt * 1e-3 if ov.field_t is None else ov.field_t
        self.field_alignment.gain = gain if self.repetitive_enabled else 0.0
        period = self._cfg.loop.reference_period_s if ov.reference_period_s is None else ov.reference_period_s
        self.lock_reference(period, None)

    def lock_reference(self, period_s: float, t0_s: float | None) -> None:
        """The repetitive learners lock to a reference of ``period_s`` starting at ``t0_s``."""
        self.repetitive.set_reference(period_s, t0_s)
        self.field_alignment.set_reference(period_s, t0_s)

    def set_mode(self, mode: str) -> None:
        """Switch mode; every controller forgets its state."""
        if mode not in MODES:
            raise ValueError(f"no controller for mode {mode!r}")
        self.mode = mode
        for ctl in (self.manual, self.attitude, self.repetitive, self.field_alignment):
            ctl.reset()

    def new_setpoint(self) -> None:
        """A new setpoint: the repetitive memories are reset (paper: reset on reference change)."""
        self.repetitive.reset()
        self.field_alignment.reset()

    def set_repetitive(self, enabled: bool) -> None:
        self.repetitive_enabled = enabled
        self.repetitive.reset()

    def disturbance_status(self) -> tuple[float | None, bool]:
        """(estimated disturbance period s or None, compensation engaged) of the attitude mode's
        repetitive law on an estimated period; (None, False) for the paper's law."""
        r = self.repetitive
        if not isinstance(r, AdaptiveRepetitiveController):
            return None, False
        active = self.mode == "attitude" and self.repetitive_enabled
        return r.period_s, bool(active and r.engaged)

    def step(self, cs: ControlState, operator_tau_nm: np.ndarray, profile_tau_nm: np.ndarray | None) -> ControlOutput:
        """One period of the active controller (``mode`` must not be idle)."""
        if self.mode == "manual":
            tau = operator_tau_nm if profile_tau_nm is None else limit_radial(profile_tau_nm, self.manual.max_torque_nm)
            self.manual.set_command(tau)
            return self.manual.step(cs, self.period_s)
        if self.mode == "attitude":
            ctl = self.repetitive if self.repetitive_enabled else self.attitude
            return ctl.step(cs, self.period_s)
        if self.mode == "field_alignment":
            return self.field_alignment.step(cs, self.period_s)
        raise ValueError(f"no controller for mode {self.mode!r}")
