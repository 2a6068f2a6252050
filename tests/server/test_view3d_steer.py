"""Click-to-steer's pure parts (server/view3d/steer.py): the seat pairing, the gate on the newest
frame, and the pointed direction's setpoint against control.frames and control.reachability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import load_config
from control.frames import n_from_angles
from control.reachability import setpoint_reach
from server.view3d.frame import view_frame
from server.view3d.steer import REQUEST_TTL_S, SteerPairing, steer_refusal, steer_target
from tests.server.test_view3d_geometry import _headroom_frame

CFG = load_config()
R_WH = np.asarray(CFG.world_from_holder.rotation, float)
TIP = np.array([0.0, 0.0, 0.437])
K = 4.0e4


def _frame(alpha_rad: float = 0.05, beta_rad: float = -0.03, **over) -> dict:
    n = n_from_angles(alpha_rad, beta_rad, R_WH)
    f = _headroom_frame(n, TIP)
    f["tip"].update(alpha_deg=math.degrees(alpha_rad), beta_deg=math.degrees(beta_rad))
    f.update({"state": "running", "mode": "attitude", "owner": "operator",
              "operator": {"seq": 5, "enable": True, "cmd_age_ms": 20.0}, "ref": {"alpha_deg": 0.0, "beta_deg": 0.0}})
    f.update(over)
    return f


def test_pairing_codes_one_paired_viewer_and_expiry() -> None:
    p = SteerPairing()
    c1, c2 = p.request(1, now_s=0.0), p.request(2, now_s=0.0)
    assert c1 != c2 and len(c1) == 4 and c1.isdigit()
    assert {x["code"] for x in p.pending(now_s=1.0)} == {c1, c2} and p.paired() is None
    with pytest.raises(KeyError):
        p.pair("99999", "tok", "op", now_s=1.0)
    assert p.pair(c2, "tok-a", "alice", now_s=1.0) == 2
    assert p.token_of(2) == "tok-a" and p.token_of(1) is None
    assert p.paired() == {"code": c2, "operator": "alice"}
    assert [x["code"] for x in p.pending(now_s=1.0)] == [c1]
    p.pair(c1, "tok-b", "bob", now_s=2.0)                     # one steering viewer at a time
    assert p.token_of(2) is None and p.token_of(1) == "tok-b"
    c3 = p.request(3, now_s=0.0)
    with pytest.raises(KeyError):
        p.pair(c3, "tok", "op", now_s=REQUEST_TTL_S + 1.0)     # a request lapses
    p.unpair()
    assert p.paired() is None and p.state_of(1) == (None, False)
    p.request(4)
    p.unpair(4)
    assert p.state_of(4) == (None, False)


@pytest.mark.parametrize(("over", "why"), [
    ({"state": "estop"}, "e-stop latched"), ({"state": "fault"}, "fault latched"),
    ({"owner": None}, "does not hold the currents"), ({"owner": "trial"}, "does not hold the currents"),
    ({"mode": "manual"}, "attitude mode"),
    ({"operator": {"seq": 1, "enable": False, "cmd_age_ms": 10.0}}, "deadman"),
    ({"operator": {"seq": 1, "enable": True, "cmd_age_ms": 400.0}}, "deadman"),
    ({"operator": {"seq": 1, "enable": True, "cmd_age_ms": None}}, "deadman"),
])
def test_steering_needs_seat_currents_attitude_and_deadman(over: dict, why: str) -> None:
    assert steer_refusal(view_frame(_frame(), 45.0), 250.0) is None
    assert why in steer_refusal(view_frame(_frame(**over), 45.0), 250.0)


def test_pointed_direction_becomes_the_setpoint_reach_classifies() -> None:
    f = view_frame(_frame(), 45.0)
    for a_sp, b_sp in ((0.04, -0.02), (0.1, 0.05), (-0.3, 0.4), (0.9, -0.6)):
        u = n_from_angles(a_sp, b_sp, R_WH)
        a, b, reach, why = steer_target(u, f, R_WH, K)
        assert (a, b) == pytest.approx((math.degrees(a_sp), math.degrees(b_sp)), abs=1e-9)
        ref = setpoint_reach(f.tip_deg[0], f.tip_deg[1], a, b, R_WH, f.tau_body_nm, K, f.headroom.directions_w,
                             f.headroom.torque_max_nm, f.headroom.torque_max_pinv_nm)
        assert reach.reach == ref.reach and reach.fraction == pytest.approx(ref.fraction)
        assert (why is None) == (ref.reach != "unreachable")
        if why is not None:
            assert "unreachable" in why and "×" in why                  # shown, not clipped
    # near the present angle: reachable; far: beyond the headroom (K 4e4 rad/N m: 1° needs ~0.44 µN m)
    assert steer_target(n_from_angles(0.06, -0.03, R_WH), f, R_WH, K)[3] is None
    assert "unreachable" in steer_target(n_from_angles(0.9, -0.6, R_WH), f, R_WH, K)[3]
    # behind the holder: outside ±90°
    back = -n_from_angles(0.0, 0.0, R_WH)
    assert "range" in steer_target(back, f, R_WH, K)[3]
    assert "no identified plant" in steer_target(n_from_angles(0.06, 0.0, R_WH), f, R_WH, None)[3]
    no_hr = view_frame({**_frame(), "headroom": None}, 45.0)
    assert "no headroom" in steer_target(n_from_angles(0.06, 0.0, R_WH), no_hr, R_WH, K)[3]


def test_pairing_routes_need_the_seat_and_a_waiting_viewer(client) -> None:
    """``/api/view3d/steer`` over the app in process, with a real ViserView (steering on) plugged
    in: token required, 409 without a 3D view, 422 for a malformed code, 404 for one no viewer
    shows; pairing binds the viewer to the claim's token; unpair ends it."""
    from server.view3d import ViserView
    from server.view3d.steer import SteerHooks
    from tests.server.test_routing import claim, state_of

    assert client.get("/api/view3d/steer").status_code == 401
    h = claim(client)
    r = client.get("/api/view3d/steer", headers=h)
    assert r.status_code == 409 and "no 3D view" in r.json()["detail"]
    st = state_of(client)
    st.viser = ViserView(CFG, lambda: None, port=0,
                         steer=SteerHooks(verify=st.claims.verify, submit=lambda c: {"ok": False}, deadman_ms=250.0,
                                          k_rad_per_nm=K))
    try:
        assert client.get("/api/view3d/steer", headers=h).json() == {"pending": [], "paired": None}
        assert client.post("/api/view3d/steer/pair", json={"code": "12a4"}, headers=h).status_code == 422
        code = st.viser.steering.pairing.request(7)               # viewer 7 pressed "Steer from this view"
        other = "0000" if code != "0000" else "0001"
        assert client.post("/api/view3d/steer/pair", json={"code": other}, headers=h).status_code == 404
        assert client.get("/api/view3d/steer", headers=h).json()["pending"][0]["code"] == code
        r = client.post("/api/view3d/steer/pair", json={"code": code}, headers={"Authorization": "Bearer nope"})
        assert r.status_code == 403 and st.viser.steering.pairing.token_of(7) is None
        assert client.post("/api/view3d/steer/pair", json={"code": code}, headers=h).status_code == 200
        assert st.viser.steering.pairing.token_of(7) == h["Authorization"].split()[1]
        assert client.get("/api/view3d/steer", headers=h).json() == {
            "pending": [], "paired": {"code": code, "operator": "alice", "age_s": None}}
        assert any(e["kind"] == "view3d_paired" for e in client.get("/api/events").json()["events"])
        assert client.post("/api/view3d/steer/unpair", headers=h).status_code == 200
        assert st.viser.steering.pairing.paired() is None
    finally:
        st.viser.stop()
        st.viser = None
