"""Offline tracking of recorded stereo frames: the opencv driver on an image sequence, the
``emns track`` command (image pair → JSON, recording → CSV), and the basler driver (pylon camera
emulation when pypylon is installed, a clear error otherwise)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from control.config import Config
from control.frames import n_from_angles
from control.tracking.drivers import BaslerStereoCamera, OpenCVStereoCamera
from control.tracking.tracker import StereoTracker
from control.twin.cameras import StereoRenderer
from server.cli import main

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory, config: Config) -> tuple[Path, np.ndarray]:
    from control.tracking.camera_model import StereoCalibration

    d = tmp_path_factory.mktemp("rec")
    ideal = config.cameras.render.model_copy(update={"calibration_error_px": 0.0, "artefact_on_magnet_prob": 0.0})
    r = StereoRenderer(StereoCalibration.from_config(config.cameras), ideal, seed=9)
    truth = []
    for k in range(8):
        n = n_from_angles(0.3 * np.sin(0.4 * k), 0.2 * np.cos(0.3 * k), np.eye(3))
        p = 0.01 * n
        left, right = r.render(k, p, n)
        cv2.imwrite(str(d / f"left_{k:04d}.png"), left)
        cv2.imwrite(str(d / f"right_{k:04d}.png"), right)
        truth.append(np.concatenate([p, n]))
    bl, br = r.background()
    cv2.imwrite(str(d / "bg_left.png"), bl)
    cv2.imwrite(str(d / "bg_right.png"), br)
    cams = {"left": config.cameras.left.model_dump(), "right": config.cameras.right.model_dump()}
    (d / "cameras.yaml").write_text(yaml.safe_dump(cams))
    return d, np.array(truth)


def test_opencv_driver_tracks_an_image_sequence(recording, config: Config) -> None:  # type: ignore[no-untyped-def]
    d, truth = recording
    from control.tracking.camera_model import StereoCalibration

    cam = OpenCVStereoCamera(config.cameras, left=str(d / "left_%04d.png"), right=str(d / "right_%04d.png"),
                             background_left=d / "bg_left.png", background_right=d / "bg_right.png", rate_hz=50.0)
    assert cam.connect().ok
    tr = StereoTracker(StereoCalibration.from_config(config.cameras), config.tracking)
    tr.set_background(*cam.background())
    k = 0
    while (f := cam.read_next()) is not None:
        assert f.index == k and f.t_capture_s == pytest.approx(k / 50.0)
        m = tr.track(f)
        assert m.valid, m.reason
        assert np.linalg.norm(m.p_h_m - truth[k, :3]) < 1e-4
        k += 1
    assert k == len(truth)
    cam.close()
    bad = OpenCVStereoCamera(config.cameras, left=str(d / "nothing_%04d.png"), right=str(d / "right_%04d.png"))
    status = bad.connect()
    assert not status.ok and "left" in status.message


def test_cli_track_pair_prints_json(recording, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    d, truth = recording
    rc = main(["track", "--cameras", str(d / "cameras.yaml"), "--left", str(d / "left_0003.png"),
               "--right", str(d / "right_0003.png"), "--background-left", str(d / "bg_left.png"),
               "--background-right", str(d / "bg_right.png")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] and out["reason"] == ""
    np.testing.assert_allclose(out["p_m"], truth[3, :3], atol=1e-4)
    assert np.dot(out["n"], truth[3, 3:]) > 0.9999
    assert out["reprojection_px"] < 1.0
    rc = main(["track", "--left", str(d / "missing.png"), "--right", str(d / "right_0003.png"),
               "--background-left", str(d / "bg_left.png"), "--background-right", str(d / "bg_right.png")])
    assert rc == 2 and "cannot read image" in capsys.readouterr().err


def test_cli_track_recording_writes_csv(recording, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    d, truth = recording
    out = tmp_path / "poses.csv"
    rc = main(["track", "--video-left", str(d / "left_%04d.png"), "--video-right", str(d / "right_%04d.png"),
               "--background-left", str(d / "bg_left.png"), "--background-right", str(d / "bg_right.png"),
               "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == len(truth)
    for row, tr in zip(rows, truth, strict=True):
        assert row["valid"] == "1"
        p = np.array([float(row[c]) for c in ("p_x_m", "p_y_m", "p_z_m")])
        assert np.linalg.norm(p - tr[:3]) < 1e-4
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["valid"] == len(truth)


def test_basler_driver(recording, config: Config) -> None:  # type: ignore[no-untyped-def]
    """With pypylon: two emulated cameras (PYLON_CAMEMU) replay the rendered pair and the tracker
    measures it; without pypylon: connect() raises an ImportError that says what to install."""
    d, truth = recording
    try:
        import pypylon  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pip install pypylon"):
            BaslerStereoCamera(config.cameras).connect()
        return
    script = f"""
import json, numpy as np
from control.config import load_config
from control.tracking.camera_model import StereoCalibration
from control.tracking.drivers import BaslerStereoCamera
from control.tracking.tracker import StereoTracker
cfg = load_config()
b = cfg.cameras.basler.model_copy(update={{
    "emulation_images_left": r"{d / 'left_0002.png'}", "emulation_images_right": r"{d / 'right_0002.png'}",
    "background_left": r"{d / 'bg_left.png'}", "background_right": r"{d / 'bg_right.png'}"}})
cam = BaslerStereoCamera(cfg.cameras.model_copy(update={{"basler": b}}))
st = cam.connect()
assert st.ok, st.message
f = cam.grab(1.0)
tr = StereoTracker(StereoCalibration.from_config(cfg.cameras), cfg.tracking)
tr.set_background(*cam.background())
m = tr.track(f)
cam.close()
print(json.dumps({{"valid": m.valid, "p": list(m.p_h_m), "shape": list(f.left.shape)}}))
"""
    env = dict(os.environ, PYLON_CAMEMU="2", PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["valid"] and out["shape"] == [1080, 1440]
    np.testing.assert_allclose(out["p"], truth[2, :3], atol=1e-4)
