"""Trial specs: the schema of docs/architecture.md §7.2 and its refusals."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from control.trials import TrialSpec, load_spec


def test_presets_validate() -> None:
    from pathlib import Path

    for p in sorted(Path("config/trials").glob("*.yaml")):
        spec = load_spec(p)
        assert spec.name == p.stem


@pytest.mark.parametrize("bad", [
    {"name": "x", "controller": "manual"},                                   # manual needs a torque profile
    {"name": "x", "tip_distance_m": 0.4, "tip_position_m": [0, 0, 0.4]},
    {"name": "x", "realtime": True, "environment": "water"},                 # live system keeps its own
    {"name": "x", "realtime": True, "tip_distance_m": 0.437},
    {"name": "x", "current_limit_a": float("nan")},
    {"name": "x", "bogus": 1},
    {"name": "../etc"},
    {"name": "x", "realtime": True, "physiology": {"enabled": True}},      # the batch twin's physiology
    {"name": "x", "realtime": True, "repetitive": {"period_source": "estimated"}},
    {"name": "x", "physiology": {"enabled": True, "heart_rate_bpm": 500}},
    {"name": "x", "repetitive": {"period_source": "guessed"}},
])
def test_bad_specs_rejected(bad: dict) -> None:
    with pytest.raises(ValidationError):
        TrialSpec.model_validate(bad)


def test_realtime_spec_without_batch_fields_is_fine() -> None:
    assert TrialSpec.model_validate({"name": "live", "realtime": True, "duration_s": 3}).realtime


def test_physiology_and_period_source_reach_the_batch_config() -> None:
    from control.trials import spec_config

    spec = load_spec("config/trials/physio_cerebral.yaml")
    cfg = spec_config(spec)
    assert cfg.twin.physiology.enabled and cfg.twin.physiology.heart_rate_bpm == 72.0
    assert cfg.controllers.repetitive.period_source == "estimated"
    plain = spec_config(load_spec("config/trials/alpha_437mm.yaml"))
    assert not plain.twin.physiology.enabled and plain.controllers.repetitive.period_source == "reference"
