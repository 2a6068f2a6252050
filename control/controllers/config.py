"""Config models of the ``controllers:`` section (units in the field names).

Defaults suit the paper's water / vessel experiments; trial specs override the gains.
The base mirrors ``control.config.Strict`` (forbid unknown keys, frozen, finite numbers) and is
repeated here so that ``control.config`` can import this module without an import cycle.
"""

from __future__ import annotations

from pydantic import Field, field_validator

from control.schema import StrictModel


class ManualConfig(StrictModel):
    """Operator torque mode: commands are limited radially to this norm (paper: up to 10 µN m)."""

    max_torque_nm: float = Field(1.0e-5, gt=0.0)


class AttitudeConfig(StrictModel):
    """Reduced-attitude PD (Eq. reduced_attitude_feedback).

    Default k_p = |m| · 3 mT = 1.65e-6 N m/rad, the stiffness of the 3 mT field-alignment benchmark:
    loop gain k_p K ≈ 1.4 on the free wire in water (gain margin ≈ 2.2 with the 15 ms delay) and
    ≲ 0.07 on a 20–40× stiffer in-vessel plant (where repetitive control supplies the tracking).
    K_d = 0 in water (paper); in air derivative feedback through the delay-aware estimator.
    """

    kp_nm_per_rad: float = Field(1.65e-6, gt=0.0)
    kd_nms_per_rad: float = Field(0.0, ge=0.0)


class RepetitiveConfig(StrictModel):
    """Repetitive control with phase lead and Q-filter (paper Sec. Repetitive Control).

    ``gain`` is dimensionless: torque mode learns ``u += gain · k_p · e`` (N m), field alignment
    learns ``u += gain · e`` (rad).
    """

    enabled: bool = True
    gain: float = Field(0.5, ge=0.0, le=2.0)
    lead_ms: float = Field(65.0, ge=0.0, le=1000.0)
    window: int = Field(17, ge=1, le=101)

    @field_validator("window")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("the Q-filter window must be odd (a centred moving average)")
        return v


class FieldAlignmentConfig(StrictModel):
    """Field-alignment benchmark: prescribed field magnitude (paper: 3 mT); learns with ``repetitive``."""

    field_mt: float = Field(3.0, gt=0.0, le=100.0)


class ControllersConfig(StrictModel):
    """The ``controllers:`` section."""

    manual: ManualConfig = ManualConfig()
    attitude: AttitudeConfig = AttitudeConfig()
    repetitive: RepetitiveConfig = RepetitiveConfig()
    field_alignment: FieldAlignmentConfig = FieldAlignmentConfig()
