"""Config models of the ``controllers:`` section (units in the field names).

Gains left ``null`` are designed from the environment's identified plant
(``control.controllers.design``, applied by ``control.controllers.resolve``); a number in the
config or a trial spec overrides the rule.
The base mirrors ``control.config.Strict`` (forbid unknown keys, frozen, finite numbers) and is
repeated here so that ``control.config`` can import this module without an import cycle.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AfterValidator, Field

from control.controllers.period_estimator import PeriodEstimateConfig
from control.schema import StrictModel


class ManualConfig(StrictModel):
    """Operator torque mode: commands are limited radially to this norm (paper: up to 10 µN m)."""

    max_torque_nm: float = Field(1.0e-5, gt=0.0)


class AttitudeConfig(StrictModel):
    """Reduced-attitude PD (Eq. reduced_attitude_feedback); ``None``: designed from the plant."""

    kp_nm_per_rad: float | None = Field(None, gt=0.0)
    kd_nms_per_rad: float | None = Field(None, ge=0.0)


def _odd_window(v: int | None) -> int | None:
    if v is not None and v % 2 == 0:
        raise ValueError("the Q-filter window must be odd (a centred moving average)")
    return v


OddWindow = Annotated[int | None, AfterValidator(_odd_window)]


def _respiratory_estimate() -> PeriodEstimateConfig:
    # breathing at 8–24 /min (periods 2.5–7.5 s): a window of 20 s (≥ 2 of the longest), the
    # band its first two harmonics and below the resting heart rate
    return PeriodEstimateConfig(period_min_s=2.5, period_max_s=7.5, band_hz=(0.12, 0.9), window_s=20.0,
                                update_s=0.5)


class RespiratoryConfig(StrictModel):
    """``controllers.repetitive.respiratory``: a second learner over the respiratory period,
    also estimated from the measured motion, beside the cardiac one (``period_source:
    estimated`` only; ``control.controllers.learning_loop``).  ``gain`` (× k_p) and ``window``
    (of the Q-filter, applied twice) ``None``: designed on the loop the cardiac learner closes;
    the lead is the cardiac learner's.  ``phase``: ``tracked`` indexes the learner's memory by
    the phase tracked breath by breath from the measured motion
    (``control.controllers.phase_tracker``), ``window`` by the phase integrated from the window
    estimate with the phase-locked loop (as the cardiac learner)."""

    enabled: bool = True
    phase: Literal["tracked", "window"] = "tracked"
    gain: float | None = Field(None, ge=0.0, le=100.0)
    window: OddWindow = Field(None, ge=1, le=401)
    estimate: PeriodEstimateConfig = Field(default_factory=_respiratory_estimate)


class IntegralConfig(StrictModel):
    """Integral action on the attitude error (``control.controllers.integral``; beyond the paper,
    whose law is P(D)).  ``ki_nm_per_rad_s`` ``None``: designed with k_p for the static error to
    decay with ``time_constant_s`` (1/λ, λ = k_i K/(1 + k_p K)) on the loop's margins."""

    enabled: bool = True
    ki_nm_per_rad_s: float | None = Field(None, ge=0.0, le=10.0)
    time_constant_s: float = Field(1.0, gt=0.0, le=60.0)


class RepetitiveConfig(StrictModel):
    """Repetitive control with phase lead and Q-filter (paper Sec. Repetitive Control).

    ``gain`` is dimensionless: torque mode learns ``u += gain · k_p · e`` (N m), field alignment
    learns ``u += gain · e`` (rad).  ``None``: designed from the plant.  ``learn_lag_ms``: the
    reference-period learner (attitude mode) learns from the error ``learn_lag_ms`` before the
    tick on the filter's smoothed estimate (0: the prediction to the tick, the paper's);
    ``lead_ms`` is counted from that error's time.
    ``period_source``: ``reference`` learns over the reference's period (the paper);
    ``estimated`` over the disturbance period estimated from the commanded torque
    (``control.controllers.adaptive_repetitive``, attitude mode; ``estimate`` configures it).
    """

    enabled: bool = True
    gain: float | None = Field(None, ge=0.0, le=100.0)
    lead_ms: float | None = Field(None, ge=0.0, le=1000.0)
    window: OddWindow = Field(None, ge=1, le=101)
    # the learner's error sample: 0 the filter's prediction to the tick, > 0 its smoothed
    # estimate this long before the tick (``control.controllers.design.learning_lag_s``)
    learn_lag_ms: float | None = Field(None, ge=0.0, le=500.0)
    period_source: Literal["reference", "estimated"] = "reference"
    estimate: PeriodEstimateConfig = PeriodEstimateConfig()
    respiratory: RespiratoryConfig = RespiratoryConfig()


class FieldAlignmentConfig(StrictModel):
    """Field-alignment benchmark: prescribed field magnitude (paper: 3 mT); learns with ``repetitive``."""

    field_mt: float = Field(3.0, gt=0.0, le=100.0)


class PlantConfig(StrictModel):
    """An identified torque → angle plant ``e^{−sT_d} K ω0² / (s² + 2Dω0 s + ω0²)`` (paper Eq.
    guidewire_identified_model) and the pose it was identified with.

    ``delay_s`` is the effective commanded-torque → measured-angle delay at the loop tick;
    ``pose_latency_s`` the part of it between capture and arrival of a pose (the delay-aware
    filter predicts across it); ``source`` says where the numbers come from.
    """

    K_rad_per_nm: float = Field(gt=0.0)
    f0_hz: float = Field(gt=0.0)
    damping: float = Field(gt=0.0)
    delay_s: float = Field(ge=0.0, le=1.0)
    pose_latency_s: float = Field(0.0, ge=0.0, le=1.0)
    pose_rate_hz: float = Field(100.0, gt=0.0, le=1000.0)
    source: str = Field("", max_length=400)


class DesignConfig(StrictModel):
    """Targets of the gain-design rule on the loop with delay, hold and filter (at 100 Hz pose)."""

    phase_margin_deg: float = Field(45.0, ge=0.0, le=90.0)
    gain_margin_db: float = Field(6.0, ge=0.0, le=40.0)


def _default_plants() -> dict[str, PlantConfig]:
    return {
        "air": PlantConfig(K_rad_per_nm=9.8e5, f0_hz=4.8, damping=0.035, delay_s=0.048, pose_latency_s=0.004,
                           source="paper Fig. sysid_beta (air)"),
        "water": PlantConfig(K_rad_per_nm=8.3e5, f0_hz=2.9, damping=0.40, delay_s=0.015, pose_latency_s=0.004,
                             source="paper Fig. sysid_beta (water)"),
        "vessel": PlantConfig(K_rad_per_nm=4.03e4, f0_hz=12.27, damping=0.517, delay_s=0.0134, pose_latency_s=0.004,
                              source="identified on the twin (multisine, alpha, 437 mm)"),
    }


class ControllersConfig(StrictModel):
    """The ``controllers:`` section.  ``plant``: the entry of ``plants`` the gains are designed
    from (``None``: the twin's guidewire preset of the run)."""

    plant: str | None = Field(None, max_length=40)
    plants: dict[str, PlantConfig] = Field(default_factory=_default_plants)
    design: DesignConfig = DesignConfig()
    manual: ManualConfig = ManualConfig()
    attitude: AttitudeConfig = AttitudeConfig()
    integral: IntegralConfig = IntegralConfig()
    repetitive: RepetitiveConfig = RepetitiveConfig()
    field_alignment: FieldAlignmentConfig = FieldAlignmentConfig()
