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
])
def test_bad_specs_rejected(bad: dict) -> None:
    with pytest.raises(ValidationError):
        TrialSpec.model_validate(bad)


def test_realtime_spec_without_batch_fields_is_fine() -> None:
    assert TrialSpec.model_validate({"name": "live", "realtime": True, "duration_s": 3}).realtime
