"""Control laws (paper Sec. Control): manual torque, reduced attitude, repetitive, field alignment."""

from __future__ import annotations

from control.controllers.attitude import ReducedAttitudeController, damping_matrix, reduced_attitude_torque
from control.controllers.base import Controller, ControlOutput, ControlState
from control.controllers.config import (
    AttitudeConfig,
    ControllersConfig,
    FieldAlignmentConfig,
    ManualConfig,
    RepetitiveConfig,
)
from control.controllers.field_alignment import FieldAlignmentController, field_setpoint, matched_kp
from control.controllers.manual import ManualTorqueController, limit_radial
from control.controllers.repetitive import PeriodicLearner, RepetitiveController, q_filter


def build_controller(
    kind: str,
    cfg: ControllersConfig,
    *,
    dt_s: float,
    m_abs_am2: float,
    period_s: float | None = None,
    kp_nm_per_rad: float | None = None,
) -> Controller:
    """A controller from the ``controllers:`` section.

    ``kind``: ``manual`` | ``attitude`` | ``field_alignment``.  With ``period_s`` (the period of a
    periodic reference) and ``repetitive.enabled``, attitude becomes a RepetitiveController and
    field alignment learns its direction correction.  ``kp_nm_per_rad`` overrides the configured
    gain (e.g. ``matched_kp(field_t, m_abs)`` for the matched-stiffness comparison).
    """
    rc = cfg.repetitive
    if None in (cfg.attitude.kp_nm_per_rad, cfg.attitude.kd_nms_per_rad, rc.gain, rc.lead_ms, rc.window):
        raise ValueError("controllers config has undesigned (null) gains: apply "
                         "control.controllers.resolve.resolve_design to the configuration first")
    if kind == "manual":
        return ManualTorqueController(cfg.manual.max_torque_nm)
    if kind == "attitude":
        kp = cfg.attitude.kp_nm_per_rad if kp_nm_per_rad is None else kp_nm_per_rad
        inner = ReducedAttitudeController(kp, cfg.attitude.kd_nms_per_rad)
        if rc.enabled and period_s is not None:
            return RepetitiveController(inner, period_s, dt_s, rc.gain, rc.lead_ms * 1e-3, rc.window)
        return inner
    if kind == "field_alignment":
        learn = rc.enabled and period_s is not None
        return FieldAlignmentController(cfg.field_alignment.field_mt * 1e-3, m_abs_am2,
                                        period_s if learn else None, dt_s, rc.gain, rc.lead_ms * 1e-3,
                                        rc.window)
    raise ValueError(f"unknown controller kind {kind!r} (manual | attitude | field_alignment)")


__all__ = [
    "AttitudeConfig",
    "ControlOutput",
    "ControlState",
    "Controller",
    "ControllersConfig",
    "FieldAlignmentConfig",
    "FieldAlignmentController",
    "ManualConfig",
    "ManualTorqueController",
    "PeriodicLearner",
    "ReducedAttitudeController",
    "RepetitiveConfig",
    "RepetitiveController",
    "build_controller",
    "damping_matrix",
    "field_setpoint",
    "limit_radial",
    "matched_kp",
    "q_filter",
    "reduced_attitude_torque",
]
