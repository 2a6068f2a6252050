"""Field-alignment benchmark (paper Sec. Field-Alignment Benchmark).

The commanded field direction angles are ``u_φ = φ_SP + u_rc,fa,φ`` with a learned periodic
field-direction correction (same phase-lead update and Q-filter as the repetitive controller,
on angle errors, dimensionless gain: ``u_rc,fa[(i−d) mod M] += gain · e[i]``, rad per rad).
The field setpoint is ``b_SP = ‖b‖ n(u_α, u_β)`` in W; the runtime allocates ``i = A_b(p)⁺ b_SP``.
Locally ``τ_φ = |m| ‖b‖ sin(u_φ − φ) ≈ k_p (u_φ − φ)`` with ``k_p = |m| ‖b‖`` (``matched_kp``).
"""

from __future__ import annotations

import numpy as np

from control.controllers.base import Controller, ControlOutput, ControlState
from control.controllers.repetitive import PeriodicLearner
from control.frames import n_from_angles


def matched_kp(field_t: float, m_abs_am2: float) -> float:
    """Stiffness-matched torque gain ``k_p = |m| ‖b‖`` in N m/rad (field in T, moment in A m²)."""
    if not (np.isfinite(field_t) and np.isfinite(m_abs_am2) and field_t > 0.0 and m_abs_am2 > 0.0):
        raise ValueError(f"field_t and m_abs_am2 must be finite and > 0, got {field_t}, {m_abs_am2}")
    return float(m_abs_am2 * field_t)


def field_setpoint(field_t: float, u_alpha_rad: float, u_beta_rad: float, r_wh: np.ndarray) -> np.ndarray:
    """``b_SP = field_t · n(u_α, u_β)`` in W (tesla), through the holder rotation R_WH."""
    return float(field_t) * n_from_angles(u_alpha_rad, u_beta_rad, r_wh)


class FieldAlignmentController(Controller):
    """Field alignment towards (α_ref, β_ref) plus, if ``period_s`` is given, a learned correction.

    ``gain = 0`` or ``period_s = None`` gives plain field alignment ``u_φ = φ_SP``.
    """

    name = "field_alignment"

    def __init__(self, field_t: float, m_abs_am2: float, period_s: float | None = None,
                 dt_s: float = 0.01, gain: float = 0.5, lead_s: float = 0.065, window: int = 17) -> None:
        self.kp_matched_nm_per_rad = matched_kp(field_t, m_abs_am2)
        if not (np.isfinite(gain) and gain >= 0.0):
            raise ValueError(f"field-alignment learning gain must be finite and >= 0, got {gain}")
        self.field_t = float(field_t)
        self.m_abs_am2 = float(m_abs_am2)
        self.gain = float(gain)
        self._dt_s = float(dt_s)
        self._lead_s = float(lead_s)
        self._window = int(window)
        self.learner = (PeriodicLearner(2, period_s, dt_s, lead_s, window) if period_s is not None else None)

    @property
    def cycle_index(self) -> int:
        return self.learner.cycle_index if self.learner is not None else 0

    @property
    def u_rc_rad(self) -> np.ndarray | None:
        """Learned field-direction corrections (2, M) in rad, rows (α, β); None without learning."""
        return self.learner.u.copy() if self.learner is not None else None

    def set_reference(self, period_s: float | None = None, t0_s: float | None = None) -> None:
        """A new periodic reference: forget the correction (optionally a new period / phase origin)."""
        if period_s is not None and (self.learner is None or period_s != self.learner.period_s):
            self.learner = PeriodicLearner(2, period_s, self._dt_s, self._lead_s, self._window)
        if self.learner is not None:
            self.learner.reset(t0_s)

    def reset(self) -> None:
        if self.learner is not None:
            self.learner.reset()

    def step(self, state: ControlState, dt_s: float) -> ControlOutput:
        if self.learner is not None:
            e = np.array([state.alpha_ref_rad - state.alpha_rad, state.beta_ref_rad - state.beta_rad])
            u_rc = self.learner.step(state.t_s, e, self.gain, learn=state.pose_valid)
        else:
            u_rc = np.zeros(2)
        u_alpha = state.alpha_ref_rad + u_rc[0]
        u_beta = state.beta_ref_rad + u_rc[1]
        b_sp = field_setpoint(self.field_t, u_alpha, u_beta, state.r_wh)
        return ControlOutput(
            tau_body_nm=None,
            b_sp_w_t=b_sp,
            info={"u_rc_rad": u_rc, "u_cmd_rad": np.array([u_alpha, u_beta]), "field_t": self.field_t},
        )
