import pytest

from control.config import ConfigError, load_config
from control.controllers import (
    FieldAlignmentController,
    ManualTorqueController,
    ReducedAttitudeController,
    RepetitiveController,
    build_controller,
    matched_kp,
)
from control.estimation import DelayAwareKalman


def test_default_sections(config):
    c = config.controllers
    assert c.manual.max_torque_nm == 1.0e-5
    assert c.attitude.kp_nm_per_rad == pytest.approx(matched_kp(3e-3, config.tip.m_abs_am2))
    assert c.attitude.kd_nms_per_rad == 0.0
    assert (c.repetitive.enabled, c.repetitive.lead_ms, c.repetitive.window) == (True, 65.0, 17)
    assert c.field_alignment.field_mt == 3.0
    # constant velocity in the loop by default (the constant-acceleration predictor destabilises the
    # matched-gain water loop in the twin); trials on the stiff in-vessel wire select it per spec.
    assert config.estimator.model == "constant_velocity"
    assert DelayAwareKalman.from_config(config.estimator).model == "constant_velocity"


@pytest.mark.parametrize("extra", [
    {"controllers": {"repetitive": {"window": 16}}},
    {"controllers": {"attitude": {"kp_nm_per_rad": -1.0}}},
    {"controllers": {"attitude": {"kp": 1.0}}},
    {"estimator": {"model": "magic"}},
])
def test_bad_values_name_the_key(extra):
    with pytest.raises(ConfigError) as exc:
        load_config(extra=extra)
    assert next(iter(extra)) in str(exc.value)


def test_build_controller(config):
    cfg, m = config.controllers, config.tip.m_abs_am2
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
