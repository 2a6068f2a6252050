"""The live console's attitude step on the default controllers (issue: defaults that work).

The server tests' ``emns serve`` (``tests/server/conftest.py``) on ``config/default.yaml``
(vessel preset, 100 Hz loop, designed gains with
integral action) under the harness's loaded-machine timing overlay, with the twin's pose
(``twin_pose``: the true pose delayed by the configured 4 ms camera latency and with the cameras'
noise, on the loop's clock) like every other live suite.  The image pose source is not used here:
its frames come from the camera worker process, whose delivery time depends on what else the
machine runs, and a fresh-clone run once saw the stepped tip oscillate at ~10 Hz there (the cause
is open, see docs/architecture.md §5); this test grades the control and the server's path.  The
operator claims, chooses attitude mode, holds the deadman and steps α from 0 to 5°.  Graded on
the twin's TRUE tip angle in telemetry (not the estimate) and on the loop's own clock (the
frames' ``t``), so a loaded machine slows the test, not the control: within 0.5° of 5° by 3 s
after the step, and there for the following second.
"""

from __future__ import annotations

from tests.harness import Driver, Server, Telemetry, auth

STEP_DEG = 5.0
SETTLE_S = 3.0
HOLD_S = 1.0
TOL_DEG = 0.5


def _put(server: Server, path: str, body: dict, token: str) -> None:
    r = server.http.put(path, json=body, headers=auth(token))
    assert r.status_code == 200, r.text


def test_attitude_step_settles_within_half_a_degree_in_3_s(server: Server) -> None:
    s = server
    tel = Telemetry(s)
    token = s.claim("stepper")
    drv = None
    try:
        _put(s, "/api/mode", {"mode": "attitude"}, token)
        _put(s, "/api/setpoint", {"alpha_deg": 0.0, "beta_deg": 0.0}, token)
        drv = Driver(s, token).start()                      # the deadman held at ~40 Hz
        f0 = s.wait_state(lambda f: f["state"] == "running" and f["mode"] == "attitude", timeout_s=60.0,
                          what="attitude mode running")
        tel.wait(lambda fr: fr and fr[-1]["t"] >= f0["t"] + 1.0, 120.0, "1 s at the zero set point")
        _put(s, "/api/setpoint", {"alpha_deg": STEP_DEG, "beta_deg": 0.0}, token)
        first = tel.wait(lambda fr: next((f for f in fr if abs(f["ref"]["alpha_deg"] - STEP_DEG) < 1e-9), None),
                         60.0, "the step in telemetry")
        t_step = first["t"]
        end = t_step + SETTLE_S + HOLD_S
        tel.wait(lambda fr: fr[-1]["t"] >= end + 0.05, 240.0, "telemetry 4 s after the step")
        window = [f for f in tel.snapshot() if t_step + SETTLE_S <= f["t"] <= end]
        assert not drv.errors, drv.errors
        states = {f["state"] for f in window}
        assert states == {"running"}, f"the deadman was not held through the window: {states}"
        assert len(window) >= 20, f"only {len(window)} frames in the graded second"
        err = [abs(f["truth"]["alpha_deg"] - STEP_DEG) for f in window]
        after = [f for f in tel.snapshot() if t_step <= f["t"] <= end]
        settled = next((f["t"] - t_step for i, f in enumerate(after)
                        if all(abs(g["truth"]["alpha_deg"] - STEP_DEG) <= TOL_DEG for g in after[i:])), None)
        ages = [f["tip"]["age_ms"] for f in after if f["tip"].get("age_ms") is not None]
        print(f"step 0 -> {STEP_DEG} deg: max |true error| over [{SETTLE_S:g}, {SETTLE_S + HOLD_S:g}] s "
              f"{max(err):.3f} deg, within {TOL_DEG} deg from {settled} s; estimate "
              f"{window[-1]['tip']['alpha_deg']:.3f} deg at the end; k_p "
              f"{window[-1]['controller']['kp_nm_per_rad']:.3g} N m/rad; {len(window)} frames; pose age max "
              f"{max(ages, default=float('nan')):.1f} ms")
        assert max(err) <= TOL_DEG
    finally:
        if drv is not None:
            drv.close()
        tel.close()
        s.release(token)
