"""Telemetry → Foxglove messages: transforms recompose to the frame's pose, arrows point along b
and τ, JSON topics carry the frame's numbers, faults are logged once, and everything encodes."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from control.config import Config
from control.foxglove_messages import FrameDiff, SceneStatic, encoded, frame_messages, static_scene
from control.frames import RigidTransform
from control.runtime import build_runtime


def _wire(frame) -> dict:
    if isinstance(frame, dict):
        return json.loads(json.dumps(frame))
    from control.telemetry import frame_to_wire

    return frame_to_wire(frame)


@pytest.fixture(scope="module")
def frames(config: Config) -> list[dict]:
    rt = build_runtime(config, seed=3, realtime=False, preset="water")
    out = []
    rt.submit({"type": "claim", "owner": "trial"}, "trial")
    for k in range(60):
        if k == 5:
            rt.submit({"type": "mode", "mode": "manual"}, "trial")
        if k >= 5:
            rt.submit({"type": "command", "seq": k, "enable": True, "torque_body_nm": [1e-7, -5e-8],
                       "advancer_mm_s": 0.0}, "trial")
        out.append(_wire(rt.step()))
    rt.close()
    return out


@pytest.fixture(scope="module")
def static(config: Config) -> SceneStatic:
    return SceneStatic.from_config(config)


def decode(msg):
    """Decode a Foxglove message with protobuf's own runtime, from the schema it carries."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = type(msg).get_schema()
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cls.FromString(msg.encode())


def _rt(tf) -> RigidTransform:
    q = tf.rotation
    from scipy.spatial.transform import Rotation

    r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    return RigidTransform(r, np.array([tf.translation.x, tf.translation.y, tf.translation.z]))


def test_transforms_recompose_to_the_tip_pose(frames: list[dict], static: SceneStatic) -> None:
    f = frames[-1]
    msgs = frame_messages(f, static, 1.7e9)
    tfs = {(t.parent_frame_id, t.child_frame_id): t for t in decode(msgs["/tf"]).transforms}
    w_h = _rt(tfs[("world", "holder")])
    h_t = _rt(tfs[("holder", "tip")])
    w_t = w_h.compose(h_t)
    assert np.allclose(w_t.translation_m, f["tip"]["p"], atol=1e-9)
    assert np.allclose(w_t.rotation[:, 2], f["tip"]["n"], atol=1e-6)       # tip z axis = n
    assert np.allclose(w_h.translation_m, static.world_from_holder.translation_m)
    tt = _rt(tfs[("world", "tip_true")])
    assert np.allclose(tt.rotation[:, 2], f["truth"]["n"], atol=1e-6)


def test_arrows_point_along_field_and_torque(frames: list[dict], static: SceneStatic) -> None:
    from scipy.spatial.transform import Rotation

    f = next(fr for fr in reversed(frames) if np.linalg.norm(fr["field"]["b"]) > 0)
    ents = {e.id: e for e in decode(frame_messages(f, static, 1.7e9)["/scene"]).entities}
    q = ents["field_b"].arrows[0].pose.orientation
    x_axis = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()[:, 0]
    b = np.asarray(f["field"]["b"])
    assert np.allclose(x_axis, b / np.linalg.norm(b), atol=1e-6)
    q = ents["torque"].arrows[0].pose.orientation
    x_axis = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()[:, 0]
    n = np.asarray(f["tip"]["n"])
    assert abs(x_axis @ n) < 1e-6                                   # the body torque is ⟂ n
    assert "magnet" in ents


def test_json_topics_carry_the_frame(frames: list[dict], static: SceneStatic) -> None:
    f = frames[-1]
    m = frame_messages(f, static, 1.7e9)
    assert m["/angles"]["alpha_deg"] == f["tip"]["alpha_deg"]
    assert m["/angles"]["true_alpha_deg"] == f["truth"]["alpha_deg"]
    assert m["/currents"]["cmd_a"] == f["currents"]["cmd"]
    assert m["/field_torque"]["b_mt"] == pytest.approx(np.linalg.norm(f["field"]["b"]) * 1e3)
    assert m["/timing"]["overruns"] == f["timing"]["overruns"]


def test_faults_are_logged_once_and_cleared(frames: list[dict], static: SceneStatic) -> None:
    f = dict(frames[-1])
    diff = FrameDiff(last_event_t=1e9)
    faulted = {**f, "faults": [{"code": "pose_loss", "message": "no pose", "t": 1.0}]}
    first = frame_messages(faulted, static, 1.7e9, diff)["/log"]
    again = frame_messages(faulted, static, 1.7e9, diff)["/log"]
    cleared = frame_messages({**f, "faults": []}, static, 1.7e9, diff)["/log"]
    assert [decode(lg).message for lg in first] == ["pose_loss: no pose"]
    assert again == []
    assert [decode(lg).message for lg in cleared] == ["pose_loss cleared"]


def test_everything_encodes_into_an_mcap(frames: list[dict], static: SceneStatic) -> None:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    topics = {"/scene/static": static_scene(static, 1.7e9), **frame_messages(frames[-1], static, 1.7e9, FrameDiff())}
    n = 0
    for topic, msg in topics.items():
        for schema, enc, data in encoded(topic, msg):
            if schema.name not in schemas:
                schemas[schema.name] = w.register_schema(schema.name, schema.encoding, schema.data)
            if topic not in channels:
                channels[topic] = w.register_channel(topic, enc, schemas[schema.name])
            w.add_message(channels[topic], 0, data, 0)
            n += 1
    w.finish()
    buf.seek(0)
    names = {s.name for s, _c, _m in make_reader(buf).iter_messages()}
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "emns.angles", "emns.currents"} <= names
    assert n >= 8
