"""``POST /api/tune/design``: a proposal with margins, never applied; refusals for a poor fit,
margins below target and bad bodies."""

from __future__ import annotations

import math

import pytest

from control.controllers.design import ESTIMATOR_MODELS, Loop, Plant, design_controller, lifted
from server.tune_jobs import MAX_REQUEST_STATES

WATER = {"K_rad_per_nm": 8.3e5, "K_rad_per_nm_se": 1.0e4, "f0_hz": 2.9, "f0_hz_se": 0.02, "damping": 0.40,
         "damping_se": 0.01, "delay_s": 0.015, "delay_s_se": 0.0005, "sigma_ratio_median": 1.1}


def test_design_proposes_the_rule_s_gains(client):
    r = client.post("/api/tune/design", json=WATER)
    assert r.status_code == 200, r.text
    body = r.json()
    want = design_controller(Plant(8.3e5, 2.9, 0.40, 0.015), Loop(pose_rate_hz=100.0))
    assert body["acceptable"] is True and body["problems"] == []
    assert body["kp_nm_per_rad"] == pytest.approx(want.attitude.kp_nm_per_rad)
    assert body["gain_margin_db"] >= 6.0
    assert body["overlay"]["controllers"]["repetitive"]["window"] == want.repetitive.window
    assert body["integral"]["ki_nm_per_rad_s"] == pytest.approx(want.integral.ki_nm_per_rad_s)
    assert body["integral"]["time_constant_s"] == pytest.approx(1.0)
    # a proposal only: the server's configuration is untouched
    cfg = client.get("/api/config").json()
    assert cfg["controllers"]["attitude"]["kp_nm_per_rad"] is None


def test_design_refuses_a_poor_fit(client):
    r = client.post("/api/tune/design", json={**WATER, "damping_se": 0.5})
    assert r.status_code == 200
    body = r.json()
    assert body["acceptable"] is False
    assert any("poor fit: damping" in p for p in body["problems"])


def test_design_at_15hz_is_for_the_slower_pose(client):
    body = client.post("/api/tune/design", json={**WATER, "pose_rate_hz": 15}).json()
    want = design_controller(Plant(8.3e5, 2.9, 0.40, 0.015), Loop(pose_rate_hz=15.0))
    assert body["pose_rate_hz"] == 15.0
    assert body["kp_nm_per_rad"] == pytest.approx(want.attitude.kp_nm_per_rad)


@pytest.mark.parametrize("bad", [{"K_rad_per_nm": -1.0}, {"f0_hz": "fast"}, {"extra": 1}, {"delay_s": 2.0},
                                 {"delay_s": 0.42}, {"pose_latency_s": 0.3}])
def test_design_rejects_bad_bodies(client, bad):
    r = client.post("/api/tune/design", json={**WATER, **bad})
    assert r.status_code == 422
    assert r.json()["detail"]


@pytest.mark.parametrize("corner", [
    {"K_rad_per_nm": 1.0}, {"K_rad_per_nm": 1e10}, {"f0_hz": 0.05}, {"f0_hz": 500.0}, {"damping": 1e-4},
    {"damping": 20.0}, {"delay_s": 0.0}, {"delay_s": 0.25}, {"pose_rate_hz": 1.0}, {"pose_latency_s": 0.25},
    {"K_rad_per_nm": 1e10, "f0_hz": 500.0, "damping": 1e-4, "delay_s": 0.25, "pose_rate_hz": 1.0},
])
def test_design_answers_every_plant_in_range(client, corner):
    """Every plant inside the accepted ranges gets a proposal (or a 422 naming why not), never a 500;
    a margin that does not exist (no crossing) is null, not inf."""
    r = client.post("/api/tune/design", json={**WATER, **corner})
    assert r.status_code in (200, 422), r.text
    if r.status_code == 200:
        body = r.json()
        assert body["gain_margin_db"] is None or math.isfinite(body["gain_margin_db"])


def test_design_refuses_a_loop_too_large_to_design_per_request(client):
    """A delay that needs more lifted states than a request may cost is refused before any design
    (it would hold the server for minutes); the one just inside is designed."""
    big = {"delay_s": 0.2, "pose_latency_s": 0.06, "pose_rate_hz": 7.5}
    n = max(lifted(Plant(8.3e5, 2.9, 0.40, 0.2, 0.06), Loop(pose_rate_hz=7.5), m).n for m in ESTIMATOR_MODELS)
    assert n > MAX_REQUEST_STATES
    r = client.post("/api/tune/design", json={**WATER, **big})
    assert r.status_code == 422 and f"{n} states" in r.json()["detail"], r.text
    ok = {"delay_s": 0.13, "pose_latency_s": 0.06, "pose_rate_hz": 15}
    assert client.post("/api/tune/design", json={**WATER, **ok}).status_code == 200


def test_design_refuses_denormal_plants(client):
    tiny = {"K_rad_per_nm": 5e-324, "f0_hz": 5e-324, "damping": 5e-324}
    r = client.post("/api/tune/design", json={**WATER, **tiny})
    assert r.status_code == 422 and "K_rad_per_nm" in r.text
