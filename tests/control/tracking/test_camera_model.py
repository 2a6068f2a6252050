"""Camera model: projection against cv2.projectPoints, undistortion as its inverse, projection
matrices, rays, calibration loading and validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from control.tracking.camera_model import StereoCalibration
from control.tracking.config import CameraCalibration
from control.tracking.triangulation import triangulate_points


def _points(rng: np.random.Generator, n: int = 50) -> np.ndarray:
    return rng.uniform(-0.03, 0.03, (n, 3))


def test_project_matches_opencv(calib: StereoCalibration, rng: np.random.Generator) -> None:
    p = _points(rng)
    for cam in (calib.left, calib.right):
        rvec, _ = cv2.Rodrigues(cam.R)
        ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), rvec, cam.t, cam.K, cam.dist)
        np.testing.assert_allclose(cam.project(p), ref.reshape(-1, 2), atol=1e-7)


def test_undistort_inverts_projection(calib: StereoCalibration, rng: np.random.Generator) -> None:
    p = _points(rng)
    for cam in (calib.left, calib.right):
        pc = cam.to_camera(p)
        np.testing.assert_allclose(cam.undistort(cam.project(p)), pc[:, :2] / pc[:, 2:], atol=1e-10)
        # rays through the pixels pass through the points
        rays = cam.rays_h(cam.project(p))
        to_p = p - cam.centre_h
        np.testing.assert_allclose(rays, to_p / np.linalg.norm(to_p, axis=1, keepdims=True), atol=1e-9)


def test_projection_matrix_is_undistorted_projection(calib: StereoCalibration, rng: np.random.Generator) -> None:
    p = _points(rng)
    cam = calib.left
    ph = np.hstack([p, np.ones((p.shape[0], 1))]) @ cam.projection_matrix().T
    uv = ph[:, :2] / ph[:, 2:]
    pc = cam.to_camera(p)
    np.testing.assert_allclose(uv, (pc[:, :2] / pc[:, 2:]) @ cam.K[:2, :2].T + cam.K[:2, 2], atol=1e-9)


def test_dlt_triangulation_recovers_points(calib: StereoCalibration, rng: np.random.Generator) -> None:
    p = _points(rng, 20)
    est = triangulate_points(calib.left, calib.right, calib.left.project(p), calib.right.project(p))
    np.testing.assert_allclose(est, p, atol=1e-9)
    # and agrees with OpenCV's triangulatePoints on undistorted normalised points
    xl, xr = calib.left.undistort(calib.left.project(p)), calib.right.undistort(calib.right.project(p))
    pl = np.hstack([calib.left.R, calib.left.t[:, None]])
    pr = np.hstack([calib.right.R, calib.right.t[:, None]])
    h = cv2.triangulatePoints(pl, pr, xl.T, xr.T)
    np.testing.assert_allclose((h[:3] / h[3]).T, p, atol=1e-9)


def test_twin_views_cover_the_working_region(calib: StereoCalibration) -> None:
    """±3 cm around the holder origin is inside both images; the 9 mm magnet spans ≥ 60 px."""
    corners = np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (-0.03, 0.03)])
    for cam in (calib.left, calib.right):
        assert np.all(cam.in_image(cam.project(corners)))
        span = np.linalg.norm(np.diff(cam.project(np.array([[0, 0, -0.0045], [0, 0, 0.0045]])), axis=0))
        assert span >= 60.0
    # roughly orthogonal views
    zl, zr = calib.left.R[2], calib.right.R[2]
    assert 75.0 < np.degrees(np.arccos(abs(zl @ zr))) <= 90.0


def test_from_yaml_and_errors(tmp_path, config) -> None:  # type: ignore[no-untyped-def]
    good = {"left": config.cameras.left.model_dump(), "right": config.cameras.right.model_dump()}
    f = tmp_path / "cams.yaml"
    f.write_text(yaml.safe_dump(good))
    cal = StereoCalibration.from_yaml(f)
    np.testing.assert_allclose(cal.right.K, np.asarray(config.cameras.right.K))
    bad = dict(good, left=dict(good["left"], R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]))
    f.write_text(yaml.safe_dump(bad))
    with pytest.raises(ValueError, match="rotation"):
        StereoCalibration.from_yaml(f)
    f.write_text(yaml.safe_dump({"left": good["left"]}))
    with pytest.raises(ValueError, match="'left' and 'right'"):
        StereoCalibration.from_yaml(f)
    with pytest.raises(ValueError, match="cannot read"):
        StereoCalibration.from_yaml(tmp_path / "missing.yaml")


def test_calibration_validation() -> None:
    base = {"width": 100, "height": 80, "K": [[100, 0, 50], [0, 100, 40], [0, 0, 1]], "R": np.eye(3).tolist(),
            "t": [0, 0, 0.3]}
    CameraCalibration.model_validate(base)
    with pytest.raises(ValueError, match="K must be"):
        CameraCalibration.model_validate(dict(base, K=[[-1, 0, 50], [0, 100, 40], [0, 0, 1]]))
    with pytest.raises(ValueError, match="dist"):
        CameraCalibration.model_validate(dict(base, dist=[0.1, 0.2, 0.3]))
    with pytest.raises(ValueError):
        CameraCalibration.model_validate(dict(base, t=[0, 0, float("nan")]))
