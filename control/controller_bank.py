"""The runtime's controllers and the active mode (paper Sec. Control; docs/architecture.md §4).

Modes: ``idle`` (no output), ``manual`` (body torque from the operator or a trial's profile),
``attitude`` (reduced attitude, with repetitive control when enabled), ``field_alignment``.
Settings come from the configuration; a trial's :class:`~control.trial_hooks.TrialOverrides`
replace some for its duration and :meth:`ControllerBank.configure` with None restores them.
The gains in effect (:class:`Gains`) start as the configuration's and change only through
:meth:`ControllerBank.set_gains` / :meth:`ControllerBank.revert_gains` (a confirmed tune
proposal, docs/architecture.md §7.3), which the runtime calls between two periods.

In attitude mode the torque is the sum of the reduced-attitude P(D) term, either the repetitive
correction (when enabled) or the integral term (``control.controllers.integral``, when its gain is
> 0 and repetitive control is off: the two are never combined) and a trial's open-loop torque
when it gives one (the excitation of an identification at the present pose,
``control.sysid.live``).  The integral's anti-windup hears from the runtime: ``note_allocation``
after each allocation (torque not realised at the current bound), ``hold`` every period nothing
is driven (deadman/enable dropped, idle, fault: the integral is reset).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from control.config import Config
from control.controllers.adaptive_repetitive import AdaptiveRepetitiveController
from control.controllers.attitude import ReducedAttitudeController, damping_matrix
from control.controllers.base import ControlOutput, ControlState
from control.controllers.field_alignment import FieldAlignmentController
from control.controllers.integral import SATURATION_RESIDUAL, IntegralTerm
from control.controllers.learning_loop import Learner, respiratory_learning
from control.controllers.manual import ManualTorqueController, limit_radial
from control.controllers.repetitive import RepetitiveController
from control.controllers.resolve import loop_of, plant_of
from control.trial_hooks import TrialOverrides

MODES = ("idle", "manual", "attitude", "field_alignment")


@dataclass(frozen=True, slots=True)
class Gains:
    """The attitude, integral and repetitive gains in effect (units in the names); ``source``:
    ``config`` or the id of the tune proposal they were applied from; ``ki_nm_per_rad_s`` 0: no
    integral action."""

    kp_nm_per_rad: float
    kd_nms_per_rad: float
    repetitive_gain: float
    repetitive_lead_ms: float
    repetitive_window: int
    estimator_model: str
    source: str = "config"
    ki_nm_per_rad_s: float = 0.0

    @classmethod
    def from_config(cls, cfg: Config) -> Gains:
        """The (resolved: no ``None`` left) configuration's gains."""
        a, r, i = cfg.controllers.attitude, cfg.controllers.repetitive, cfg.controllers.integral
        ki = float(i.ki_nm_per_rad_s or 0.0) if i.enabled else 0.0
        return cls(float(a.kp_nm_per_rad), float(a.kd_nms_per_rad), float(r.gain), float(r.lead_ms), int(r.window),
                   str(cfg.estimator.model), ki_nm_per_rad_s=ki)

    def as_dict(self) -> dict:
        return asdict(self)


class ControllerBank:
    """Every controller, the mode and the repetitive switch; one ``step`` per period."""

    def __init__(self, cfg: Config, period_s: float, preset: str | None = None) -> None:
        c = cfg.controllers
        self._cfg = cfg
        self.period_s = period_s
        self.gains = Gains.from_config(cfg)
        self.previous_gains: Gains | None = None
        g = self.gains
        self.manual = ManualTorqueController(c.manual.max_torque_nm)
        self.attitude = ReducedAttitudeController(g.kp_nm_per_rad, g.kd_nms_per_rad)
        self.integral = IntegralTerm(g.ki_nm_per_rad_s)
        ref_s = cfg.loop.reference_period_s
        self._preset = preset
        self.repetitive: RepetitiveController | AdaptiveRepetitiveController = self._make_repetitive(g, ref_s)
        self.field_alignment = FieldAlignmentController(
            c.field_alignment.field_mt * 1e-3, cfg.tip.m_abs_am2, ref_s, period_s,
            g.repetitive_gain if c.repetitive.enabled else 0.0, g.repetitive_lead_ms * 1e-3, g.repetitive_window)
        self.repetitive_enabled = c.repetitive.enabled
        self.mode = "idle"

    def _make_repetitive(self, g: Gains, ref_s: float) -> RepetitiveController | AdaptiveRepetitiveController:
        """The attitude mode's repetitive law with the gains ``g`` (the paper's on the reference
        period ``ref_s``, or the one on an estimated disturbance period)."""
        cfg, rc = self._cfg, self._cfg.controllers.repetitive
        if rc.period_source == "estimated":
            p = plant_of(cfg, self._preset)
            cardiac = Learner(g.repetitive_gain, g.repetitive_lead_ms * 1e-3, g.repetitive_window,
                              rc.estimate.period_min_s, rc.estimate.period_max_s)
            resp = respiratory_learning(p, loop_of(cfg), g.kp_nm_per_rad, g.kd_nms_per_rad, g.estimator_model,
                                        cardiac, rc.respiratory)
            return AdaptiveRepetitiveController(
                self.attitude, self.period_s, g.repetitive_gain, g.repetitive_lead_ms * 1e-3, g.repetitive_window,
                (p.K_rad_per_nm, p.f0_hz, p.damping, p.delay_s - p.pose_latency_s), rc.estimate, cfg.tip.lever_m,
                resp)
        return RepetitiveController(self.attitude, ref_s, self.period_s, g.repetitive_gain,
                                    g.repetitive_lead_ms * 1e-3, g.repetitive_window, 1e-3 * (rc.learn_lag_ms or 0.0))

    @property
    def learn_lag_s(self) -> float:
        """How long before the tick the repetitive learner wants the smoothed estimate (s; 0: none)."""
        r = self.repetitive
        return r.lag_s if isinstance(r, RepetitiveController) and self.repetitive_enabled else 0.0

    def set_gains(self, gains: Gains) -> None:
        """Make ``gains`` the gains in effect (the ones before become :attr:`previous_gains`).
        The repetitive learner is rebuilt with the new lead and Q-filter (its memory is reset);
        the field-alignment learner keeps its lead and window."""
        self.previous_gains, self.gains = self.gains, gains
        ref_s = self.repetitive.period_s if isinstance(self.repetitive, RepetitiveController) else None
        self.repetitive = self._make_repetitive(gains, ref_s or self._cfg.loop.reference_period_s)
        self.configure(None)

    def revert_gains(self) -> Gains:
        """Put the previous gains back (they and the current swap places); ValueError when none."""
        if self.previous_gains is None:
            raise ValueError("no earlier gains to revert to")
        self.set_gains(self.previous_gains)
        return self.gains

    def configure(self, ov: TrialOverrides | None) -> None:
        """Apply a trial's overrides (None: the gains in effect and the configured settings)."""
        c = self._cfg.controllers
        g = self.gains
        ov = ov or TrialOverrides(mode="attitude")
        self.attitude.kp_nm_per_rad = ov.kp_nm_per_rad if ov.kp_nm_per_rad is not None else g.kp_nm_per_rad
        kd = ov.kd_nms_per_rad if ov.kd_nms_per_rad is not None else g.kd_nms_per_rad
        self.attitude.kd = damping_matrix(kd)
        # a trial's own k_p runs without the integral gain in effect (designed for another k_p)
        same_kp = ov.kp_nm_per_rad is None or abs(ov.kp_nm_per_rad - g.kp_nm_per_rad) <= 1e-9 * g.kp_nm_per_rad
        on = ov.integral_enabled is not False and same_kp
        self.integral = IntegralTerm(g.ki_nm_per_rad_s if on else 0.0)
        self.repetitive_enabled = c.repetitive.enabled if ov.repetitive_enabled is None else ov.repetitive_enabled
        gain = g.repetitive_gain if ov.repetitive_gain is None else ov.repetitive_gain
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
        for ctl in (self.manual, self.attitude, self.repetitive, self.field_alignment, self.integral):
            ctl.reset()

    def hold(self) -> None:
        """A period in which nothing is driven (deadman/enable dropped, idle, latched fault): the
        integral term is reset, so no stored torque is applied when driving resumes."""
        self.integral.reset()

    def note_allocation(self, realised_residual_rel: float | None, active_constraint: bool) -> None:
        """The allocation of this period's torque: the integral may not wind further while the
        current bound leaves the torque unrealised (relative residual > SATURATION_RESIDUAL)."""
        self.integral.saturated = bool(active_constraint and realised_residual_rel is not None
                                       and realised_residual_rel > SATURATION_RESIDUAL)

    def new_setpoint(self) -> None:
        """A new setpoint: the repetitive memories are reset (paper: reset on reference change)."""
        self.repetitive.reset()
        self.field_alignment.reset()

    def set_repetitive(self, enabled: bool) -> None:
        self.repetitive_enabled = enabled
        self.repetitive.reset()
        self.integral.reset()

    def disturbance_status(self) -> tuple[float | None, bool, float | None, bool]:
        """(estimated cardiac period s or None, its compensation engaged, the respiratory ones)
        of the attitude mode's repetitive law on estimated periods; (None, False, None, False)
        for the paper's law."""
        r = self.repetitive
        if not isinstance(r, AdaptiveRepetitiveController):
            return None, False, None, False
        active = self.mode == "attitude" and self.repetitive_enabled
        return r.period_s, bool(active and r.engaged), r.respiratory_period_s, bool(active and r.respiratory_engaged)

    def step(self, cs: ControlState, operator_tau_nm: np.ndarray, profile_tau_nm: np.ndarray | None) -> ControlOutput:
        """One period of the active controller (``mode`` must not be idle)."""
        if self.mode == "manual":
            tau = operator_tau_nm if profile_tau_nm is None else limit_radial(profile_tau_nm, self.manual.max_torque_nm)
            self.manual.set_command(tau)
            return self.manual.step(cs, self.period_s)
        if self.mode == "attitude":
            ctl = self.repetitive if self.repetitive_enabled else self.attitude
            out = ctl.step(cs, self.period_s)
            tau, info = out.tau_body_nm, out.info
            if self.integral.active and not self.repetitive_enabled:     # never combined with a learner
                tau_i = self.integral.torque_nm()
                self.integral.advance(cs.alpha_ref_rad - cs.alpha_rad, cs.beta_ref_rad - cs.beta_rad, self.period_s,
                                      cs.pose_valid)
                tau, info = tau + tau_i, {**info, "tau_i_nm": tau_i}
            if profile_tau_nm is not None:
                tau = tau + profile_tau_nm
                info = {**info, "tau_excitation_nm": np.asarray(profile_tau_nm, dtype=float)}
            return out if tau is out.tau_body_nm else ControlOutput(tau, None, info)
        if self.mode == "field_alignment":
            return self.field_alignment.step(cs, self.period_s)
        raise ValueError(f"no controller for mode {self.mode!r}")
