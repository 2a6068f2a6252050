"""Filling the configuration's ``null`` gains from the plant design (docs/architecture.md §2).

``resolve_design(cfg, preset)`` returns ``cfg`` with every gain the config leaves ``None``
(``controllers.attitude.kp/kd``, ``controllers.integral.ki`` when integral action is enabled,
``controllers.repetitive.gain/lead_ms/window/learn_lag_ms``, ``estimator.model``; a designed
``second_order`` model gets the plant as ``estimator.plant_*``)
set by ``control.controllers.design`` for the plant of the run (``controllers.plant``, else the
twin preset in use) at the pose rate of the run.  A number in the config (or a trial spec's
overlay) is kept: the rule never overrides an explicit gain, and the repetitive parameters are
designed for whichever feedback gains are in force.  With integral action (the default,
``controllers.integral.enabled``) a designed k_p is the one the integral rule leaves
(``control.controllers.integral``: k_p lowered until the loop with the integral holds the margins);
a configured k_p is kept and only k_i designed for it.  The loop applies the integral only while
repetitive control is off (``control.controller_bank``), so the repetitive parameters are designed
on the P(D) loop with the k_p in force.  Trial specs that reproduce a paper figure
graded against the paper's P(D) law may turn it off (``controllers.integral.enabled: false``).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from control.controllers.design import (
    ESTIMATOR_MODELS,
    ControllerDesign,
    EstimatorModel,
    Loop,
    Plant,
    design_attitude,
    design_repetitive,
    learning_lag_s,
)
from control.controllers.integral import with_integral

if TYPE_CHECKING:
    from control.config import Config


def plant_name(cfg: Config, preset: str | None = None) -> str:
    """The plant entry of a run: ``controllers.plant``, else the twin preset (argument or config)."""
    name = cfg.controllers.plant or preset or cfg.twin.guidewire.preset
    if name not in cfg.controllers.plants:
        raise ValueError(f"no identified plant {name!r} in controllers.plants (known: "
                         f"{', '.join(sorted(cfg.controllers.plants))}); add one (emns tune) or set the gains")
    return name


def pose_rate_hz(cfg: Config) -> float:
    """The pose rate of a run: the fluoroscopy frame rate with that pose source, else the twin's
    camera override, else ``cameras.rate_hz``."""
    if cfg.loop.pose_source == "fluoroscopy":
        return float(cfg.fluoroscopy.frame_rate_hz)
    if cfg.loop.backend == "twin" and cfg.twin.cameras.rate_hz is not None:
        return float(cfg.twin.cameras.rate_hz)
    return float(cfg.cameras.rate_hz)


def plant_of(cfg: Config, preset: str | None = None) -> Plant:
    """The identified plant of the run.  With fluoroscopy pose feedback the cameras' latency in the
    identified delay is replaced by the fluoroscopy chain's (the tip dynamics are the same)."""
    p = cfg.controllers.plants[plant_name(cfg, preset)]
    if cfg.loop.pose_source == "fluoroscopy":
        lat = cfg.fluoroscopy.latency_s
        return Plant(p.K_rad_per_nm, p.f0_hz, p.damping, p.delay_s - p.pose_latency_s + lat, lat,
                     cfg.fluoroscopy.frame_rate_hz)
    return Plant(p.K_rad_per_nm, p.f0_hz, p.damping, p.delay_s, p.pose_latency_s, p.pose_rate_hz)


def measurement_noise_rad(cfg: Config) -> float:
    """The pose's angle noise the filter and the design assume (1σ per axis, rad): with
    fluoroscopy the reconstruction's at the configured dose (``fluoroscopy.measurement_noise_rad``,
    else measured: ``control.fluoroscopy.accuracy``), else ``estimator.measurement_noise_rad``."""
    if cfg.loop.pose_source == "fluoroscopy":
        from control.fluoroscopy.accuracy import direction_noise_rad

        return direction_noise_rad(cfg.fluoroscopy, cfg.tip.magnet_length_m, cfg.tip.magnet_diameter_m)
    return cfg.estimator.measurement_noise_rad


def loop_of(cfg: Config, pose_rate: float | None = None) -> Loop:
    """Loop timing and filter noise of the run.  A configured ``second_order`` model runs with
    the configured ``estimator.plant_*``; a designed one with the identified plant's own."""
    e = cfg.estimator
    rate = pose_rate_hz(cfg) if pose_rate is None else pose_rate
    so = ((e.plant_static_gain_rad_per_nm, e.plant_natural_frequency_hz, e.plant_damping_ratio)
          if e.model == "second_order" else None)
    return Loop(min(rate, cfg.loop.rate_hz), cfg.loop.rate_hz, e.accel_noise_psd_rad2_per_s3,
                e.jerk_noise_psd_rad2_per_s5, measurement_noise_rad(cfg), so)


def integral_designed(cfg: Config) -> bool:
    """The integral gain is the rule's: integral action enabled and no k_i configured."""
    i = cfg.controllers.integral
    return i.enabled and i.ki_nm_per_rad_s is None


def needs_design(cfg: Config) -> bool:
    a, r = cfg.controllers.attitude, cfg.controllers.repetitive
    return (None in (a.kp_nm_per_rad, a.kd_nms_per_rad, r.gain, r.lead_ms, r.window, r.learn_lag_ms,
                     cfg.estimator.model)
            or integral_designed(cfg))


FLUOROSCOPY_MODELS: tuple[EstimatorModel, ...] = ("constant_acceleration", "second_order")
"""The filter models the design chooses from with fluoroscopy pose feedback.  Ranked by k_p K alone
the rule would pick constant velocity at the fluoroscopy delay (15 frames/s, 60 ms: k_p K 0.106
against 0.089), whose closed-loop estimate is 13 % off the true angle over 0.1–0.75 Hz against
8.8 % (``design.estimate_bias``; repetitive control drives the estimate to the reference) and
whose designed learner diverges on the twin (vessel, 437 mm, 40 s: a held 2° setpoint ends at
β 4.1° true RMSE with the estimate 20° off; α 5° at 0.75 Hz: β 3.9°, against 0.06° with
constant acceleration)."""


def candidate_models(cfg: Config) -> tuple[EstimatorModel, ...]:
    """The filter models the design may choose: the configured one, else ``FLUOROSCOPY_MODELS``
    with fluoroscopy pose feedback, else every model."""
    if cfg.estimator.model is not None:
        return (cfg.estimator.model,)
    return FLUOROSCOPY_MODELS if cfg.loop.pose_source == "fluoroscopy" else ESTIMATOR_MODELS


def learn_lag_of(cfg: Config, plant: Plant, loop: Loop) -> float:
    """The repetitive learner's lag (s): configured, else ``design.learning_lag_s`` for the
    reference-period learner; the estimated-period learners learn on the prediction (0)."""
    r = cfg.controllers.repetitive
    if r.learn_lag_ms is not None:
        return 1e-3 * r.learn_lag_ms
    return 0.0 if r.period_source == "estimated" else learning_lag_s(plant, loop)


def design_for(cfg: Config, preset: str | None = None, pose_rate: float | None = None) -> ControllerDesign:
    """The design for the configured plant and pose rate, honouring the config's explicit gains."""
    plant, loop = plant_of(cfg, preset), loop_of(cfg, pose_rate)
    dc = cfg.controllers.design
    a = cfg.controllers.attitude
    models = candidate_models(cfg)
    att = design_attitude(plant, loop, dc.phase_margin_deg, dc.gain_margin_db, models,
                          kd_nms_per_rad=a.kd_nms_per_rad)
    p_only = att
    if a.kp_nm_per_rad is not None:
        att = dataclasses.replace(att, kp_nm_per_rad=a.kp_nm_per_rad, loop_gain=a.kp_nm_per_rad * plant.K_rad_per_nm)
    ic = cfg.controllers.integral
    integ = None
    if integral_designed(cfg):
        att, integ = with_integral(att, plant, loop, ic.time_constant_s, kp_fixed=a.kp_nm_per_rad is not None)
    kd = a.kd_nms_per_rad if a.kd_nms_per_rad is not None else att.kd_nms_per_rad
    r = cfg.controllers.repetitive
    lag = learn_lag_of(cfg, plant, loop)
    # the learner runs only with the integral off: designed on the P(D) loop with the k_p in force
    rc = design_repetitive(plant, loop, att.kp_nm_per_rad, kd, att.estimator_model, lead_ms=r.lead_ms,
                           window=r.window, lag_s=lag)
    return ControllerDesign(plant, loop, att, rc, integ, p_only)


def resolve_design(cfg: Config, preset: str | None = None) -> Config:
    """``cfg`` with its ``None`` gains designed (unchanged when it sets them all), and with
    fluoroscopy the filter's ``estimator.measurement_noise_rad`` the pose's (``measurement_noise_rad``)."""
    from control.config import config_from_dict

    r_pose = measurement_noise_rad(cfg)
    if r_pose != cfg.estimator.measurement_noise_rad:
        data = cfg.model_dump(mode="json")
        data["estimator"]["measurement_noise_rad"] = r_pose
        cfg = config_from_dict(data)
    if not needs_design(cfg):
        return cfg

    d = design_for(cfg, preset)
    a, r = cfg.controllers.attitude, cfg.controllers.repetitive
    data = cfg.model_dump(mode="json")
    ca, cr = data["controllers"]["attitude"], data["controllers"]["repetitive"]
    if a.kp_nm_per_rad is None:
        ca["kp_nm_per_rad"] = d.attitude.kp_nm_per_rad
    if integral_designed(cfg):     # 0: no integral gain keeps the margins
        data["controllers"]["integral"]["ki_nm_per_rad_s"] = d.ki_nm_per_rad_s
    if a.kd_nms_per_rad is None:
        ca["kd_nms_per_rad"] = d.attitude.kd_nms_per_rad
    if r.gain is None:
        cr["gain"] = d.repetitive.gain
    if r.lead_ms is None:
        cr["lead_ms"] = d.repetitive.lead_ms
    if r.window is None:
        cr["window"] = d.repetitive.window
    if r.learn_lag_ms is None:
        cr["learn_lag_ms"] = d.repetitive.lag_ms
    if cfg.estimator.model is None:
        data["estimator"]["model"] = d.attitude.estimator_model
        if d.attitude.estimator_model == "second_order":     # the filter's model is the identified plant
            data["estimator"].update(plant_static_gain_rad_per_nm=d.plant.K_rad_per_nm,
                                     plant_natural_frequency_hz=d.plant.f0_hz, plant_damping_ratio=d.plant.damping)
    return config_from_dict(data)
