import pytest

from control.config import ConfigError, load_config
from control.controllers import (
    FieldAlignmentController,
    ManualTorqueController,
    ReducedAttitudeController,
    RepetitiveController,
    build_controller,
)
from control.estimation import DelayAwareKalman


def test_default_sections(config):
    c = config.controllers
    assert c.manual.max_torque_nm == 1.0e-5
    # the gains are designed from the plant (control/controllers/design.py) unless set
    assert c.attitude.kp_nm_per_rad is None and c.attitude.kd_nms_per_rad is None
    # the live console starts with the integral term, not the learner (never both: docs/architecture.md §2)
    assert (c.repetitive.enabled, c.repetitive.gain, c.repetitive.lead_ms, c.repetitive.window) == (
        False, None, None, None)
    assert (c.integral.enabled, c.integral.ki_nm_per_rad_s, c.integral.time_constant_s) == (True, None, 1.0)
    assert config.estimator.model is None
    assert set(c.plants) == {"air", "water", "vessel"}
    assert c.field_alignment.field_mt == 3.0
    with pytest.raises(ValueError, match="resolve"):
        DelayAwareKalman.from_config(config.estimator)


def test_resolved_defaults_are_the_design(config):
    from control.controllers.design import Loop, design_controller
    from control.controllers.resolve import plant_of, resolve_design

    cfg = resolve_design(config, "vessel")
    d = design_controller(plant_of(config, "vessel"), Loop(pose_rate_hz=100.0))
    assert cfg.controllers.attitude.kp_nm_per_rad == pytest.approx(d.attitude.kp_nm_per_rad)
    assert cfg.controllers.repetitive.window == d.repetitive.window
    assert cfg.estimator.model == d.attitude.estimator_model
    assert resolve_design(cfg, "vessel") is cfg                      # nothing left to design
    # an explicit gain is kept; the learner is designed for it
    pinned = resolve_design(load_config(extra={"controllers": {"attitude": {"kp_nm_per_rad": 3e-6}}}), "vessel")
    assert pinned.controllers.attitude.kp_nm_per_rad == 3e-6
    with pytest.raises(ValueError, match="no identified plant"):
        resolve_design(load_config(extra={"controllers": {"plant": "mars"}}))


@pytest.mark.parametrize("extra", [
    {"controllers": {"repetitive": {"window": 16}}},
    {"controllers": {"attitude": {"kp_nm_per_rad": -1.0}}},
    {"controllers": {"attitude": {"kp": 1.0}}},
    {"estimator": {"model": "magic"}},
    {"controllers": {"repetitive": {"respiratory": {"window": 20}}}},
    {"controllers": {"repetitive": {"respiratory": {"gain": -0.5}}}},
    {"controllers": {"repetitive": {"respiratory": {"estimate": {"period_max_s": 12.0}}}}},   # window 20 s < 2 × 12
])
def test_bad_values_name_the_key(extra):
    with pytest.raises(ConfigError) as exc:
        load_config(extra=extra)
    assert next(iter(extra)) in str(exc.value)


def test_build_controller(config):
    from control.controllers.resolve import resolve_design

    with pytest.raises(ValueError, match="resolve_design"):
        build_controller("attitude", config.controllers, dt_s=0.01, m_abs_am2=config.tip.m_abs_am2)
    cfg = resolve_design(load_config(extra={"controllers": {"repetitive": {"lead_ms": 65.0, "enabled": True}}}),
                         "water").controllers
    m = config.tip.m_abs_am2
    assert isinstance(build_controller("manual", cfg, dt_s=0.01, m_abs_am2=m), ManualTorqueController)
    plain = build_controller("attitude", cfg, dt_s=0.01, m_abs_am2=m)
    assert isinstance(plain, ReducedAttitudeController)
    rc = build_controller("attitude", cfg, dt_s=0.01, m_abs_am2=m, period_s=4 / 3, kp_nm_per_rad=2e-6)
    assert isinstance(rc, RepetitiveController) and rc.inner.kp_nm_per_rad == 2e-6
    assert rc.learner.lead_samples == round(0.065 / 0.01)
    fa = build_controller("field_alignment", cfg, dt_s=0.01, m_abs_am2=m, period_s=4 / 3)
    assert isinstance(fa, FieldAlignmentController) and fa.field_t == pytest.approx(3e-3)
    assert fa.kp_matched_nm_per_rad == pytest.approx(1.65e-6)
    with pytest.raises(ValueError):
        build_controller("pid", cfg, dt_s=0.01, m_abs_am2=m)
