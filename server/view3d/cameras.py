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
from dataclasses import dataclass, field

import numpy as np

from server.view3d.geometry import camera_preset

log = logging.getLogger("emns.viser")

RESEND_S = 1.0        # an unconfirmed preset is sent again after this long
MOVE_M = 5e-4         # the tip must move this far before a following camera is moved
MATCH_M = 2e-3        # a reported camera within this of the wanted pose confirms it


@dataclass
class _Viewer:
    follow: bool = True
    offset_w: np.ndarray | None = None
    up_w: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    confirmed: bool = False
    look_sent_w: np.ndarray | None = None
    t_sent_s: float = -math.inf


class ViewerCameras:
    """Camera presets and tip following for every connected viewer of a viser server."""

    def __init__(self, server, r_wh: np.ndarray, fov_rad: float, small_canvas_px: int) -> None:
        self.server = server
        self.r_wh = np.asarray(r_wh, float)
        self.fov_rad = fov_rad
        self.small_canvas_px = small_canvas_px
        self._viewers: dict[int, _Viewer] = {}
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
            self._viewers[client.client_id] = _Viewer(offset_w=pose.position_w - pose.look_at_w, up_w=pose.up_w)

    def free(self, client) -> None:
        """Stop moving this viewer's camera (it stays where the viewer leaves it)."""
        with self._lock:
            v = self._viewers.setdefault(client.client_id, _Viewer())
            v.follow = False

    def tick(self, now_s: float, tip_w: np.ndarray) -> None:
        """Send each following viewer the camera that keeps the tip where it looks."""
        clients = self.server.get_clients()
        with self._lock:
            viewers = list(self._viewers.items())
        for cid, v in viewers:
            client = clients.get(cid)
            if client is None or not v.follow or v.offset_w is None:
                continue
            try:
                self._tick_one(client, v, now_s, np.asarray(tip_w, float))
            except AssertionError:
                pass                     # the browser has not reported its camera yet
            except Exception:
                log.exception("viser: camera update failed")

    def _tick_one(self, client, v: _Viewer, now_s: float, tip_w: np.ndarray) -> None:
        cam = client.camera
        pos, look = np.asarray(cam.position, float), np.asarray(cam.look_at, float)
        fresh = v.look_sent_w is not None and float(np.linalg.norm(look - v.look_sent_w)) < 1e-3
        if v.confirmed and fresh:
            v.offset_w = pos - look                      # the viewer's own orbit and zoom
        want_pos = tip_w + v.offset_w
        if float(np.linalg.norm(pos - want_pos)) < MATCH_M and float(np.linalg.norm(look - tip_w)) < MATCH_M:
            v.confirmed = True
            return
        moved = v.look_sent_w is None or float(np.linalg.norm(tip_w - v.look_sent_w)) > MOVE_M
        if (v.confirmed and moved) or (not v.confirmed and now_s - v.t_sent_s >= RESEND_S):
            with client.atomic():
                cam.fov = self.fov_rad
                cam.up_direction = tuple(v.up_w)
                cam.look_at = tuple(tip_w)
                cam.position = tuple(want_pos)
            v.look_sent_w, v.t_sent_s = tip_w.copy(), now_s
