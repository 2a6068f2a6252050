"""Frames: quaternions and axis frames against scipy's rotations (an independent implementation)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from control.frames import frame_from_axis, quaternion_wxyz


def test_quaternion_matches_scipy_on_random_rotations(rng: np.random.Generator) -> None:
    rots = Rotation.random(500, random_state=7)
    # include the branches of Shepperd's method: trace near −1 (rotations by ~π about each axis)
    extra = Rotation.from_rotvec(np.pi * np.eye(3) * 0.999)
    for r in list(rots) + list(extra):
        w, x, y, z = quaternion_wxyz(r.as_matrix())
        qx, qy, qz, qw = r.as_quat()
        sign = 1.0 if qw >= 0 else -1.0
        assert np.allclose([w, x, y, z], sign * np.array([qw, qx, qy, qz]), atol=1e-9)
        assert w >= 0.0


@pytest.mark.parametrize("column", [0, 1, 2])
def test_frame_from_axis_is_a_rotation_with_that_axis(column: int, rng: np.random.Generator) -> None:
    for _ in range(200):
        a = rng.normal(size=3)
        r = frame_from_axis(a, column)
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
        assert np.allclose(r[:, column], a / np.linalg.norm(a), atol=1e-12)
    for a in (np.array([1.0, 0, 0]), np.array([0, 0, -1.0])):  # the reference-vector switch
        assert np.allclose(frame_from_axis(a, column)[:, column], a)
