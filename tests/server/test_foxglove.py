"""``emns serve --foxglove-port``: Foxglove's own client (npm ``@foxglove/ws-protocol``, run with
Node) sees the advertised channels with Foxglove's well-known schemas and receives live messages on
each; no client-publish capability is offered; the live recording carries the ``foxglove.*``
schemas beside the JSON channels."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.records import Schema
from mcap.stream_reader import StreamReader

from tests.harness import ROOT, Server

CLIENT = ROOT / "tests" / "server" / "foxglove_client"
EXPECTED = {
    "/tf": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate", "/scene/static": "foxglove.SceneUpdate",
    "/log": "foxglove.Log", "/angles": "emns.angles", "/currents": "emns.currents",
    "/field_torque": "emns.field_torque", "/allocation": "emns.allocation", "/timing": "emns.timing",
}


@pytest.fixture(scope="module")
def fox_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("fox"), foxglove=True)
    try:
        yield s
    finally:
        s.stop()


def _subscribe(port: int, duration_ms: int) -> dict:
    node = shutil.which("node")
    assert node is not None, "Node.js is needed for Foxglove's client (make test installs it)"
    assert (CLIENT / "node_modules" / "@foxglove" / "ws-protocol").is_dir(), "run `make foxglove-client`"
    p = subprocess.run([node, str(CLIENT / "subscribe.js"), f"ws://127.0.0.1:{port}", str(duration_ms)],
                       capture_output=True, text=True, timeout=duration_ms / 1000 + 60, cwd=CLIENT)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_foxglove_client_sees_every_channel_live(fox_server: Server) -> None:
    client_done = threading.Event()

    def churn() -> None:
        """Claims and releases make runtime events (/log gets messages) for as long as the client
        runs: a fixed two, a second after the start, came before a client that took seconds to
        start and subscribe on a loaded machine (a CI failure: no message on /log)."""
        while not client_done.wait(0.5):
            fox_server.release(fox_server.claim("fox-test"))

    t = threading.Thread(target=churn)
    t.start()
    try:
        summary = _subscribe(fox_server.foxglove_port, 5000)
    finally:
        client_done.set()
        t.join()
    assert summary["errors"] == [], summary["errors"]
    assert summary["protocol"] == "foxglove.sdk.v1"
    assert summary["serverInfo"]["name"] == "emns-console"
    assert not {"clientPublish", "services", "parameters"} & set(summary["serverInfo"]["capabilities"])
    chans = {c["topic"]: c for c in summary["channels"]}
    for topic, schema in EXPECTED.items():
        assert topic in chans, f"{topic} not advertised: {sorted(chans)}"
        assert chans[topic]["schemaName"] == schema
        assert chans[topic]["messages"] > 0, f"no message on {topic}: {chans[topic]}"
    assert chans["/tf"]["encoding"] == "protobuf" and chans["/angles"]["encoding"] == "json"
    assert chans["/tf"]["messages"] >= 30                 # ~20 Hz for 5 s subscribed, on a loaded machine
    sample = chans["/currents"]["sample"]
    assert len(sample["cmd_a"]) == 3 and sample["limit_a"] > 0
    health = fox_server.health()
    assert health["loop"]["alive"] is True


def test_live_recording_carries_foxglove_schemas(fox_server: Server) -> None:
    live = sorted((fox_server.record_dir / "live").glob("session-*.mcap"))
    assert live, "no live recording"
    time.sleep(1.2)                                       # past a flush
    names: set[str] = set()
    reader = StreamReader(io.BytesIO(Path(live[-1]).read_bytes()), skip_magic=False)
    try:
        for rec in reader.records:
            if isinstance(rec, Schema):
                names.add(rec.name)
    except Exception:           # the file is still being written: stop at its last whole record
        pass
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "emns.TelemetryFrame"} <= names, names
