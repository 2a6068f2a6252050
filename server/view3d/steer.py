"""Click-to-steer in the 3D view: a direction sphere around the tip sets the attitude setpoint
(issue 18 item 3; the seat binding is docs/architecture.md §7.8).

The viser port is view-only to anyone: a viewer steers only once it is **paired** with the
operator's seat.  The viewer asks ("Steer from this view" in its panel, which shows a 4-digit
code); the seat holder allows that code in the console (``POST /api/view3d/steer/pair`` with
the operator token).  The pairing holds the token it was allowed with; it ends when that token
no longer verifies (release, timeout, a new claim), when the viewer disconnects or stops, or
on ``POST /api/view3d/steer/unpair``.  The token never leaves the console's origin.

Each click or drag on the sphere is checked against the newest telemetry frame
(:func:`steer_refusal`): the operator owns the currents, holds the deadman (the newest command
enables and is younger than ``safety.deadman_ms``), attitude mode, no latched fault or e-stop,
a tip pose.  The pointed direction (:func:`ray_sphere_direction`) becomes (α, β)
(``control.frames.angles_from_n``) and is classified by ``control.reachability.setpoint_reach``
with the frame's headroom: an unreachable setpoint is marked red on the sphere and in the panel
and **not sent**, never clipped.  A reachable one is sent as the loop's ``setpoint`` command.
"""

from __future__ import annotations

import logging
import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from control.frames import angles_from_n, n_from_angles
from control.messages import MAX_ANGLE_DEG
from control.reachability import SetpointReach, setpoint_reach
from server.view3d.frame import ViewFrame
from server.view3d.geometry import ray_sphere_direction

log = logging.getLogger("emns.viser")

SPHERE_RADIUS_M = 0.05            # the direction sphere (the tip direction arrow's length)
REQUEST_TTL_S = 120.0             # a viewer's pairing request waits this long for the console
DRAG_HZ = 10.0                    # setpoints sent per second at most while dragging
MARKER_M = 0.004
COLOURS = {"sphere": (205, 205, 225), "setpoint": (60, 220, 90), "unreachable": (235, 40, 40)}


@dataclass(frozen=True)
class SteerHooks:
    """What the view needs from the server: ``verify(token)`` is the claim of that token or
    raises (``server.auth.ClaimError``; it refreshes the claim); ``submit(command)`` sends a loop
    command as the operator and returns its ack (blocking, from a viser worker thread)."""

    verify: Callable[[str], object]
    submit: Callable[[dict], dict]
    deadman_ms: float
    k_rad_per_nm: float | None    # the identified plant's static gain (None: reachability unknown)


@dataclass
class _Pairing:
    client_id: int
    code: str
    t_request_s: float
    token: str | None = None
    operator: str = ""


class SteerPairing:
    """Which viewer may steer (thread-safe): pending requests by code, at most one paired."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_client: dict[int, _Pairing] = {}

    def request(self, client_id: int, now_s: float | None = None) -> str:
        """A new pairing request of this viewer (its old one, paired or not, ends); its code."""
        now = time.monotonic() if now_s is None else now_s
        with self._lock:
            taken = {p.code for p in self._by_client.values()}
            code = next(c for c in (f"{secrets.randbelow(10000):04d}" for _ in range(100)) if c not in taken)
            self._by_client[client_id] = _Pairing(client_id, code, now)
            return code

    def pending(self, now_s: float | None = None) -> list[dict]:
        now = time.monotonic() if now_s is None else now_s
        with self._lock:
            return [{"code": p.code, "age_s": round(now - p.t_request_s, 1)} for p in self._by_client.values()
                    if p.token is None and now - p.t_request_s <= REQUEST_TTL_S]

    def paired(self) -> dict | None:
        with self._lock:
            p = next((p for p in self._by_client.values() if p.token is not None), None)
            return None if p is None else {"code": p.code, "operator": p.operator}

    def pair(self, code: str, token: str, operator: str, now_s: float | None = None) -> int:
        """Pair the viewer that shows ``code`` with the seat token; its client id.  KeyError if
        no viewer waits with that code.  Any other pairing ends (one steering viewer at a time)."""
        now = time.monotonic() if now_s is None else now_s
        with self._lock:
            p = next((p for p in self._by_client.values() if p.code == code and p.token is None
                      and now - p.t_request_s <= REQUEST_TTL_S), None)
            if p is None:
                raise KeyError(code)
            for other in list(self._by_client.values()):
                if other.token is not None:
                    del self._by_client[other.client_id]
            p.token, p.operator = token, operator
            return p.client_id

    def unpair(self, client_id: int | None = None) -> None:
        """End the pairing (and request) of one viewer, or the paired one if None."""
        with self._lock:
            for cid, p in list(self._by_client.items()):
                if cid == client_id or (client_id is None and p.token is not None):
                    del self._by_client[cid]

    def token_of(self, client_id: int) -> str | None:
        with self._lock:
            p = self._by_client.get(client_id)
            return None if p is None else p.token

    def state_of(self, client_id: int) -> tuple[str | None, bool]:
        """(code, paired) of a viewer; (None, False) without a request."""
        with self._lock:
            p = self._by_client.get(client_id)
            return (None, False) if p is None else (p.code, p.token is not None)


def steer_refusal(f: ViewFrame, deadman_ms: float) -> str | None:
    """Why the newest frame forbids steering now (None: it allows it)."""
    if f.state in ("fault", "estop"):
        return f"{'e-stop' if f.state == 'estop' else 'fault'} latched: reset in the console"
    if f.owner != "operator":
        return "the operator does not hold the currents (claim the seat in the console)"
    if f.mode != "attitude":
        return "switch to attitude mode: the sphere sets the attitude setpoint"
    if not f.enable or f.cmd_age_ms is None or f.cmd_age_ms > deadman_ms:
        return "hold the deadman (RB) to steer"
    if f.tip_p_w is None or f.tip_deg is None:
        return "no tip pose"
    return None


def steer_target(direction_w: np.ndarray, f: ViewFrame, r_wh: np.ndarray,
                 k_rad_per_nm: float | None) -> tuple[float, float, SetpointReach | None, str | None]:
    """(α_SP, β_SP) in deg of a pointed direction in W, its reach at the frame's pose and
    headroom, and why it cannot be sent (None: send it)."""
    a, b = (math.degrees(x) for x in angles_from_n(np.asarray(direction_w, float), r_wh))
    if abs(a) > MAX_ANGLE_DEG or abs(b) > MAX_ANGLE_DEG:
        return a, b, None, f"out of the setpoint range (±{MAX_ANGLE_DEG:.0f}°)"
    if f.headroom is None or f.tip_deg is None:
        return a, b, None, "no headroom at this pose: reachability unknown"
    if k_rad_per_nm is None:
        return a, b, None, "no identified plant (controllers.plants): reachability unknown"
    reach = setpoint_reach(f.tip_deg[0], f.tip_deg[1], a, b, r_wh, f.tau_body_nm, k_rad_per_nm,
                           f.headroom.directions_w, f.headroom.torque_max_nm, f.headroom.torque_max_pinv_nm)
    if reach.reach == "unreachable":
        need = float(np.linalg.norm(reach.torque_body_nm)) * 1e6
        return a, b, reach, f"unreachable: holding it needs {need:.1f} µN m, {reach.fraction:.2f}× the headroom"
    return a, b, reach, None


class ViewSteering:
    """The direction sphere, its markers and the steering panel of each viewer (per client)."""

    def __init__(self, hooks: SteerHooks, r_wh: np.ndarray, latest: Callable[[], ViewFrame | None]) -> None:
        self.hooks = hooks
        self.r_wh = np.asarray(r_wh, float)
        self.latest = latest
        self.pairing = SteerPairing()
        self._clients: dict[int, dict] = {}
        self._lock = threading.Lock()
        self.sent: list[tuple[float, float]] = []        # setpoints sent (α, β deg), newest last

    # -- viewers --
    def connect(self, client) -> None:
        gui = client.gui
        folder = gui.add_folder("Steer", expand_by_default=True)
        with folder:
            button = gui.add_button("Steer from this view")
            status = gui.add_html(self._status_html("Not steering: this view only shows."))
        sphere = client.scene.add_icosphere("/steer/sphere", radius=SPHERE_RADIUS_M, color=COLOURS["sphere"],
                                            opacity=0.12, subdivisions=3, visible=False)
        sp = client.scene.add_icosphere("/steer/setpoint", radius=MARKER_M, color=COLOURS["setpoint"], visible=False)
        bad = client.scene.add_icosphere("/steer/unreachable", radius=MARKER_M, color=COLOURS["unreachable"],
                                         visible=False)
        ui = {"client": client, "button": button, "status": status, "sphere": sphere, "setpoint": sp,
              "unreachable": bad, "t_drag": -math.inf, "paired": False}
        with self._lock:
            self._clients[client.client_id] = ui
        button.on_click(lambda _e: self._on_button(client.client_id))
        for modifier in (None, "shift"):         # Shift: the keyboard deadman may be held
            sphere.on_click(modifier=modifier)(lambda e: self._pointer(e.client_id, e.ray_origin, e.ray_direction))
        sphere.on_drag("left")(self._on_drag)

    def disconnect(self, client) -> None:
        with self._lock:
            self._clients.pop(client.client_id, None)
        self.pairing.unpair(client.client_id)

    def _ui(self, client_id: int) -> dict | None:
        with self._lock:
            return self._clients.get(client_id)

    @staticmethod
    def _status_html(text: str, colour: str = "#bbb", n: int = 0) -> str:
        """The panel's status line; ``data-n`` counts the messages (a repeated text is a new one)."""
        import html

        return (f'<div data-steer="status" data-n="{n}" style="font-size:12px;color:{colour}">'
                f'{html.escape(text)}</div>')

    def _say(self, ui: dict, text: str, colour: str = "#bbb") -> None:
        ui["n"] = ui.get("n", 0) + 1
        ui["status"].content = self._status_html(text, colour, ui["n"])

    def _on_button(self, client_id: int) -> None:
        ui = self._ui(client_id)
        if ui is None:
            return
        code, _ = self.pairing.state_of(client_id)
        if code is not None:                     # steering or waiting: stop
            self.pairing.unpair(client_id)
            ui["button"].label = "Steer from this view"
            self._say(ui, "Not steering: this view only shows.")
            return
        code = self.pairing.request(client_id)
        ui["button"].label = "Stop steering"
        self._say(ui, f"Pairing code {code}: allow it in the console (seat holder).", "#ffd34d")

    # -- per frame (view thread) --
    def tick(self, f: ViewFrame) -> None:
        """Sphere and setpoint marker of each paired viewer on the tip; pairings whose token no
        longer verifies end."""
        with self._lock:
            uis = list(self._clients.items())
        for cid, ui in uis:
            code, paired = self.pairing.state_of(cid)
            if paired and not self._token_ok(cid):
                self.pairing.unpair(cid)
                ui["button"].label = "Steer from this view"
                self._say(ui, "The seat changed hands or was released: pairing ended.", "#ff8a80")
                paired = False
            if paired and not ui["paired"]:
                self._say(ui, f"Paired (code {code}): click or drag on the sphere around the tip to set "
                          "the attitude setpoint; hold the deadman, attitude mode.", "#7ee787")
            ui["paired"] = paired
            show = paired and f.tip_p_w is not None
            try:
                if show:
                    ui["sphere"].position = tuple(f.tip_p_w)
                    if f.ref_deg is not None:
                        n_sp = n_from_angles(math.radians(f.ref_deg[0]), math.radians(f.ref_deg[1]), self.r_wh)
                        ui["setpoint"].position = tuple(f.tip_p_w + SPHERE_RADIUS_M * n_sp)
                ui["sphere"].visible = show
                ui["setpoint"].visible = show and f.ref_deg is not None
                if not show:
                    ui["unreachable"].visible = False
            except Exception:
                log.exception("viser: steer sphere update failed")

    def _token_ok(self, client_id: int) -> bool:
        token = self.pairing.token_of(client_id)
        if token is None:
            return False
        try:
            self.hooks.verify(token)
            return True
        except Exception:
            return False

    # -- pointer --
    def _on_drag(self, e) -> None:
        ui = self._ui(e.client_id)
        if ui is None:
            return
        now = time.monotonic()
        if e.phase != "end" and now - ui["t_drag"] < 1.0 / DRAG_HZ:
            return
        ui["t_drag"] = now
        eye = np.asarray(e.client.camera.position, float)
        self._pointer(e.client_id, eye, np.asarray(e.end_position, float) - eye)

    def _pointer(self, client_id: int, origin_w, ray_w) -> str:
        """One click or drag sample on the sphere: what it did (also shown in the panel)."""
        ui = self._ui(client_id)
        f = self.latest()
        if ui is None:
            return "gone"
        if self.pairing.token_of(client_id) is None or not self._token_ok(client_id):
            self._say(ui, "This view is not paired with the operator's seat: nothing sent.", "#ff8a80")
            return "not paired"
        if f is None:
            return "no frame"
        why = steer_refusal(f, self.hooks.deadman_ms)
        if why is not None:
            self._say(ui, f"Not sent: {why}.", "#ff8a80")
            return why
        n_hint = f.tip_n_w if f.tip_n_w is not None else self.r_wh[:, 2]
        u = ray_sphere_direction(np.asarray(origin_w, float), np.asarray(ray_w, float), f.tip_p_w,
                                 SPHERE_RADIUS_M, prefer_w=n_hint)
        a, b, reach, why = steer_target(u, f, self.r_wh, self.hooks.k_rad_per_nm)
        if why is not None:
            ui["unreachable"].position = tuple(f.tip_p_w + SPHERE_RADIUS_M * u)
            ui["unreachable"].visible = True
            self._say(ui, f"α {a:+.1f}°, β {b:+.1f}°: {why}. Not sent.", "#ff8a80")
            return why
        ui["unreachable"].visible = False
        ack = self.hooks.submit({"type": "setpoint", "alpha_deg": round(a, 3), "beta_deg": round(b, 3)})
        if not ack.get("ok"):
            self._say(ui, f"Refused by the loop: {ack.get('error')}", "#ff8a80")
            return str(ack.get("error"))
        self.sent.append((a, b))
        del self.sent[:-50]
        self._say(ui, f"Setpoint α {a:+.1f}°, β {b:+.1f}° sent ({reach.reach}, "
                  f"{reach.fraction:.0%} of the headroom).", "#7ee787")
        return "sent"
