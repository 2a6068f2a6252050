"""The 3D view's follow camera (server/view3d/cameras.py) as a pure state machine: a browser's
camera reports in, the camera to send out; each case is a scripted browser with a known answer."""

from __future__ import annotations

import numpy as np

from server.view3d.cameras import RESEND_S, FollowState, follow_step

TIP = np.array([0.0, 0.0, 0.437])
OFFSET = np.array([-0.3, -0.2, 0.49])
DEFAULT_EYE, DEFAULT_LOOK = np.array([3.0, 3.0, 3.0]), np.zeros(3)   # a browser's own default camera
DT = 0.1


def _confirmed(t0: float = 0.0) -> tuple[FollowState, float]:
    v = FollowState(offset_w=OFFSET.copy())
    sent = follow_step(v, DEFAULT_EYE, DEFAULT_LOOK, TIP, t0)
    assert sent is not None
    look, eye = sent
    assert np.allclose(look, TIP) and np.allclose(eye, TIP + OFFSET)
    assert follow_step(v, eye, look, TIP, t0 + DT) is None and v.confirmed
    return v, t0 + DT


def test_preset_is_resent_until_the_browser_reports_it() -> None:
    v = FollowState(offset_w=OFFSET.copy())
    sends = [t for t in np.arange(0.0, 3.05, DT) if follow_step(v, DEFAULT_EYE, DEFAULT_LOOK, TIP, float(t))]
    assert len(sends) == 4 and np.allclose(np.diff(sends), RESEND_S) and not v.confirmed


def test_the_viewers_own_orbit_is_kept_while_following() -> None:
    v, t = _confirmed()
    orbit = np.array([0.1, -0.4, 0.2])
    assert follow_step(v, TIP + orbit, TIP, TIP, t + DT) is None
    assert np.allclose(v.offset_w, orbit)
    tip2 = TIP + np.array([0.0, 0.01, 0.0])
    look, eye = follow_step(v, TIP + orbit, TIP, tip2, t + 2 * DT)
    assert np.allclose(look, tip2) and np.allclose(eye, tip2 + orbit)


def test_a_camera_reset_after_confirmation_is_recovered() -> None:
    """The CI failure: the browser's camera jumped to its default after the preset was confirmed,
    the tip stood still, and the view never sent its camera again."""
    v, t = _confirmed()
    sends = []
    for k in range(1, 40):
        now = t + k * DT
        sent = follow_step(v, DEFAULT_EYE, DEFAULT_LOOK, TIP, now)
        if sent is not None:
            sends.append(now)
            assert np.allclose(sent[0], TIP) and np.allclose(sent[1], TIP + OFFSET)
    assert sends, "the reset camera was never corrected"
    assert sends[0] - t <= 2 * RESEND_S + 1e-9
    assert np.allclose(v.offset_w, OFFSET), "the default camera's offset must not be adopted"


def test_an_implausible_reported_orbit_is_not_adopted() -> None:
    v, t = _confirmed()
    follow_step(v, TIP + np.array([3.0, 3.0, 2.6]), TIP, TIP, t + DT)
    assert np.allclose(v.offset_w, OFFSET)


def test_lagging_reports_while_the_tip_moves_keep_the_camera_following() -> None:
    """Reports are of the camera sent two ticks earlier: every tick still sends, never unconfirms."""
    v, t = _confirmed()
    history = [(TIP + OFFSET, TIP)] * 2
    for k in range(1, 60):
        tip = TIP + np.array([0.0, 0.002 * k, 0.0])
        eye, look = history[-2]
        sent = follow_step(v, eye, look, tip, t + k * DT)
        assert sent is not None and v.confirmed, k
        history.append((sent[1], sent[0]))
