"""The torque the tip receives is m × b + ℓ n × f from the TRUE model, evaluated here
independently: field from the truth MPEM at the magnet, force f = ∇(m·b) by central finite
differences, gain saturation from its closed form."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config
from control.magnetics import MpemModel
from control.twin.system import TwinSystem


def _expected_torque_w(system: TwinSystem, truth: MpemModel, eff_a: np.ndarray) -> np.ndarray:
    cfg = system.cfg
    t = cfg.mpem_to_world
    p_w, n_w = system.true_tip_pose_w()
    p_m, n_m = t.inverse().apply(p_w), t.inverse().apply_vector(n_w)
    m_m = cfg.tip.m_abs_am2 * n_m
    b_m, _ = truth.field(p_m, eff_a)
    h = 1e-5
    def energy(p: np.ndarray) -> float:
        return float(m_m @ truth.field(p, eff_a)[0])

    f_m = np.array([(energy(p_m + h * e) - energy(p_m - h * e)) / (2 * h) for e in np.eye(3)])
    tau_m = np.cross(m_m, b_m) + system.lever_m * np.cross(n_m, f_m)   # the TRUE lever arm
    return t.rotation @ tau_m


@pytest.mark.parametrize("currents", [np.array([30.0, -20.0, 10.0]), np.array([44.0, -42.0, 15.0])])
def test_applied_torque_equals_true_model(config: Config, truth: MpemModel, currents: np.ndarray) -> None:
    s = TwinSystem(config, seed=0, preset="vessel", cameras=False)
    for j in range(1, 41):
        s.coils.write(currents, j * 0.01)
    s.sync(0.4)
    assert np.allclose(s.true_currents_a(), currents, atol=1e-3)   # regulated
    i = s.delivered_currents_a()                                    # + offset + output noise
    assert 0 < np.abs(i - currents).max() < 0.5
    knee, w = 40.0, 4.5
    eff = np.where(np.abs(i) > knee, np.sign(i) * (knee + w * np.tanh((np.abs(i) - knee) / w)), i)
    expected = _expected_torque_w(s, truth, eff)
    assert np.linalg.norm(s.true_torque_w() - expected) < 1e-6 * np.linalg.norm(expected)
    # What the integrator applied in its last substep (cached, extrapolated field).
    assert np.linalg.norm(s.applied_torque_w() - expected) < 1e-4 * np.linalg.norm(expected)
    b_w, _ = s.true_field_at_tip()
    b_m, _ = truth.field(config.mpem_to_world.inverse().apply(s.true_tip_pose_w()[0]), eff)
    assert np.allclose(b_w, config.mpem_to_world.rotation @ b_m, rtol=1e-12, atol=1e-15)


def test_torque_follows_the_field_model_file(config: Config, truth: MpemModel, tmp_path) -> None:
    # A truth model with coil 0 reversed gives the torque of the reversed model (independence
    # of magnetics.model_file).
    from control.config import load_config
    from control.magnetics import MpemModel as M
    from control.magnetics import save_mpem
    from control.magnetics.mpem import CoilSources

    c0 = truth.coils[0]
    flipped = M((CoilSources(c0.name, c0.positions_m, c0.directions, -c0.coeffs, c0.source_names), *truth.coils[1:]),
                truth.offset, truth.system_name, truth.workspace_m)
    path = tmp_path / "flipped.yaml"
    save_mpem(flipped, path)
    cfg2 = load_config(extra={"twin": {"truth_model_file": str(path)}})
    s = TwinSystem(cfg2, seed=0, cameras=False)
    s.coils.write(np.array([10.0, 0.0, 0.0]), 0.0)
    s.sync(0.2)
    expected = _expected_torque_w(s, flipped, s.delivered_currents_a())
    assert np.linalg.norm(s.true_torque_w() - expected) < 1e-6 * np.linalg.norm(expected)
    assert cfg2.magnetics.model_file == config.magnetics.model_file
