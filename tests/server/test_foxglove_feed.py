"""The server builds each telemetry frame's Foxglove messages once (``server/foxglove_bridge.py``,
``FoxgloveFeed``) and the Foxglove server and the live recording take the same bytes: one build
per published frame (counted at ``frame_messages``), none when nobody consumes them.  The server
state runs in this process without a loop; the frames are a real runtime's, offered as the hub
does (``ServerState.on_frame_bytes``) at 100 Hz of loop time."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

import control.foxglove_messages as fm
from control.config import Config
from control.runtime import build_runtime
from control.telemetry import encode_frame
from server.config import load_app_config
from server.foxglove_bridge import FoxgloveBridge
from server.state import ServerState
from tests.harness import free_port

N_FRAMES = 100          # 1 s of loop time at 100 Hz


@pytest.fixture(scope="module")
def wire_frames(config: Config) -> list[bytes]:
    rt = build_runtime(config, seed=3, realtime=False, preset="water")
    try:
        return [encode_frame(rt.step()) for _ in range(N_FRAMES)]
    finally:
        rt.close()


def test_each_frame_is_built_once_for_the_foxglove_server_and_the_recording(
        tmp_path: Path, wire_frames: list[bytes], monkeypatch: pytest.MonkeyPatch) -> None:
    builds: list[int] = []
    real = fm.frame_messages

    def counted(frame, *a, **k):
        builds.append(frame["seq"])
        return real(frame, *a, **k)

    monkeypatch.setattr(fm, "frame_messages", counted)
    cfg = load_app_config(extra={"server": {"record_dir": str(tmp_path), "viser_enabled": False, "record_live": True,
                                            "record_foxglove": True, "foxglove_port": free_port(),
                                            "foxglove_max_hz": 20.0}})
    st = ServerState(cfg, start_loop=False)
    assert st.foxglove_feed is not None
    t0 = 1.7e9
    st.on_frame_bytes(0, t0 - 1.0, wire_frames[0])             # nobody consumes yet: nothing is built
    assert builds == [] and st.foxglove_feed.built == 0
    st.start_recording()
    st.foxglove = FoxgloveBridge(st.foxglove_feed.static, port=cfg.server.foxglove_port)
    published: list[fm.EncodedFrame] = []
    publish = st.foxglove.publish
    st.foxglove.publish = lambda enc: (published.append(enc), publish(enc))
    try:
        for k, data in enumerate(wire_frames):
            st.on_frame_bytes(k, t0 + 0.01 * k, data)
    finally:
        st.foxglove.stop()
        st.recorder.close()
        st.trials.close()
        st.registry.close()
    # 1 s at 20 Hz: every 5th frame, built once and published once
    built = st.foxglove_feed.built
    assert built == 20 and len(builds) == built, (builds, built)
    assert [e.seq for e in published] == builds and st.foxglove.published == len(builds)
    # the recording holds the very messages the Foxglove server published, at the loop's publish times
    with open(st.recorder.path, "rb") as fh:
        reader = make_reader(fh)
        tf = [(m.log_time, m.data) for _s, c, m in reader.iter_messages(topics=["/tf"])]
    assert tf == [(e.t_ns, e.topics["/tf"][0][2]) for e in published]
    assert {e.t_ns for e in published} <= {int((t0 + 0.01 * k) * 1e9) for k in range(N_FRAMES)}
