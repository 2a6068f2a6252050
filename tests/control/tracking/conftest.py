"""Shared fixtures of the tracking tests: the shipped stereo calibration and a twin renderer."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config
from control.tracking.camera_model import StereoCalibration
from control.tracking.tracker import StereoTracker
from control.twin.cameras import StereoRenderer


@pytest.fixture(scope="session")
def calib(config: Config) -> StereoCalibration:
    return StereoCalibration.from_config(config.cameras)


@pytest.fixture(scope="session")
def renderer(config: Config, calib: StereoCalibration) -> StereoRenderer:
    # Ideal optics (no calibration error, no artefacts over the magnet): these tests measure the
    # tracker's algorithm; the realism knobs are measured in tests/control/twin/test_cameras.py.
    ideal = config.cameras.render.model_copy(update={"calibration_error_px": 0.0, "artefact_on_magnet_prob": 0.0})
    return StereoRenderer(calib, ideal, seed=7)


@pytest.fixture
def tracker(config: Config, calib: StereoCalibration, renderer: StereoRenderer) -> StereoTracker:
    tr = StereoTracker(calib, config.tracking)
    tr.set_background(*renderer.background())
    return tr


def unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)
