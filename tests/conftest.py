"""Shared fixtures: the shipped configuration and field model."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import Config, load_config
from control.magnetics import MpemModel, load_mpem


@pytest.fixture(scope="session")
def config() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def navion(config: Config) -> MpemModel:
    return load_mpem(config.resolve(config.magnetics.model_file))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
