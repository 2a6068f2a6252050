"""Routing of the pose-source switch and the fluoroscopy frames (``server/routes/fluoro.py``) in
process, without a loop: who may switch, what a bad body gets, and that a refused switch changes
nothing (the configuration read back); the pose-loss rule of a switch against its closed form."""

from __future__ import annotations

from fastapi.testclient import TestClient

from control.config import load_config_dict
from control.fluoroscopy.config import FluoroscopyConfig
from server.fluoro import config_with_pose_source


def test_switch_needs_the_seat_a_valid_body_and_a_running_loop(client: TestClient) -> None:
    before = client.get("/api/config").json()
    assert client.post("/api/pose_source", json={"pose_source": "fluoroscopy"}).status_code == 401
    tok = client.post("/api/operator/claim", json={"name": "a"}).json()["token"]
    h = {"Authorization": f"Bearer {tok}"}
    for body, field in (({"pose_source": "xray"}, "pose_source"), ({"pose_source": "fluoroscopy", "x": 1}, "x"),
                        ({}, "pose_source")):
        r = client.post("/api/pose_source", json=body, headers=h)
        assert r.status_code == 422 and field in r.json()["detail"], r.text
    r = client.post("/api/pose_source", json={"pose_source": "fluoroscopy"}, headers=h)
    assert r.status_code == 409 and "not running" in r.json()["detail"]
    st = client.get("/api/pose_source").json()
    assert st["switch_allowed"] is False and "not running" in st["refusal"]
    assert client.get("/api/config").json() == before
    r = client.get("/api/fluoro/frame")
    assert r.status_code == 409 and "not fluoroscopy" in r.json()["detail"]
    assert client.get("/api/fluoro/frame?after=-1").status_code == 422


def test_fluoroscopy_raises_the_pose_loss_limit_and_leaving_restores_it() -> None:
    d = load_config_dict()
    fl = FluoroscopyConfig()
    floor = -(-(1e3 / fl.frame_rate_hz + 1e3 * fl.latency_s + 1e3 / fl.frame_rate_hz) // 1)   # ceil, closed form
    on = config_with_pose_source(d, "fluoroscopy", 100.0)
    assert on["loop"]["pose_source"] == "fluoroscopy" and on["safety"]["pose_loss_ms"] == floor == 194.0
    assert config_with_pose_source(d, "fluoroscopy", 400.0)["safety"]["pose_loss_ms"] == 400.0
    off = config_with_pose_source(on, "images", 100.0)
    assert off["loop"]["pose_source"] == "images" and off["safety"]["pose_loss_ms"] == 100.0
    assert d["loop"]["pose_source"] != "fluoroscopy"                     # the input is not changed
