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


@pytest.mark.parametrize(("overlay", "safety", "want_ms"), [
    ({"pose_rate_hz": 15}, None, 138.0),                             # 2 / 15 Hz + 4 ms latency = 137.3 -> 138
    ({}, None, 100.0),                                               # 100 Hz: 24 ms floor, the default holds
    ({"pose_rate_hz": 15, "pose_source": "twin_pose"}, None, 100.0), # the ideal pose comes every period
    ({"pose_rate_hz": 15}, 250.0, 250.0),                            # a longer configured limit is kept
])
def test_a_slow_pose_tolerates_one_missed_frame(overlay: dict, safety: float | None, want_ms: float,
                                                tmp_path) -> None:
    """With 15 Hz cameras one rejected frame leaves a 2/15 s gap: the batch pose-loss limit is
    at least two frame periods plus the camera latency (closed form), never lowered."""
    from control.trials import spec_config

    spec = TrialSpec.model_validate({"name": "slow_pose", "environment": "vessel", "tip_distance_m": 0.437,
                                     "controller": "attitude", "duration_s": 1.0,
                                     "reference": {"axis": "alpha", "amplitude_deg": 4.0, "frequency_hz": 0.5},
                                     **overlay})
    overlays = []
    if safety is not None:
        (tmp_path / "safety.yaml").write_text(f"safety: {{pose_loss_ms: {safety}}}\n")
        overlays.append(tmp_path / "safety.yaml")
    cfg = spec_config(spec, overlays)
    assert cfg.safety.pose_loss_ms == want_ms
    if spec.pose_source != "twin_pose":
        gap_ms = 2e3 / cfg.cameras.rate_hz + 1e3 * cfg.cameras.latency_s
        assert cfg.safety.pose_loss_ms >= gap_ms
