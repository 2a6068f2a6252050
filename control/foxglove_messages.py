"""Telemetry frames as Foxglove's well-known messages, for the live Foxglove server and for MCAP
recordings (docs/architecture.md §7.4).

One function turns one wire telemetry frame (the JSON dict of ``control.telemetry``) into the
messages of every Foxglove topic, so the live server and a recording show the same thing:

- ``/tf`` (``foxglove.FrameTransforms``): ``world → holder`` (configured), ``holder → tip``
  (estimated) and ``world → tip_true`` (the twin's truth);
- ``/scene`` (``foxglove.SceneUpdate``): the tip magnet and arrows for the field b and the torque τ,
  drawn at a fixed length so their direction reads at every distance (magnitudes in
  ``/field_torque``);
- ``/scene/static`` (``foxglove.SceneUpdate``): coil cover, coils and the vessel phantom, re-sent
  once a second for late subscribers;
- JSON plot topics: ``/angles`` (α, β estimated, measured, true, and set-points, deg),
  ``/currents`` (commanded, measured, pinv per coil and the limit, A), ``/field_torque`` (‖b‖ mT,
  τ µN m, field–dipole angle deg), ``/allocation`` (method, residuals, constraint active, solve
  time), ``/timing`` (compute, period error, overruns, section times);
- ``/log`` (``foxglove.Log``): faults when they latch or clear, and runtime events.

``encode_frame_messages`` builds and serialises one frame's messages once (``EncodedFrame``), so
the live Foxglove server and the server's recordings share them (``server/foxglove_bridge.py``).

Frames: W is the world frame at the coil cover (z into the workspace), H the holder, ``tip`` the
body frame B of the magnet (z along n), all in metres (docs/architecture.md §2).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove import Schema
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Log,
    LogLevel,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from foxglove.messages import Point3 as FgPoint3

from control.config import Config
from control.frames import RigidTransform, frame_from_axis, quaternion_wxyz

WORLD, HOLDER, TIP, TIP_TRUE = "world", "holder", "tip", "tip_true"
ARROW_LENGTH_M = 0.03
"""Drawn length of the b and τ arrows (m): normalised, so the direction reads at every distance."""
MAGNET_LENGTH_M = 9e-3
MAGNET_DIAMETER_M = 0.6e-3
COIL_COLOURS = ((0.86, 0.31, 0.24), (0.27, 0.67, 0.35), (0.27, 0.43, 0.86))

JSON_TOPICS: dict[str, dict[str, Any]] = {
    "/angles": {"alpha_deg": "number", "beta_deg": "number", "alpha_ref_deg": "number", "beta_ref_deg": "number",
                "meas_alpha_deg": "number", "meas_beta_deg": "number", "true_alpha_deg": "number",
                "true_beta_deg": "number", "valid": "boolean"},
    "/currents": {"cmd_a": "array", "meas_a": "array", "pinv_a": "array", "limit_a": "number"},
    "/field_torque": {"b_mt": "number", "tau_body_unm": "array", "tau_unm": "number",
                      "field_dipole_deg": "number"},
    "/allocation": {"method": "string", "residual_rel": "number", "clip_residual_rel": "number",
                    "active_constraint": "boolean", "pinv_violation": "boolean", "solve_us": "number"},
    "/timing": {"compute_ms": "number", "period_ms": "number", "period_error_ms": "number", "overruns": "integer",
                "sections_us": "object"},
}
"""Plot topics: field → JSON type (every field's unit is in its name)."""


@functools.cache
def json_schema(topic: str) -> Schema:
    """The JSON Schema of one plot topic, as a Foxglove ``Schema``."""
    props = {k: {"type": [t, "null"]} if t != "array" else {"type": "array", "items": {"type": ["number", "null"]}}
             for k, t in JSON_TOPICS[topic].items()}
    body = {"title": "emns" + topic.replace("/", "."), "type": "object", "properties": props}
    return Schema(name=body["title"], encoding="jsonschema", data=json.dumps(body).encode())


@dataclass(frozen=True)
class SceneStatic:
    """What does not change during a session: frames and geometry in W (m)."""

    world_from_holder: RigidTransform
    coils: tuple[tuple[str, np.ndarray, np.ndarray], ...]
    """(name, centre in W, unit axis in W) per coil."""
    vessel_vertices_w: np.ndarray | None = None
    vessel_faces: np.ndarray | None = None
    cover_radius_m: float = 0.25

    @staticmethod
    def from_config(cfg: Config) -> SceneStatic:
        from control.magnetics import load_mpem

        model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
        m2w = cfg.mpem_to_world
        coils = []
        for c in model.coils:
            axis = m2w.apply_vector(c.directions.mean(axis=0))
            coils.append((c.name, m2w.apply(c.positions_m.mean(axis=0)), axis / np.linalg.norm(axis)))
        verts = faces = None
        vessel_cfg = getattr(getattr(cfg, "twin", None), "vessel", None)
        if vessel_cfg is not None:
            from control.twin.vessel import VesselTree

            v_h, faces = VesselTree.from_config(vessel_cfg).tube_mesh(segments=8, step_m=0.004)
            verts = cfg.world_from_holder.apply(v_h)
        return SceneStatic(cfg.world_from_holder, tuple(coils), verts, faces)


@dataclass
class FrameDiff:
    """What the previous frame had, so faults and events are logged once (not every frame)."""

    faults: set[str] = field(default_factory=set)
    last_event_t: float = -math.inf


def _ts(t_unix_s: float) -> Timestamp:
    sec = math.floor(t_unix_s)
    return Timestamp(sec=int(sec), nsec=int((t_unix_s - sec) * 1e9))


def _pose(p: np.ndarray, r: np.ndarray) -> Pose:
    w, x, y, z = quaternion_wxyz(r)
    return Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=Quaternion(x=x, y=y, z=z, w=w))


def _tf(ts: Timestamp, parent: str, child: str, t: RigidTransform) -> FrameTransform:
    w, x, y, z = quaternion_wxyz(t.rotation)
    p = t.translation_m
    return FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                          rotation=Quaternion(x=x, y=y, z=z, w=w))


def _vec(v: Any, n: int = 3) -> np.ndarray | None:
    if v is None or len(v) != n or any(x is None for x in v):
        return None
    a = np.asarray(v, dtype=float)
    return a if np.all(np.isfinite(a)) else None


def _arrow(entity_id: str, ts: Timestamp, p_w: np.ndarray, d_w: np.ndarray,
           rgb: tuple[float, float, float]) -> SceneEntity | None:
    norm = float(np.linalg.norm(d_w))
    if norm == 0.0:
        return None
    r = frame_from_axis(d_w / norm, column=0)  # Foxglove arrows point along their pose's +x
    arrow = ArrowPrimitive(pose=_pose(p_w, r), shaft_length=0.75 * ARROW_LENGTH_M, shaft_diameter=1e-3,
                           head_length=0.25 * ARROW_LENGTH_M, head_diameter=3e-3,
                           color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0))
    return SceneEntity(timestamp=ts, frame_id=WORLD, id=entity_id, arrows=[arrow], metadata=[],
                       frame_locked=False)


def static_scene(static: SceneStatic, t_unix_s: float) -> SceneUpdate:
    """Coil cover, coils and the vessel phantom, in W."""
    ts = _ts(t_unix_s)
    ents = [SceneEntity(timestamp=ts, frame_id=WORLD, id="cover", cylinders=[CylinderPrimitive(
        pose=_pose(np.array([0.0, 0.0, -0.002]), np.eye(3)),
        size=Vector3(x=2 * static.cover_radius_m, y=2 * static.cover_radius_m, z=0.004),
        bottom_scale=1.0, top_scale=1.0, color=Color(r=0.8, g=0.8, b=0.84, a=0.5))])]
    for k, (name, centre, axis) in enumerate(static.coils):
        rgb = COIL_COLOURS[k % 3]
        ents.append(SceneEntity(timestamp=ts, frame_id=WORLD, id=f"coil_{k}_{name}", cylinders=[CylinderPrimitive(
            pose=_pose(centre, frame_from_axis(axis)), size=Vector3(x=0.18, y=0.18, z=0.12), bottom_scale=1.0,
            top_scale=1.0, color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=0.45))]))
    if static.vessel_vertices_w is not None and static.vessel_faces is not None:
        pts = [FgPoint3(x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in static.vessel_vertices_w]
        ents.append(SceneEntity(timestamp=ts, frame_id=WORLD, id="vessel", triangles=[TriangleListPrimitive(
            pose=_pose(np.zeros(3), np.eye(3)), points=pts, color=Color(r=0.78, g=0.35, b=0.35, a=0.35),
            indices=[int(i) for i in static.vessel_faces.ravel()])]))
    return SceneUpdate(entities=ents)


def frame_messages(frame: dict[str, Any], static: SceneStatic, t_unix_s: float,
                   diff: FrameDiff | None = None) -> dict[str, Any]:
    """Topic → message (a Foxglove message, a JSON dict, or a list of ``Log``) for one wire frame."""
    ts = _ts(t_unix_s)
    tip = frame.get("tip") or {}
    ref = frame.get("ref") or {}
    truth = frame.get("truth") or {}
    cur = frame.get("currents") or {}
    fld = frame.get("field") or {}
    tq = frame.get("torque") or {}
    out: dict[str, Any] = {}

    tfs = [_tf(ts, WORLD, HOLDER, static.world_from_holder)]
    p_w, n_w = _vec(tip.get("p")), _vec(tip.get("n"))
    r_wb = None
    if p_w is not None and n_w is not None and np.linalg.norm(n_w) > 0:
        r_wb = frame_from_axis(n_w)
        tfs.append(_tf(ts, HOLDER, TIP, static.world_from_holder.inverse().compose(RigidTransform(r_wb, p_w))))
    tp, tn = _vec(truth.get("p")), _vec(truth.get("n"))
    if tp is not None and tn is not None and np.linalg.norm(tn) > 0:
        tfs.append(_tf(ts, WORLD, TIP_TRUE, RigidTransform(frame_from_axis(tn), tp)))
    out["/tf"] = FrameTransforms(transforms=tfs)

    ents: list[SceneEntity] = []
    b_w = _vec(fld.get("b"))
    tau_b = _vec(tq.get("cmd_body_nm"), 2)
    if r_wb is not None and p_w is not None:
        ents.append(SceneEntity(timestamp=ts, frame_id=TIP, id="magnet", cylinders=[CylinderPrimitive(
            pose=_pose(np.zeros(3), np.eye(3)), size=Vector3(x=MAGNET_DIAMETER_M * 3, y=MAGNET_DIAMETER_M * 3,
                                                             z=MAGNET_LENGTH_M),
            bottom_scale=1.0, top_scale=1.0, color=Color(r=0.15, g=0.15, b=0.15, a=1.0))]))
        if b_w is not None and (e := _arrow("field_b", ts, p_w, b_w, (0.12, 0.47, 0.9))) is not None:
            ents.append(e)
        if tau_b is not None:
            tau_w = r_wb[:, 0] * tau_b[0] + r_wb[:, 1] * tau_b[1]
            if (e := _arrow("torque", ts, p_w, tau_w, (0.9, 0.55, 0.12))) is not None:
                ents.append(e)
    out["/scene"] = SceneUpdate(entities=ents)

    out["/angles"] = {"alpha_deg": tip.get("alpha_deg"), "beta_deg": tip.get("beta_deg"),
                      "alpha_ref_deg": ref.get("alpha_deg"), "beta_ref_deg": ref.get("beta_deg"),
                      "meas_alpha_deg": tip.get("meas_alpha_deg"), "meas_beta_deg": tip.get("meas_beta_deg"),
                      "true_alpha_deg": truth.get("alpha_deg"), "true_beta_deg": truth.get("beta_deg"),
                      "valid": tip.get("valid")}
    out["/currents"] = {"cmd_a": cur.get("cmd"), "meas_a": cur.get("meas"), "pinv_a": cur.get("pinv"),
                        "limit_a": cur.get("limit")}
    out["/field_torque"] = {
        "b_mt": None if b_w is None else float(np.linalg.norm(b_w) * 1e3),
        "tau_body_unm": None if tau_b is None else [float(x * 1e6) for x in tau_b],
        "tau_unm": None if tau_b is None else float(np.linalg.norm(tau_b) * 1e6),
        "field_dipole_deg": fld.get("field_dipole_deg")}
    alloc = frame.get("allocation") or {}
    out["/allocation"] = {"method": alloc.get("method"), "residual_rel": tq.get("residual_rel"),
                          "clip_residual_rel": tq.get("clip_residual_rel"),
                          "active_constraint": alloc.get("active_constraint"),
                          "pinv_violation": alloc.get("pinv_violation"), "solve_us": alloc.get("solve_us")}
    tim = frame.get("timing") or {}
    out["/timing"] = {"compute_ms": tim.get("compute_ms"), "period_ms": tim.get("period_ms"),
                      "period_error_ms": tim.get("period_error_ms"), "overruns": tim.get("overruns"),
                      "sections_us": tim.get("sections_us") or {}}

    logs: list[Log] = []
    if diff is not None:
        codes = {str(f.get("code")): f for f in frame.get("faults") or []}
        for code in sorted(set(codes) - diff.faults):
            logs.append(Log(timestamp=ts, level=LogLevel.Error, message=f"{code}: {codes[code].get('message', '')}",
                            name="emns.supervisor", file="", line=0))
        for code in sorted(diff.faults - set(codes)):
            logs.append(Log(timestamp=ts, level=LogLevel.Info, message=f"{code} cleared", name="emns.supervisor",
                            file="", line=0))
        diff.faults = set(codes)
        for ev in frame.get("events") or []:
            t_ev = float(ev.get("t", -math.inf))
            if t_ev > diff.last_event_t:
                diff.last_event_t = t_ev
                logs.append(Log(timestamp=ts, level=LogLevel.Info, message=f"{ev.get('code')}: {ev.get('message')}",
                                name="emns.runtime", file="", line=0))
    out["/log"] = logs
    return out


def log_line(t_unix_s: float, message: str, name: str, error: bool = False) -> Log:
    """One ``/log`` entry (``foxglove.Log``) at Unix time ``t_unix_s`` (s) from the logger ``name``."""
    return Log(timestamp=_ts(t_unix_s), level=LogLevel.Error if error else LogLevel.Info, message=message,
               name=name, file="", line=0)


def encoded(topic: str, msg: Any) -> list[tuple[Schema, str, bytes]]:
    """(schema, message encoding, bytes) of one topic's message(s), as an MCAP writer stores them:
    Foxglove messages as protobuf with their own schema, plot topics as JSON with ``json_schema``."""
    if isinstance(msg, dict):
        return [(json_schema(topic), "json", json.dumps(_clean(msg), allow_nan=False).encode())]
    items = msg if isinstance(msg, list) else [msg]
    return [(type(m).get_schema(), "protobuf", m.encode()) for m in items]


@dataclass(frozen=True)
class EncodedFrame:
    """One telemetry frame's Foxglove messages, built and serialised once for every consumer."""

    seq: int
    """The frame's ``seq``."""
    t_ns: int
    """Unix time (ns) the messages are stamped and logged with: the loop's publish time."""
    topics: dict[str, list[tuple[Schema, str, bytes]]]
    """Topic → (schema, message encoding, bytes) per message (``encoded``; ``/log`` may be empty)."""


def encode_frame_messages(frame: dict[str, Any], static: SceneStatic, t_ns: int,
                          diff: FrameDiff | None = None) -> EncodedFrame:
    """``frame_messages`` at ``t_ns``, each topic's messages serialised (``encoded``)."""
    msgs = frame_messages(frame, static, t_ns * 1e-9, diff)
    return EncodedFrame(int(frame.get("seq", -1)), int(t_ns), {topic: encoded(topic, m) for topic, m in msgs.items()})


def _clean(x: Any) -> Any:
    """Non-finite floats become null (JSON has no inf/nan)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


__all__ = ["JSON_TOPICS", "EncodedFrame", "FrameDiff", "SceneStatic", "encode_frame_messages", "encoded",
           "frame_messages", "json_schema", "log_line", "static_scene"]
