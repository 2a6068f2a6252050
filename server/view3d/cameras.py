"""Each viewer's camera: presets framed on the tip, and following the tip as it moves.

Per browser (viser client): the wanted offset of the eye from the point looked at (m, W). A
preset sets it; it is re-sent until the browser reports that pose (a browser still setting up
its own default camera may drop the first one); once confirmed, the viewer's own orbit and zoom
(reported with the look-at point we sent) become the new offset, and following moves the
look-at point onto the tip while keeping that offset.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from server.view3d.geometry import camera_preset

log = logging.getLogger("emns.viser")

RESEND_S = 1.0        # an unconfirmed preset is sent again after this long
MOVE_M = 5e-4         # the tip must move this far before a following camera is moved
MATCH_M = 2e-3        # a reported camera within this of the wanted pose confirms it
OURS_M = 1e-3         # a reported look-at within this of one we sent is ours
OFFSET_RANGE_M = (0.02, 3.0)  # an orbit the viewer can have chosen (eye to tip); outside: not adopted
SENT_KEPT = 32        # look-at points remembered (the browser's reports lag our sends)


@dataclass
class FollowState:
    """One viewer's follow camera: the wanted eye offset (m, W) and what the browser confirmed."""

    offset_w: np.ndarray
    up_w: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    follow: bool = True
    confirmed: bool = False
    sent_w: deque = field(default_factory=lambda: deque(maxlen=SENT_KEPT))
    t_sent_s: float = -math.inf
    t_ours_s: float = -math.inf


def follow_step(v: FollowState, pos_w: np.ndarray, look_w: np.ndarray, tip_w: np.ndarray,
                now_s: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The (look_at, position) to send a following viewer now, or None; updates ``v``.

    The browser reports its camera (eye ``pos_w``, look-at ``look_w``, m, W). A report whose
    look-at is one we sent is ours: with the preset confirmed, its eye offset is the viewer's own
    orbit and zoom and is kept (if it is a plausible orbit). A report that is not ours for
    ``RESEND_S`` means the browser's camera was reset or panned away: the preset is unconfirmed
    and re-sent every ``RESEND_S`` until the browser reports it (docs/architecture.md §5).
    """
    ours = any(float(np.linalg.norm(look_w - s)) < OURS_M for s in v.sent_w)
    if ours:
        v.t_ours_s = now_s
        offset = pos_w - look_w
        if v.confirmed and OFFSET_RANGE_M[0] <= float(np.linalg.norm(offset)) <= OFFSET_RANGE_M[1]:
            v.offset_w = offset
    elif v.confirmed and now_s - max(v.t_ours_s, v.t_sent_s) >= RESEND_S:
        v.confirmed = False
    want_pos = tip_w + v.offset_w
    if float(np.linalg.norm(pos_w - want_pos)) < MATCH_M and float(np.linalg.norm(look_w - tip_w)) < MATCH_M:
        v.confirmed = True
        return None
    moved = not v.sent_w or float(np.linalg.norm(tip_w - v.sent_w[-1])) > MOVE_M
    if (v.confirmed and moved) or (not v.confirmed and now_s - v.t_sent_s >= RESEND_S):
        v.sent_w.append(tip_w.copy())
        v.t_sent_s = now_s
        return tip_w.copy(), want_pos
    return None


class ViewerCameras:
    """Camera presets and tip following for every connected viewer of a viser server."""

    def __init__(self, server, r_wh: np.ndarray, fov_rad: float, small_canvas_px: int) -> None:
        self.server = server
        self.r_wh = np.asarray(r_wh, float)
        self.fov_rad = fov_rad
        self.small_canvas_px = small_canvas_px
        self._viewers: dict[int, FollowState] = {}
        self._lock = threading.Lock()

    def connect(self, client, tip_w: np.ndarray) -> None:
        """A new viewer: the operator's view, following the tip; a small canvas minimises the panel."""
        self.preset(client, "follow", tip_w)
        minimised = []

        @client.camera.on_update
        def _(cam) -> None:
            # image_width is the drawing buffer (CSS px × the adaptive pixel ratio ≤ 1 under load)
            if not minimised and 0 < cam.image_width < self.small_canvas_px:
                minimised.append(True)
                client.gui.main_panel.minimize()
                log.info("viser: viewer %s has a %d px wide canvas: panel minimised", client.client_id,
                         cam.image_width)

    def disconnect(self, client) -> None:
        with self._lock:
            self._viewers.pop(client.client_id, None)

    def preset(self, client, name: str, tip_w: np.ndarray) -> None:
        pose = camera_preset(name, tip_w, self.r_wh)
        with self._lock:
            self._viewers[client.client_id] = FollowState(offset_w=pose.position_w - pose.look_at_w,
                                                         up_w=pose.up_w)

    def free(self, client) -> None:
        """Stop moving this viewer's camera (it stays where the viewer leaves it)."""
        with self._lock:
            v = self._viewers.get(client.client_id)
            if v is not None:
                v.follow = False

    def tick(self, now_s: float, tip_w: np.ndarray) -> None:
        """Send each following viewer the camera that keeps the tip where it looks."""
        clients = self.server.get_clients()
        with self._lock:
            viewers = list(self._viewers.items())
        for cid, v in viewers:
            client = clients.get(cid)
            if client is None or not v.follow:
                continue
            try:
                self._tick_one(client, v, now_s, np.asarray(tip_w, float))
            except AssertionError:
                pass                     # the browser has not reported its camera yet
            except Exception:
                log.exception("viser: camera update failed")

    def _tick_one(self, client, v: FollowState, now_s: float, tip_w: np.ndarray) -> None:
        cam = client.camera
        send = follow_step(v, np.asarray(cam.position, float), np.asarray(cam.look_at, float), tip_w, now_s)
        if send is not None:
            look_w, pos_w = send
            with client.atomic():
                cam.fov = self.fov_rad
                cam.up_direction = tuple(v.up_w)
                cam.look_at = tuple(look_w)
                cam.position = tuple(pos_w)
