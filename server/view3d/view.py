"""The viser 3D view (view-only, its own port): coils, cover, phantom, guidewire, tip, n, b, τ.

Static scene (world frame W, metres): the coil cover (a disc at z_W = 0), the three coils placed
from the calibration (each coil's MPEM source positions and mean direction, transformed with
``cfg.mpem_to_world``) with their names outside the cover, the vessel phantom
(``control.twin.vessel`` tube mesh, if the twin config has one), the registered camera frusta
and the workspace box.  Dynamic part, refreshed at ≤ ``max_hz`` from the newest telemetry frame
in its own thread (it only reads ``latest()``, never blocks the loop or the server): the
guidewire, a tip marker, the tip direction n with a trail of its recent directions, the field b
and the commanded torque τ as arrows whose length is logarithmic in the magnitude (the values
are in the legend panel), per-coil current gauges (|i| against the limit) in the legend, and the
torque headroom (telemetry ``headroom``) as two closed rings around the tip in the plane ⟂ n,
constrained and pinv allocation, whose radius along each direction is the largest realisable
torque at ``RING_RADIUS_REF_M`` per ``controllers.manual.max_torque_nm`` (the legend states
the scale), redrawn at ``RING_HZ``.

The panel's controls move this viewer's own camera (presets, follow the tip).  Nothing on this
port commands the system unless the operator pairs a viewer with the seat: then a click or drag
on the direction sphere around the tip sets the attitude setpoint (``server/view3d/steer.py``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from control.config import Config
from control.frames import RigidTransform
from control.frames import quaternion_wxyz as wxyz_from_matrix
from server.frame_follower import FrameFollower
from server.view3d.cameras import ViewerCameras
from server.view3d.frame import ViewFrame, view_frame
from server.view3d.geometry import (
    PRESETS,
    arrow_length_m,
    box_edges_w,
    camera_preset,
    coil_label_positions_w,
    coil_placements,
    frame_from_z,
    guidewire_points,
    headroom_ring_segments,
    ring_scale_m_per_nm,
    torque_world,
)
from server.view3d.legend import legend_html, ring_legend_html
from server.view3d.steer import SteerHooks, ViewSteering

log = logging.getLogger("emns.viser")

COIL_COLOURS = [(220, 80, 60), (70, 170, 90), (70, 110, 220)]
VECTOR_COLOURS = {"n": (255, 226, 80), "b": (60, 150, 255), "tau": (255, 120, 30)}
# headroom ring: constrained (nullspace) and pinv allocation, colours nothing else in the scene uses
RING_COLOURS = {"constrained": (0, 230, 190), "pinv": (170, 120, 255)}
RING_RADIUS_REF_M = 0.06          # ring radius at the operator's torque limit (manual.max_torque_nm)
RING_HZ = 20.0                    # ring redraw rate (≤ max_hz; the loop recomputes it at 20 Hz)
TIP_MARKER_RGB = (255, 0, 255)    # a colour nothing else in the scene uses (tests find the tip by it)
TIP_MARKER_RADIUS_M = 0.005
N_ARROW_M = 0.05                  # drawn length of the tip direction n
ARROW_MIN_M, ARROW_MAX_M = 0.02, 0.07
B_REF_T = 10e-3                   # b arrow: full length at ≥ 10 mT, shortest at 0.1 mT
TRAIL_S, TRAIL_DT_S = 3.0, 0.1    # tip-direction trail: last 3 s, one sample per 0.1 s
CAMERA_FOV_RAD = math.radians(50.0)   # vertical field of view of the presets
CAMERA_HZ, LEGEND_HZ = 10.0, 5.0  # camera follow and legend refresh rates (≤ max_hz)
SMALL_CANVAS_PX = 720             # below this canvas width the panel starts minimised
PRESET_LABELS = {"Follow tip": "follow", "Top": "top", "Side α": "side_alpha", "Side β": "side_beta"}
FREE_LABEL = "Free"


class ViserView:
    """A view-only viser server fed by ``latest()`` (the newest telemetry frame dict or None)."""

    def __init__(self, cfg: Config, latest: Callable[[], dict | None], host: str = "127.0.0.1",
                 port: int = 8080, max_hz: float = 30.0, steer: SteerHooks | None = None) -> None:
        import viser

        self.cfg = cfg
        self.latest = latest
        self.max_hz = max_hz
        self.server = viser.ViserServer(host=host, port=port, label="emns-console 3D", verbose=False)
        self.server.gui.configure_theme(dark_mode=True, show_share_button=False, control_width="small")
        self.server.gui.main_panel.dock_right()      # beside the canvas: it never hides the tip
        self.server.gui.main_panel.set_width(240)
        self.port = self.server.get_port()
        self.url = f"http://{host}:{self.port}"
        self.world_from_holder: RigidTransform = cfg.world_from_holder
        self.r_wh = np.asarray(self.world_from_holder.rotation, float)
        self.tau_ref_nm = float(cfg.controllers.manual.max_torque_nm)
        self.ring_m_per_nm = ring_scale_m_per_nm(self.tau_ref_nm, RING_RADIUS_REF_M)
        self._follower = FrameFollower("viser-view", latest, self.update, max_hz)
        self._lock = threading.Lock()
        self.cameras = ViewerCameras(self.server, self.r_wh, CAMERA_FOV_RAD, SMALL_CANVAS_PX)
        self._tip_w = np.asarray(self.world_from_holder.translation_m, float)   # until a pose arrives
        self._trail: deque[np.ndarray] = deque(maxlen=round(TRAIL_S / TRAIL_DT_S) + 1)
        self._t_trail = self._t_camera = self._t_legend = self._t_ring = -math.inf
        self.ring_draws = 0
        self.updates = 0
        self._build_static()
        self._build_dynamic()
        self._build_gui()
        self.steering = None if steer is None else ViewSteering(steer, self.r_wh, self._newest)
        self._t_steer = -math.inf
        self._set_initial_camera()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    # -- static scene --
    def _build_static(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_frame("/world", axes_length=0.05, axes_radius=0.0015)
        sc.add_cylinder("/cover", radius=0.25, height=0.004, color=(200, 200, 210), opacity=0.5,
                        position=(0.0, 0.0, -0.002))
        placements = coil_placements(self.cfg)
        self.coil_names = [f"coil {k}" for k in range(len(placements))]
        label_w = coil_label_positions_w([c for _, c, _ in placements], radius_m=0.2, z_m=0.0)
        for k, (_name, centre, axis) in enumerate(placements):
            sc.add_cylinder(f"/coils/{k}", radius=0.09, height=0.12, color=COIL_COLOURS[k % 3], opacity=0.5,
                            wxyz=wxyz_from_matrix(frame_from_z(axis)), position=tuple(centre))
            sc.add_label(f"/coil_labels/{k}", self.coil_names[k], position=tuple(label_w[k]),
                         anchor="center-center")
        # workspace box (the paper's trials: 0.3 – 0.55 m from the cover)
        sc.add_line_segments("/workspace", box_edges_w(np.array([0.0, 0.0, 0.45]), 0.3).astype(np.float32),
                             colors=(70, 70, 78), thickness=1.0, thickness_units="screen")
        self._add_vessel()
        self._add_cameras()

    def _add_vessel(self) -> None:
        vessel_cfg = getattr(getattr(self.cfg, "twin", None), "vessel", None)
        if vessel_cfg is None:
            log.info("viser: no vessel phantom in the configuration; skipped")
            return
        try:
            from control.twin.vessel import VesselTree

            v_h, faces = VesselTree.from_config(vessel_cfg).tube_mesh()
        except Exception as exc:
            log.info("viser: vessel mesh unavailable (%s); skipped", exc)
            return
        v_w = self.world_from_holder.apply(v_h)
        self.server.scene.add_mesh_simple("/vessel", v_w.astype(np.float32), faces.astype(np.uint32),
                                          color=(200, 90, 90), opacity=0.3, side="double")

    def _add_cameras(self) -> None:
        cams = getattr(self.cfg, "cameras", None)
        for side in ("left", "right"):
            cal = getattr(cams, side, None)
            if cal is None:
                continue
            r = np.asarray(cal.R, float)
            t = np.asarray(cal.t, float)
            world_from_cam = self.world_from_holder.compose(RigidTransform(r.T, -r.T @ t))
            fy = float(np.asarray(cal.K, float)[1, 1])
            self.server.scene.add_camera_frustum(
                f"/cameras/{side}", fov=2.0 * math.atan(cal.height / (2.0 * fy)), aspect=cal.width / cal.height,
                scale=0.02, thickness=1.0, thickness_units="screen", color=(90, 90, 90),
                wxyz=wxyz_from_matrix(world_from_cam.rotation),
                position=tuple(world_from_cam.translation_m))

    # -- dynamic scene --
    # Nodes are created once and then only their properties are set (creating a viser node costs
    # ~1.5 ms, a property update ~0.1 ms and nothing when the value is unchanged).
    def _build_dynamic(self) -> None:
        sc = self.server.scene
        z = np.zeros((1, 2, 3), dtype=np.float32)
        self._guidewire = sc.add_spline_catmull_rom("/guidewire", np.zeros((2, 3)), thickness=2.0,
                                                    thickness_units="screen", color=(170, 170, 170), visible=False)
        self._tip = sc.add_icosphere("/tip", radius=TIP_MARKER_RADIUS_M, color=TIP_MARKER_RGB, visible=False)
        arrow = {"shaft_radius": 0.0015, "head_radius": 0.004, "head_length": 0.012, "visible": False}
        self._n_arrow = sc.add_arrows("/tip_n", z, colors=VECTOR_COLOURS["n"], **arrow)
        self._b_arrow = sc.add_arrows("/field_b", z, colors=VECTOR_COLOURS["b"], **arrow)
        self._tau_arrow = sc.add_arrows("/torque", z, colors=VECTOR_COLOURS["tau"], **arrow)
        n_seg = self._trail.maxlen - 1
        fade = np.linspace(0.15, 1.0, n_seg)[:, None, None] * np.array(VECTOR_COLOURS["n"], float)[None, None, :]
        self._trail_colours = np.repeat(fade, 2, axis=1).astype(np.uint8)
        self._trail_line = sc.add_line_segments("/tip_trail", np.zeros((n_seg, 2, 3), np.float32),
                                                colors=self._trail_colours, thickness=3.0,
                                                thickness_units="screen", visible=False)
        ring = np.zeros((36, 2, 3), np.float32)
        self._rings = {k: sc.add_line_segments(f"/headroom/{k}", ring, colors=rgb, thickness=4.0,
                                               thickness_units="screen", visible=False)
                       for k, rgb in RING_COLOURS.items()}

    def _build_gui(self) -> None:
        gui = self.server.gui
        self._view_buttons = gui.add_button_group("View", [*PRESET_LABELS, FREE_LABEL])
        self._view_buttons.on_click(self._on_view_button)
        n = len(self.coil_names)
        self._legend = gui.add_html(self._legend_text(0.0, 0.0, [0.0] * n, self.cfg.coils.current_limit_a))

    def _legend_text(self, b_mt: float, tau_un_m: float, currents_a: list[float], limit_a: float,
                     headroom_un_m: tuple[float, float] | None = None) -> str:
        return (legend_html(b_mt, tau_un_m, currents_a, limit_a, self.coil_names, COIL_COLOURS, VECTOR_COLOURS,
                            TRAIL_S)
                + ring_legend_html(RING_COLOURS, self.ring_m_per_nm * 1e-3, headroom_un_m))

    # -- cameras --
    def _set_initial_camera(self) -> None:
        pose = camera_preset("follow", self._tip_w, self.r_wh)
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = tuple(pose.position_w), tuple(pose.look_at_w), tuple(pose.up_w)
        cam.fov = CAMERA_FOV_RAD

    def _tip_now(self) -> np.ndarray:
        with self._lock:
            return self._tip_w.copy()

    def _on_connect(self, client) -> None:
        self.cameras.connect(client, self._tip_now())
        if self.steering is not None:
            self.steering.connect(client)

    def _on_disconnect(self, client) -> None:
        self.cameras.disconnect(client)
        if self.steering is not None:
            self.steering.disconnect(client)

    def _newest(self) -> ViewFrame | None:
        """The newest telemetry frame (not the last one drawn), read for the view."""
        frame = self.latest()
        return None if frame is None else view_frame(frame, self.cfg.coils.current_limit_a)

    def _on_view_button(self, event) -> None:
        client = event.client
        if client is None:
            return
        label = self._view_buttons.value
        if label == FREE_LABEL:
            self.cameras.free(client)
        elif label in PRESET_LABELS:
            self.cameras.preset(client, PRESET_LABELS[label], self._tip_now())

    # -- per frame --
    def update(self, frame: dict, now_s: float | None = None) -> None:
        """Draw one telemetry frame (called from the view thread)."""
        f = view_frame(frame, self.cfg.coils.current_limit_a)
        now = time.monotonic() if now_s is None else now_s
        if f.tip_p_w is not None:
            self._draw_tip(f, now)
        if self.steering is not None and now - self._t_steer >= 1.0 / CAMERA_HZ:
            self._t_steer = now
            self.steering.tick(f)
        if now - self._t_ring >= 1.0 / RING_HZ:
            self._t_ring = now
            self._draw_ring(f)
        if now - self._t_legend >= 1.0 / LEGEND_HZ:
            self._t_legend = now
            tau_un_m = float(np.linalg.norm(f.tau_body_nm)) * 1e6
            hr = f.headroom
            least = None if hr is None else (float(hr.torque_max_nm.min()) * 1e6,
                                             float(hr.torque_max_pinv_nm.min()) * 1e6)
            self._legend.content = self._legend_text(float(np.linalg.norm(f.b_w_t)) * 1e3, tau_un_m,
                                                     [float(i) for i in f.currents_a], f.limit_a, least)
        self.updates += 1

    def _draw_ring(self, f: ViewFrame) -> None:
        """The headroom rings around the tip, to scale (``ring_m_per_nm``), or hidden without one."""
        hr = f.headroom
        show = hr is not None and f.tip_p_w is not None
        if show:
            for key, torque in (("constrained", hr.torque_max_nm), ("pinv", hr.torque_max_pinv_nm)):
                seg = headroom_ring_segments(f.tip_p_w, hr.directions_w, torque, self.ring_m_per_nm)
                self._rings[key].points = seg.astype(np.float32)
            self.ring_draws += 1
        for h in self._rings.values():
            h.visible = show

    def _draw_tip(self, f: ViewFrame, now: float) -> None:
        p, n = f.tip_p_w, f.tip_n_w
        with self._lock:
            self._tip_w = p.copy()
        self._tip.position = tuple(p)
        self._guidewire.points = guidewire_points(self.world_from_holder.translation_m, p, n,
                                                  self.cfg.tip.lever_m).astype(np.float32)
        self._n_arrow.points = np.array([[p, p + N_ARROW_M * n]], dtype=np.float32)
        b_t = float(np.linalg.norm(f.b_w_t))
        lb = arrow_length_m(b_t, B_REF_T, ARROW_MIN_M, ARROW_MAX_M)
        tau_w = torque_world(n, f.tau_body_nm, self.r_wh)
        tau_nm = float(np.linalg.norm(tau_w))
        lt = arrow_length_m(tau_nm, self.tau_ref_nm, ARROW_MIN_M, ARROW_MAX_M)
        if lb > 0:
            self._b_arrow.points = np.array([[p, p + lb * f.b_w_t / b_t]], dtype=np.float32)
        if lt > 0:
            self._tau_arrow.points = np.array([[p, p + lt * tau_w / tau_nm]], dtype=np.float32)
        self._b_arrow.visible, self._tau_arrow.visible = lb > 0, lt > 0
        if now - self._t_trail >= TRAIL_DT_S:
            self._t_trail = now
            self._trail.append(p + N_ARROW_M * n)
            pts = list(self._trail)
            pts = [pts[0]] * (self._trail.maxlen - len(pts)) + pts
            seg = np.stack([np.array(pts[:-1]), np.array(pts[1:])], axis=1).astype(np.float32)
            self._trail_line.points = seg
        for h in (self._guidewire, self._tip, self._n_arrow, self._trail_line):
            h.visible = True
        if now - self._t_camera >= 1.0 / CAMERA_HZ:
            self._t_camera = now
            self.cameras.tick(now, p)

    def start(self) -> None:
        self._follower.start()

    def stop(self) -> None:
        self._follower.stop()
        self.server.stop()


__all__ = ["PRESETS", "ViserView"]
