"""Identification stays honest on the realistic vessel: the friction the twin adds shows in
σ_nl/σ_n (control.sysid: ≈ 1 for a linear plant) in proportion to its size, and with the default
friction the fit still recovers the linear part -- the same identification on the frictionless
vessel -- within its stated standard errors.

The frictionless reference is itself identified (not the preset): the vessel's f0 = 13 Hz lies
near the amplifiers' 24.5 Hz bandwidth, so the combined torque → angle response the fit sees
(about 12 Hz, measured) is not the preset's mechanical G(s) alone."""

from __future__ import annotations

from control.config import CONFIG_DIR, load_config
from control.sysid.experiment import identify, run_identification
from control.sysid.multisine import SysidConfig
from control.trials import make_sysid_plant

IDEAL = CONFIG_DIR / "overlays" / "ideal_twin.yaml"
FRICTION_KEYS = ("friction_coefficient", "stiction_ratio", "friction_variation", "friction_correlation_s")


def _identify(preset: dict):
    cfg = load_config([IDEAL], extra={"twin": {"guidewire": {"presets": {"vessel": preset}}}})
    s = SysidConfig.model_validate({**cfg.sysid.model_dump(), "axis": "beta", "seed": 11, "realisations": 3,
                                    "periods": 3, "transient_periods": 1, "period_s": 2.0, "f_max_hz": 25.0,
                                    "amplitude_nm": 2e-7})
    u, y = run_identification(make_sysid_plant(cfg, "vessel", "beta", seed=5), s, progress=False)
    return identify(u, y, s)


def test_friction_shows_in_sigma_ratio_and_the_linear_part_survives() -> None:
    base = load_config([IDEAL]).twin.guidewire.presets["vessel"].model_dump()
    real = load_config().twin.guidewire.presets["vessel"].model_dump()
    friction = {k: real[k] for k in FRICTION_KEYS}
    assert friction["friction_coefficient"] > 0 and base["friction_coefficient"] == 0
    est0, fit0 = _identify(base)
    est1, fit1 = _identify({**base, **friction})
    est10, _ = _identify({**base, **friction, "friction_coefficient": 10 * friction["friction_coefficient"]})
    print(f"sigma_nl/sigma_n: linear {est0.sigma_ratio_median:.2f}, default friction {est1.sigma_ratio_median:.2f}, "
          f"10x friction {est10.sigma_ratio_median:.2f}; K {fit0.k_rad_per_nm:.4g} / {fit1.k_rad_per_nm:.4g} "
          f"(se {fit1.k_rad_per_nm_se:.2g}), f0 {fit0.f0_hz:.3f} / {fit1.f0_hz:.3f} (se {fit1.f0_hz_se:.2g}), "
          f"D {fit0.damping:.3f} / {fit1.damping:.3f} (se {fit1.damping_se:.2g})")
    assert est0.sigma_ratio_median < 1.2
    assert est10.sigma_ratio_median > est1.sigma_ratio_median + 0.2 and est10.sigma_ratio_median > 1.3
    for a, b, se in ((fit0.k_rad_per_nm, fit1.k_rad_per_nm, fit1.k_rad_per_nm_se),
                     (fit0.f0_hz, fit1.f0_hz, fit1.f0_hz_se), (fit0.damping, fit1.damping, fit1.damping_se)):
        assert abs(a - b) <= 2.5 * se, (a, b, se)
