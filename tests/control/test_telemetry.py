"""The telemetry frame (docs/architecture.md §7.4): one definition, its JSON Schema, the wire keys."""

from __future__ import annotations

import dataclasses
import json
import math

import jsonschema
import numpy as np

from control.config import config_from_dict, deep_merge, load_config_dict
from control.runtime import build_runtime
from control.telemetry import TelemetryFrame, encode_frame, envelope_json_schema, frame_json_schema

# The wire keys of the first wire format, which recordings, the console and clients read.
WIRE_KEYS = {
    "": {"seq", "t", "state", "mode", "owner", "faults", "hold_reason", "tip", "ref", "currents", "field", "torque",
         "allocation", "advancer", "thermal", "timing", "operator", "controller", "trial", "truth", "events",
         "headroom"},
    "tip": {"p", "n", "alpha_deg", "beta_deg", "valid", "age_ms", "reason", "reprojection_px", "meas_alpha_deg",
            "meas_beta_deg", "meas_t"},
    "ref": {"alpha_deg", "beta_deg"},
    "currents": {"cmd", "meas", "pinv", "limit"},
    "field": {"b", "g", "field_dipole_deg"},
    "torque": {"cmd_body_nm", "residual_rel", "clip_residual_rel", "force_moment_ratio"},
    "allocation": {"method", "active_constraint", "pinv_violation", "solve_us"},
    "advancer": {"speed_mm_s", "insertion_mm", "cmd_mm_s"},
    "thermal": {"i2t_frac"},
    "timing": {"period_ms", "compute_ms", "overruns", "sections_us", "period_error_ms"},
    "operator": {"seq", "enable", "cmd_age_ms"},
    "truth": {"p", "n", "alpha_deg", "beta_deg", "cardiac_phase", "heart_period_s", "respiratory_phase"},
}


def _frames(n: int = 40, overlay: dict | None = None) -> list[TelemetryFrame]:
    cfg = config_from_dict(deep_merge(deep_merge(load_config_dict(), {"loop": {"pose_source": "twin_pose"}}),
                                      overlay or {}))
    rt = build_runtime(cfg, seed=0, realtime=False, preset="water")
    rt.backend.twin.place_tip(np.array([0.0, 0.0, 0.30]))
    assert rt.submit({"type": "claim", "owner": "operator"}, source="server")["ok"]
    out = []
    for k in range(n):
        if k == 2:
            assert rt.submit({"type": "mode", "mode": "manual"})["ok"]
        if k >= 3:
            assert rt.submit({"type": "command", "seq": k, "enable": True, "torque_body_nm": [0.0, 5e-7]})["ok"]
        rt.clock.sleep_until(rt.clock.now() + rt.period_s)
        out.append(rt.step())
    rt.close()
    return out


def test_encoded_frames_validate_against_the_published_schema() -> None:
    schema = frame_json_schema()
    validator = jsonschema.Draft202012Validator(schema)
    frames = _frames()
    assert frames[-1].state == "running" and max(map(abs, frames[-1].currents.cmd_a)) > 0.1
    for f in frames:
        wire = json.loads(encode_frame(f))
        validator.validate(wire)
    last = json.loads(encode_frame(frames[-1]))
    for part, keys in WIRE_KEYS.items():
        obj = last if not part else last[part]
        assert set(obj) == keys, part
    with_headroom = [json.loads(encode_frame(f))["headroom"] for f in frames if f.headroom is not None]
    assert with_headroom and set(with_headroom[-1]) == {"t", "directions_w", "torque_max_nm", "torque_max_pinv_nm",
                                                         "coil_margin_a"}
    assert last["t"] == frames[-1].t_s and last["currents"]["cmd"] == list(frames[-1].currents.cmd_a)
    assert set(last["timing"]["sections_us"]) == {"read", "track", "estimate", "control", "allocate", "safety",
                                                  "write", "telemetry"}


def test_every_field_is_documented_with_its_wire_key() -> None:
    schema = frame_json_schema()
    defs = schema["$defs"]
    for name, sub in [("TelemetryFrame", schema), *defs.items()]:
        for key, prop in sub["properties"].items():
            assert prop.get("description"), f"{name}.{key} has no docstring"
    env = envelope_json_schema()
    assert set(env["properties"]) == {"type", "loop_wall_t", "server_t"}


def test_non_finite_values_go_out_as_null() -> None:
    f = _frames(3)[-1]
    bad = dataclasses.replace(f, tip=dataclasses.replace(f.tip, alpha_deg=math.nan, p_w_m=(math.inf, 0.0, 0.0)))
    wire = json.loads(encode_frame(bad))
    assert wire["tip"]["alpha_deg"] is None and wire["tip"]["p"] == [None, 0.0, 0.0]
