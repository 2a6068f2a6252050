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
    return StereoRenderer(calib, config.cameras.render, seed=7)


@pytest.fixture
def tracker(config: Config, calib: StereoCalibration, renderer: StereoRenderer) -> StereoTracker:
    tr = StereoTracker(calib, config.tracking)
    tr.set_background(*renderer.background())
    return tr


def unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)
