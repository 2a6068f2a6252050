"""control/frame_diagnostics: the force-moment ratio from Λ i equals the paper's τ_c = m × b + ℓ n × f
evaluated from the field and gradient of the same currents (control.magnetics.wrench)."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import load_config
from control.frame_diagnostics import current_diagnostics
from control.magnetics import load_mpem
from control.magnetics.wrench import allocation_from_actuation, effective_torque


def test_force_moment_ratio_matches_the_effective_torque() -> None:
    cfg = load_config()
    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    rng = np.random.default_rng(4)
    m_abs, lever = cfg.tip.m_abs_am2, cfg.tip.lever_m
    for _ in range(20):
        p = rng.normal(size=3) * 0.05 + np.array([0.0, 0.0, 0.3])
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        a = model.actuation_matrix(p)
        lam = allocation_from_actuation(a, n, m_abs, lever)
        i = rng.uniform(-40.0, 40.0, 3)
        tau = lam @ i
        d = current_diagnostics(a, lam, i, i, tau, n, m_abs, 45.0)
        b, g5 = a[:3] @ i, a[3:] @ i
        tau_c, _, f = effective_torque(n, m_abs, lever, b, g5)
        assert d.force_moment_ratio == pytest.approx(lever * np.linalg.norm(np.cross(n, f)) / np.linalg.norm(tau_c),
                                                     rel=1e-9)
        assert np.allclose(d.b_m_t, b) and np.allclose(d.g5_m_t_per_m, g5)
    # no torque command: no ratio
    assert current_diagnostics(a, lam, i, i, np.zeros(3), n, m_abs, 45.0).force_moment_ratio == 0.0
