"""Holder → world registration: Kabsch recovers known transforms; bad marker sets are refused."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from control.frames import RigidTransform
from control.tracking.registration import HolderRegistration, kabsch, to_world
from control.tracking.tracker import TipMeasurement

MARKERS_H = np.array([[0.05, 0.0, 0.0], [0.0, 0.06, 0.0], [0.0, 0.0, 0.04], [0.04, 0.05, -0.02], [-0.03, 0.02, 0.01]])


def _truth(seed: int) -> RigidTransform:
    r = Rotation.random(random_state=seed).as_matrix()
    return RigidTransform(r, np.array([0.1, -0.05, 0.437]))


def test_kabsch_exact_and_noisy(rng: np.random.Generator) -> None:
    for seed in range(5):
        truth = _truth(seed)
        w = truth.apply(MARKERS_H)
        t, res = kabsch(MARKERS_H, w)
        np.testing.assert_allclose(t.rotation, truth.rotation, atol=1e-12)
        np.testing.assert_allclose(t.translation_m, truth.translation_m, atol=1e-12)
        assert res < 1e-12
        sigma = 1e-4
        noisy = w + sigma * rng.standard_normal(w.shape)
        t, res = kabsch(MARKERS_H, noisy)
        ang = np.degrees(Rotation.from_matrix(t.rotation @ truth.rotation.T).magnitude())
        assert ang < 0.5
        assert np.linalg.norm(t.translation_m - truth.translation_m) < 3 * sigma
        # residual ≈ noise · sqrt(dof fraction): 3D noise of σ per axis, 6 of 15 dof fitted
        assert 0.4 * sigma * np.sqrt(3) < res < 1.5 * sigma * np.sqrt(3)
        assert abs(np.linalg.det(t.rotation) - 1.0) < 1e-12


def test_kabsch_never_returns_a_reflection() -> None:
    # measured = mirror image of the model: the best proper rotation, not the reflection
    w = MARKERS_H * np.array([1.0, 1.0, -1.0])
    t, res = kabsch(MARKERS_H, w)
    assert np.linalg.det(t.rotation) > 0.999
    assert res > 1e-3


def test_kabsch_refuses_bad_marker_sets() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        kabsch(MARKERS_H[:2], MARKERS_H[:2])
    line = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.03, 0, 0], [0.05, 0, 0]])
    with pytest.raises(ValueError, match="degenerate"):
        kabsch(line, line + 0.1)
    with pytest.raises(ValueError, match="finite"):
        bad = MARKERS_H.copy()
        bad[0, 0] = np.nan
        kabsch(bad, MARKERS_H)
    with pytest.raises(ValueError, match="matching"):
        kabsch(MARKERS_H, MARKERS_H[:, :2])


def test_holder_registration_refreshes_when_markers_move(rng: np.random.Generator) -> None:
    reg = HolderRegistration(MARKERS_H, refresh_threshold_m=5e-4)
    assert reg.transform is None
    truth = _truth(1)
    w = truth.apply(MARKERS_H)
    reg.update(w)
    assert reg.n_fits == 1 and reg.residual_m < 1e-12
    reg.update(w + 1e-5 * rng.standard_normal(w.shape))      # jitter: no refit
    assert reg.n_fits == 1
    moved = RigidTransform(Rotation.from_euler("z", 3, degrees=True).as_matrix(), np.array([0.0, 0.002, 0.0]))
    truth2 = moved.compose(truth)
    w2 = truth2.apply(MARKERS_H)
    w2[1] = np.nan                                            # one marker occluded
    t = reg.update(w2)
    assert reg.n_fits == 2 and t is not None
    np.testing.assert_allclose(t.rotation, truth2.rotation, atol=1e-10)
    # only 2 markers visible: keep the last transform, say why
    w3 = truth2.apply(MARKERS_H) + 0.01
    w3[:3] = np.nan
    assert reg.update(w3) is t
    assert "at least 3" in reg.reason
    # world pose of a measurement
    meas = TipMeasurement(np.array([0.0, 0.0, 0.01]), np.array([0.0, 0.0, 1.0]), True, "", 0.3, 1.0, 5)
    wp = reg.world_pose(meas)
    p_w, n_w = to_world(meas.p_h_m, meas.n_h, truth2)
    np.testing.assert_allclose(n_w, wp.n_w, atol=1e-12)
    np.testing.assert_allclose(wp.p_w_m, p_w, atol=1e-10)
    np.testing.assert_allclose(wp.n_w, truth2.rotation[:, 2], atol=1e-10)
    assert wp.valid and wp.index == 5
    assert not HolderRegistration(MARKERS_H).world_pose(meas).valid
