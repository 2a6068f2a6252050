"""Advancer kinematics, the pivot on the vessel centreline, branch choice by tip direction, the
tube mesh, and motion capture."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config
from control.magnetics import MpemModel
from control.twin.system import TwinSystem

from .conftest import pinv_currents_for_body_torque


def test_speed_limit_acceleration_and_integration(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    s0 = s.insertion_mm
    assert s0 == pytest.approx(118.0)
    assert s.advancer.write(50.0, 0.0) == 10.0                      # clamped to max speed
    r = s.advancer.read(0.1)
    assert r.speed_mm_s == pytest.approx(5.0, abs=1e-9)             # 50 mm/s² × 0.1 s
    assert r.insertion_mm - s0 == pytest.approx(0.5 * 50.0 * 0.1**2, abs=1e-9)
    r = s.advancer.read(1.0)
    # 0.2 s ramp to 10 mm/s (1 mm), then 0.8 s at 10 mm/s (8 mm).
    assert r.speed_mm_s == pytest.approx(10.0) and r.insertion_mm - s0 == pytest.approx(9.0, abs=1e-9)
    assert s.advancer.write(-3.0, 1.0) == -3.0
    r = s.advancer.read(2.0)
    assert r.speed_mm_s == pytest.approx(-3.0)
    # decel 10 → −3 takes 0.26 s: 10·0.26 − 25·0.26² = 0.91 mm, then −3 mm/s for 0.74 s.
    assert r.insertion_mm - s0 == pytest.approx(9.0 + 0.91 - 2.22, abs=1e-6)
    with pytest.raises(ValueError):
        s.advancer.write(float("nan"), 2.0)


def test_pivot_on_centreline_and_rest_along_tangent(config: Config) -> None:
    s = TwinSystem(config, seed=0, preset="water", cameras=False)  # the free wire: no rest deflection
    assert np.allclose(s.pivot_h(), [0.0, 0.0, -0.012])   # the true lever arm, twin.tip.lever_m
    assert np.allclose(s.rest_direction_h(), [0.0, 0.0, 1.0])
    p_w, n_w = s.true_tip_pose_w()
    assert np.allclose(p_w, [0.0, 0.0, 0.437], atol=1e-12) and np.allclose(n_w, [1.0, 0.0, 0.0])


def _advance_with_deflection(config: Config, truth: MpemModel, alpha_torque_nm: float) -> TwinSystem:
    s = TwinSystem(config, seed=0, preset="water", cameras=False)
    s.advancer.write(10.0, 0.0)
    for j in range(1, 420):
        t = j * 0.01
        s.coils.write(pinv_currents_for_body_torque(s, truth, np.array([0.0, alpha_torque_nm, 0.0])), t)
    return s


@pytest.mark.parametrize(("torque", "branch"), [(2.1e-7, "left"), (-2.1e-7, "right")])
def test_branch_follows_tip_direction(config: Config, truth: MpemModel, torque: float, branch: str) -> None:
    s = _advance_with_deflection(config, truth, torque)
    assert s.insertion_mm > 155.0
    assert s.vessel_branches == ("root", branch)
    # The pivot lies on the chosen branch's centreline; the rest direction is its tangent there.
    b = s.vessel.branches[branch]
    d = np.min(np.linalg.norm(np.array([b.point_at(x) for x in np.linspace(0, b.length_m, 2000)]) - s.pivot_h(),
                              axis=1))
    assert d < 1e-4
    seg = b.points_m[1] - b.points_m[0]
    assert s.rest_direction_h() @ (seg / np.linalg.norm(seg)) > 0.999
    # Retracting below the bifurcation leaves the branch again.
    s.advancer.write(-10.0, 4.2)
    s.sync(9.0)
    assert s.vessel_branches == ("root",)


def test_leaf_end_stops_the_advancer(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    s.advancer.write(10.0, 0.0)
    r = s.advancer.read(20.0)
    path_end_mm = s._path.end_m * 1e3
    assert r.insertion_mm == pytest.approx(path_end_mm) and r.speed_mm_s == 0.0
    assert len(s.vessel_branches) >= 2


def test_tube_mesh(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    v, f = s.vessel.tube_mesh()
    assert f.min() >= 0 and f.max() < len(v)
    root = s.vessel.branches["root"]
    # Root vertices sit at the root radius from the z axis of H.
    near = v[(np.abs(v[:, 0]) < 0.01) & (v[:, 2] < 0.0)]
    assert np.allclose(np.hypot(near[:, 0], near[:, 1]), root.radius_m, atol=1e-9)
    vw, _ = s.vessel_mesh_w()
    assert np.allclose(vw, s.world_from_holder.apply(v))


def test_mocap_markers_rigid_with_noise(config: Config) -> None:
    s = TwinSystem(config, seed=0, cameras=False)
    truth_w = s.markers_w()
    assert truth_w.shape[0] >= 4
    errs = np.array([s.mocap.read(0.01 * k).markers_w_m - truth_w for k in range(1, 200)])
    assert errs.std() == pytest.approx(1e-4, rel=0.1)
    # Moving the holder moves the markers rigidly.
    s.place_tip_at_distance(0.549)
    assert np.allclose(s.markers_w() - truth_w, [0.0, 0.0, 0.549 - 0.437])
