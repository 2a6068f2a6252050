"""The viser 3D view (view-only, its own port): coils, cover, phantom, guidewire, tip, b and τ.

Static scene (world frame W, metres): the coil cover (a disc at z_W = 0), the three coils placed
from the calibration (each coil's MPEM source positions and mean direction, transformed with
``cfg.mpem_to_world``), the vessel phantom (``control.twin.vessel`` tube mesh, if the twin
config has one), the registered camera frusta (``cfg.cameras``) and the workspace box.  Dynamic
part, refreshed at ≤ ``max_hz`` from the newest telemetry frame in its own thread (it only
reads ``latest()``, never blocks the loop or the server): the guidewire as a spline from the
holder to the tip, the tip frame, the field vector b (10 mm per mT) and the commanded torque
(10 mm per µN m) with labels, and per-coil current bars against the ±limit.  No GUI controls:
nothing on this port commands anything.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

import numpy as np

from control.config import Config
from control.frames import RigidTransform

log = logging.getLogger("emns.viser")

COIL_COLOURS = [(220, 80, 60), (70, 170, 90), (70, 110, 220)]
B_M_PER_T = 10.0          # 10 mm per mT
TAU_M_PER_NM = 1e4        # 10 mm per µN m


def wxyz_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    n = math.sqrt(sum(x * x for x in q))
    return tuple(float(x / n) for x in q)  # type: ignore[return-value]


def frame_from_z(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``z``."""
    z = np.asarray(z, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def coil_placements(cfg: Config) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, centre in W (3,), unit axis in W (3,)) of each coil from the calibration's sources."""
    from control.magnetics import load_mpem

    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    t = cfg.mpem_to_world
    out = []
    for c in model.coils:
        centre = t.apply(c.positions_m.mean(axis=0))
        axis = t.apply_vector(c.directions.mean(axis=0))
        out.append((c.name, centre, axis / np.linalg.norm(axis)))
    return out


def guidewire_points(holder_w: np.ndarray, tip_w: np.ndarray, n_w: np.ndarray, lever_m: float) -> np.ndarray:
    """Spline control points from the holder to the tip, tangent to n at the tip."""
    tip_w, n_w = np.asarray(tip_w, float), np.asarray(n_w, float)
    back = tip_w - n_w * max(lever_m, 0.005)
    d = np.linalg.norm(back - holder_w)
    if d < 1e-3:
        return np.array([tip_w - 2 * n_w * max(lever_m, 0.005), back, tip_w])
    return np.array([holder_w, 0.5 * (holder_w + back), back, tip_w])


class ViserView:
    """A view-only viser server fed by ``latest()`` (the newest telemetry frame dict or None)."""

    def __init__(self, cfg: Config, latest: Callable[[], dict | None], host: str = "127.0.0.1",
                 port: int = 8080, max_hz: float = 30.0) -> None:
        import viser

        self.cfg = cfg
        self.latest = latest
        self.max_hz = max_hz
        self.server = viser.ViserServer(host=host, port=port, label="emns-console 3D", verbose=False)
        # View-only and embedded small in the console: a collapsible panel keeps the scene visible.
        self.server.gui.configure_theme(control_layout="collapsible", control_width="small", dark_mode=True,
                                        show_share_button=False)
        self.port = self.server.get_port()
        self.url = f"http://{host}:{self.port}"
        self.world_from_holder: RigidTransform = cfg.world_from_holder
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.updates = 0
        self._build_static()

    # -- static scene --
    def _build_static(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_frame("/world", axes_length=0.05, axes_radius=0.002)
        sc.add_cylinder("/cover", radius=0.25, height=0.004, color=(200, 200, 210), opacity=0.6,
                        position=(0.0, 0.0, -0.002))
        for k, (name, centre, axis) in enumerate(coil_placements(self.cfg)):
            wxyz = wxyz_from_matrix(frame_from_z(axis))
            sc.add_cylinder(f"/coils/{k}", radius=0.09, height=0.12, color=COIL_COLOURS[k % 3], opacity=0.5,
                            wxyz=wxyz, position=tuple(centre))
            sc.add_label(f"/coils/{k}/label", f"coil {k} ({name})", position=tuple(centre + 0.07 * axis))
        # workspace box (the paper's trials: 0.3 – 0.55 m from the cover)
        sc.add_box("/workspace", color=(120, 120, 120), dimensions=(0.3, 0.3, 0.3), wireframe=True,
                   position=(0.0, 0.0, 0.45))
        self._add_vessel()
        self._add_cameras()
        sc.add_frame("/holder", axes_length=0.03, axes_radius=0.0015,
                     wxyz=wxyz_from_matrix(self.world_from_holder.rotation),
                     position=tuple(self.world_from_holder.translation_m))
        self._tip = sc.add_frame("/tip", axes_length=0.02, axes_radius=0.001)

    def _add_vessel(self) -> None:
        twin = getattr(self.cfg, "twin", None)
        vessel_cfg = getattr(twin, "vessel", None) if twin is not None else None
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
                                          color=(200, 90, 90), opacity=0.35, side="double")

    def _add_cameras(self) -> None:
        cams = getattr(self.cfg, "cameras", None)
        if cams is None:
            log.info("viser: no cameras configured; frusta skipped")
            return
        for side in ("left", "right"):
            cal = getattr(cams, side, None)
            if cal is None:
                continue
            r = np.asarray(cal.R, float)
            t = np.asarray(cal.t, float)
            holder_from_cam = RigidTransform(r.T, -r.T @ t)
            world_from_cam = self.world_from_holder.compose(holder_from_cam)
            fy = float(np.asarray(cal.K, float)[1, 1])
            fov = 2.0 * math.atan(cal.height / (2.0 * fy))
            self.server.scene.add_camera_frustum(
                f"/cameras/{side}", fov=fov, aspect=cal.width / cal.height, scale=0.05,
                thickness=0.001, color=(40, 40, 40), wxyz=wxyz_from_matrix(world_from_cam.rotation),
                position=tuple(world_from_cam.translation_m))

    # -- dynamic scene --
    # Nodes are created once and then only their properties are set (creating a viser node costs
    # ~1.5 ms, a property update ~0.1 ms and nothing when the value is unchanged); labels and
    # current bars change only when their rounded value does.
    def _dynamic_nodes(self, n_coils: int, limit_a: float) -> None:
        sc = self.server.scene
        z = np.zeros((1, 2, 3), dtype=np.float32)
        self._guidewire = sc.add_spline_catmull_rom("/guidewire", np.zeros((2, 3)), thickness=0.0015,
                                                    color=(30, 30, 30), visible=False)
        self._b_arrow = sc.add_arrows("/field_b", z, colors=(30, 120, 230), shaft_radius=0.0008,
                                      head_radius=0.002, head_length=0.004, visible=False)
        self._b_label = sc.add_label("/field_b/label", "", visible=False)
        self._tau_arrow = sc.add_arrows("/torque", z, colors=(230, 140, 30), shaft_radius=0.0008,
                                        head_radius=0.002, head_length=0.004, visible=False)
        self._tau_label = sc.add_label("/torque/label", "", visible=False)
        self._bars, self._bar_labels, self._bar_h = [], [], [None] * n_coils
        for k in range(n_coils):
            x = -0.22 + 0.03 * k
            self._bars.append(sc.add_box(f"/currents/{k}", color=COIL_COLOURS[k % 3], dimensions=(0.02, 0.005, 1e-4),
                                         position=(x, -0.28, 0.001)))
            self._bar_labels.append(sc.add_label(f"/currents/{k}/label", f"i{k} +0.0 A", position=(x, -0.29, 0.11)))
        segs = np.array([[[-0.235 + 0.03 * k, -0.28, s * 0.1], [-0.205 + 0.03 * k, -0.28, s * 0.1]]
                         for k in range(n_coils) for s in (1, -1)])
        if len(segs):
            sc.add_line_segments("/currents/limit", segs, colors=(200, 0, 0), thickness=0.001)
            sc.add_label("/currents/limit/label", f"±{limit_a:.0f} A", position=(-0.25, -0.28, 0.1))

    def update(self, frame: dict) -> None:
        """Draw one telemetry frame (called from the view thread)."""
        cur = frame.get("currents") or {}
        cmd = cur.get("cmd") or []
        limit = float(cur.get("limit") or self.cfg.coils.current_limit_a)
        if not hasattr(self, "_bars"):
            self._dynamic_nodes(len(cmd), limit)
        tip = frame.get("tip") or {}
        p, n = tip.get("p"), tip.get("n")
        if p is not None and n is not None and None not in p and None not in n:
            p_w, n_w = np.asarray(p, float), np.asarray(n, float)
            self._tip.position = tuple(p_w)
            self._tip.wxyz = wxyz_from_matrix(frame_from_z(n_w))
            pts = guidewire_points(self.world_from_holder.translation_m, p_w, n_w, self.cfg.tip.lever_m)
            self._guidewire.points = pts.astype(np.float32)
            b = np.asarray((frame.get("field") or {}).get("b") or [0.0, 0.0, 0.0], float)
            self._b_arrow.points = np.array([[p_w, p_w + b * B_M_PER_T]], dtype=np.float32)
            self._b_label.position = tuple(p_w + b * B_M_PER_T)
            self._b_label.text = f"b {float(np.linalg.norm(b)) * 1e3:.2f} mT"
            tau_b = (frame.get("torque") or {}).get("cmd_body_nm") or [0.0, 0.0]
            r_wb = frame_from_z(n_w)
            tau_w = r_wb[:, 0] * float(tau_b[0] or 0.0) + r_wb[:, 1] * float(tau_b[1] or 0.0)
            self._tau_arrow.points = np.array([[p_w, p_w + tau_w * TAU_M_PER_NM]], dtype=np.float32)
            self._tau_label.position = tuple(p_w + tau_w * TAU_M_PER_NM)
            self._tau_label.text = f"τ {float(np.linalg.norm(tau_w)) * 1e6:.2f} µN m"
            for h in (self._guidewire, self._b_arrow, self._b_label, self._tau_arrow, self._tau_label):
                h.visible = True
        for k, i in enumerate(cmd[:len(self._bars)]):
            i = float(i or 0.0)
            h = round(max(abs(i) / limit, 1e-3) * 0.1, 4)
            if (h, i >= 0) != self._bar_h[k]:
                self._bar_h[k] = (h, i >= 0)
                self._bars[k].dimensions = (0.02, 0.005, h)
                self._bars[k].position = (-0.22 + 0.03 * k, -0.28, 0.001 + (h / 2 if i >= 0 else -h / 2))
            self._bar_labels[k].text = f"i{k} {i:+.1f} A"
        self.updates += 1

    def _run(self) -> None:
        dt = 1.0 / self.max_hz
        last_seq = None
        while not self._stop.wait(dt):
            f = self.latest()
            if f is None or f.get("seq") == last_seq:
                continue
            last_seq = f.get("seq")
            try:
                self.update(f)
            except Exception:
                log.exception("viser update failed")

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="viser-view", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.server.stop()
