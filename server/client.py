"""A typed Python client for a running ``emns serve`` (REST and WebSockets, docs/architecture.md §7).

Importing this module starts nothing.  One :class:`EmnsClient` talks to one server::

    from server.client import EmnsClient

    with EmnsClient("http://127.0.0.1:8000") as emns:
        emns.claim("alice")
        emns.set_mode("attitude")
        emns.set_setpoint(alpha_deg=3.0, beta_deg=0.0)
        with emns.teleop() as pad:          # /ws/operator at 50 Hz with the deadman held
            pad.hold(torque_norm=(0.0, 0.0))
            ...
        emns.release()

Every call that the server refuses raises :class:`EmnsError` with the HTTP status (or WebSocket
ack) and the server's message; nothing is retried behind the caller's back.  Units are in the
names: torques in N m (body frame x, y), angles in degrees, advancer speed in mm/s.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import httpx
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

Mode = Literal["idle", "manual", "attitude", "field_alignment"]
TERMINAL_STATES = ("done", "failed", "cancelled")


class EmnsError(RuntimeError):
    """The server refused a call: ``status`` is the HTTP status (0 for a WebSocket refusal)."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(f"{status}: {detail}" if status else detail)
        self.status = status
        self.detail = detail


def _raise_for(r: httpx.Response) -> None:
    """Raise :class:`EmnsError` for a refused request, with the server's ``detail`` when the body is
    JSON and the raw text otherwise (a proxy's HTML page, an empty body)."""
    if r.status_code < 400:
        return
    try:
        body = r.json()
        detail = body.get("detail", r.text) if isinstance(body, dict) else r.text
    except ValueError:
        detail = r.text
    raise EmnsError(r.status_code, str(detail) or r.reason_phrase)


class EmnsClient:
    """REST and WebSocket client of one console server.

    ``base_url`` is the console's address (``http://host:port``); ``api_key`` is sent as
    ``X-API-Key`` where the server requires one (claims and trial submission).
    """

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, api_key: str | None = None,
                 timeout_s: float = 10.0) -> None:
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key
        self.token: str | None = None
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout_s)

    # --- plumbing -------------------------------------------------------------------------------
    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> EmnsClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _headers(self, auth: bool) -> dict[str, str]:
        h: dict[str, str] = {}
        if self.api_key is not None:
            h["X-API-Key"] = self.api_key
        if auth:
            if self.token is None:
                raise EmnsError(0, "not claimed: call claim() first")
            h["Authorization"] = f"Bearer {self.token}"
        return h

    def _call(self, method: str, path: str, body: Any = None, *, auth: bool = False) -> Any:
        r = self._http.request(method, path, json=body, headers=self._headers(auth))
        _raise_for(r)
        return r.json() if r.content else None

    def _ws_url(self, path: str) -> str:
        return "ws" + self.base_url[len("http"):] + path

    # --- reads ----------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """``GET /api/health``: loop alive, period and compute statistics, clients."""
        return self._call("GET", "/api/health")

    def state(self) -> dict[str, Any]:
        """``GET /api/state``: the newest telemetry frame (docs/architecture.md §7.4)."""
        return self._call("GET", "/api/state")

    def config(self) -> dict[str, Any]:
        """``GET /api/config``: the configuration the server runs."""
        return self._call("GET", "/api/config")

    def events(self, since: int = 0, limit: int = 200) -> dict[str, Any]:
        """``GET /api/events``: a page of the session timeline (claims, modes, faults, trials, …) with
        ``id > since``; ``next_since`` of the reply asks for the next page (``server/events.py``)."""
        return self._call("GET", f"/api/events?since={int(since)}&limit={int(limit)}")

    # --- the operator seat ----------------------------------------------------------------------
    def claim(self, name: str = "operator") -> str:
        """Claim the operator seat; the token is kept for every control call and returned."""
        res = self._call("POST", "/api/operator/claim", {"name": name})
        self.token = res["token"]
        return self.token

    def release(self) -> None:
        """Give the seat back (the loop goes idle and zeroes torque)."""
        self._call("POST", "/api/operator/release", auth=True)
        self.token = None

    def set_mode(self, mode: Mode) -> None:
        """``PUT /api/mode``: idle, manual, attitude or field_alignment."""
        self._call("PUT", "/api/mode", {"mode": mode}, auth=True)

    def set_setpoint(self, alpha_deg: float, beta_deg: float) -> None:
        """``PUT /api/setpoint``: the attitude set-point (tip angles in the holder frame, degrees)."""
        self._call("PUT", "/api/setpoint", {"alpha_deg": alpha_deg, "beta_deg": beta_deg}, auth=True)

    def command(self, torque_body_nm: tuple[float, float] = (0.0, 0.0), advancer_mm_s: float = 0.0) -> None:
        """``PUT /api/command``: one torque command, honoured for the deadman time (250 ms) only;
        drive continuously with :meth:`teleop`."""
        self._call("PUT", "/api/command", {"torque_body_nm": list(torque_body_nm), "advancer_mm_s": advancer_mm_s},
                   auth=True)

    def estop(self, reason: str = "client e-stop") -> None:
        """``POST /api/estop``: currents to zero within one period, latched until :meth:`reset`."""
        self._call("POST", "/api/estop", {"reason": reason})

    def reset(self) -> None:
        """``POST /api/reset``: clear latched faults and the e-stop (needs the seat)."""
        self._call("POST", "/api/reset", auth=True)

    def teleop(self, rate_hz: float = 50.0) -> Teleop:
        """A streaming operator session on ``/ws/operator`` (use as a context manager)."""
        if self.token is None:
            raise EmnsError(0, "not claimed: call claim() first")
        return Teleop(self._ws_url("/ws/operator"), self.token, rate_hz)

    # --- trials ---------------------------------------------------------------------------------
    def submit_trial(self, spec: dict[str, Any] | str | Path, *, realtime: bool = False) -> str:
        """``POST /api/trials``: a trial spec (docs/architecture.md §7.2) as a dict or a YAML/JSON file;
        ``realtime`` drives the live system, otherwise a separate twin runs it as fast as possible."""
        if isinstance(spec, str | Path):
            import yaml

            spec = yaml.safe_load(Path(spec).read_text())
        body = {**spec, "realtime": realtime}
        return self._call("POST", "/api/trials", body, auth=False)["id"]

    def trial(self, trial_id: str) -> dict[str, Any]:
        """``GET /api/trials/{id}``: status, progress (0..1), metrics when done."""
        return self._call("GET", f"/api/trials/{trial_id}")

    def trials(self) -> list[dict[str, Any]]:
        """``GET /api/trials``: every trial the registry knows."""
        return self._call("GET", "/api/trials")

    def trial_presets(self) -> list[dict[str, Any]]:
        """``GET /api/trials/presets``: the specs shipped in ``config/trials/``."""
        return self._call("GET", "/api/trials/presets")

    def wait_trial(self, trial_id: str, *, timeout_s: float = 600.0, poll_s: float = 0.25,
                   progress: Callable[[float, str], None] | None = None) -> dict[str, Any]:
        """Poll until the trial is done, failed or cancelled; ``progress(fraction, status)`` is called
        on every change.  Raises :class:`EmnsError` when the trial failed or the time ran out."""
        t_end = time.monotonic() + timeout_s
        last: tuple[float, str] | None = None
        while True:
            rec = self.trial(trial_id)
            now = (float(rec.get("progress") or 0.0), str(rec["status"]))
            if progress is not None and now != last:
                progress(*now)
            last = now
            if rec["status"] in TERMINAL_STATES:
                if rec["status"] == "failed":
                    raise EmnsError(0, f"trial {trial_id} failed: {rec.get('error')}")
                return rec
            if time.monotonic() > t_end:
                raise EmnsError(0, f"trial {trial_id} still {rec['status']} after {timeout_s} s")
            time.sleep(poll_s)

    def cancel_trial(self, trial_id: str) -> None:
        """``POST /api/trials/{id}/cancel``."""
        self._call("POST", f"/api/trials/{trial_id}/cancel")

    # --- identify & tune (docs/architecture.md §7.3) ---------------------------------------------
    def identify(self, **experiment: Any) -> dict[str, Any]:
        """``POST /api/tune/identify`` (the seat): a multisine identification at the present pose;
        ``experiment``: axis, period_s, realisations, periods, transient_periods, f_max_hz,
        amplitude_nm, seed (omitted: the server's defaults).  The job (``id``, ``duration_s``)."""
        return self._call("POST", "/api/tune/identify", experiment, auth=True)

    def identification(self, job_id: str) -> dict[str, Any]:
        """``GET /api/tune/identify/{id}``: state, progress, and once done the fit and ``proposal_id``."""
        return self._call("GET", f"/api/tune/identify/{job_id}")

    def wait_identification(self, job_id: str, *, timeout_s: float = 900.0, poll_s: float = 0.25,
                            progress: Callable[[float, str], None] | None = None) -> dict[str, Any]:
        """Poll until the run is done (the fit and proposal are there); :class:`EmnsError` when it
        failed, was cancelled or the time ran out."""
        t_end = time.monotonic() + timeout_s
        last: tuple[float, str] | None = None
        while True:
            job = self.identification(job_id)
            now = (float(job.get("progress") or 0.0), str(job["state"]))
            if progress is not None and now != last:
                progress(*now)
            last = now
            if job["state"] == "done":
                return job
            if job["state"] in ("failed", "cancelled"):
                raise EmnsError(0, f"identification {job_id} {job['state']}: {job.get('error')}")
            if time.monotonic() > t_end:
                raise EmnsError(0, f"identification {job_id} still {job['state']} after {timeout_s} s")
            time.sleep(poll_s)

    def cancel_identification(self, job_id: str) -> dict[str, Any]:
        """``POST /api/tune/identify/{id}/cancel`` (the seat)."""
        return self._call("POST", f"/api/tune/identify/{job_id}/cancel", auth=True)

    def proposal(self, proposal_id: str) -> dict[str, Any]:
        """``GET /api/tune/proposals/{id}``: the designed gains, their margins, ``acceptable``, ``problems``."""
        return self._call("GET", f"/api/tune/proposals/{proposal_id}")

    def apply_proposal(self, proposal_id: str) -> dict[str, Any]:
        """``POST /api/tune/proposals/{id}/apply`` (the seat): the operator's confirmation; the
        gains are in effect when it returns (``in_effect``, ``previous``)."""
        return self._call("POST", f"/api/tune/proposals/{proposal_id}/apply", auth=True)

    def revert_gains(self) -> dict[str, Any]:
        """``POST /api/tune/revert`` (the seat): the gains before the last apply."""
        return self._call("POST", "/api/tune/revert", auth=True)

    def gains(self) -> dict[str, Any]:
        """``GET /api/tune/gains``: the gains in effect (``source``: config or a proposal id) and the previous."""
        return self._call("GET", "/api/tune/gains")

    def download(self, trial_id: str, what: Literal["figure", "recording", "timeseries"], path: str | Path) -> Path:
        """Save a trial output (``figure.png``, ``recording.mcap`` or ``timeseries.csv``) to ``path``."""
        r = self._http.get(f"/api/trials/{trial_id}/{what}")
        _raise_for(r)
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(r.content)
        return out

    # --- telemetry ------------------------------------------------------------------------------
    def telemetry(self, *, credit: int = 2, max_frames: int | None = None,
                  timeout_s: float | None = None) -> Iterator[dict[str, Any]]:
        """Telemetry frames from ``/ws/telemetry`` with credit flow control: every frame received is
        acknowledged (one credit), so the server never sends more than ``credit`` frames ahead and a
        slow consumer sees fewer, fresh frames.  Stops after ``max_frames`` or ``timeout_s``."""
        t_end = None if timeout_s is None else time.monotonic() + timeout_s
        n = 0
        with connect(self._ws_url(f"/ws/telemetry?credit={credit}"), max_size=2**22) as ws:
            while max_frames is None or n < max_frames:
                left = None if t_end is None else t_end - time.monotonic()
                if left is not None and left <= 0:
                    return
                try:
                    raw = ws.recv(timeout=left)
                except TimeoutError:
                    return
                msg = json.loads(raw)
                if msg.get("type") != "telemetry":
                    if msg.get("type") == "error":
                        raise EmnsError(0, msg.get("error", "telemetry error"))
                    continue
                ws.send(json.dumps({"type": "ack", "seq": msg.get("seq")}))
                n += 1
                yield msg


class Teleop:
    """A streaming operator session: a background thread sends the newest command to
    ``/ws/operator`` at ``rate_hz`` (≥ 30 Hz keeps the deadman alive).  ``hold(...)`` sets the
    command with the enable button held; ``let_go()`` releases it (zero torque, advancer stopped);
    leaving the ``with`` block lets go and closes the socket, which also releases the deadman."""

    def __init__(self, url: str, token: str, rate_hz: float = 50.0) -> None:
        if not 30.0 <= rate_hz <= 200.0:
            raise ValueError("rate_hz must be in 30..200 (the deadman needs >= 30 Hz)")
        self._url, self._token, self._period_s = url, token, 1.0 / rate_hz
        self._ws: ClientConnection | None = None
        self._lock = threading.Lock()
        self._cmd: dict[str, Any] = {"enable": False, "torque_norm": [0.0, 0.0], "advancer_mm_s": 0.0}
        self._stop = threading.Event()
        self._seq = 0
        self._acks: dict[int, dict[str, Any]] = {}
        self._threads: list[threading.Thread] = []
        self.error: str | None = None

    def __enter__(self) -> Teleop:
        self._ws = connect(self._url, additional_headers={"Authorization": f"Bearer {self._token}"})
        hello = json.loads(self._ws.recv(timeout=5.0))
        if hello.get("type") != "hello":
            self._ws.close()
            raise EmnsError(0, hello.get("error", f"operator socket refused: {hello}"))
        self._threads = [threading.Thread(target=self._send_loop, daemon=True),
                         threading.Thread(target=self._recv_loop, daemon=True)]
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.let_go()
        time.sleep(2 * self._period_s)
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        if self._ws is not None:
            self._ws.close()

    def hold(self, torque_norm: tuple[float, float] | None = None, *,
             torque_body_nm: tuple[float, float] | None = None, advancer_mm_s: float = 0.0) -> None:
        """Drive with the deadman held: a normalised torque (each in −1..1, scaled to the configured
        maximum) or an absolute body torque in N m, and the advancer speed."""
        cmd: dict[str, Any] = {"enable": True, "advancer_mm_s": float(advancer_mm_s)}
        if torque_body_nm is not None:
            cmd["torque_body_nm"] = [float(x) for x in torque_body_nm]
        else:
            cmd["torque_norm"] = [float(x) for x in (torque_norm or (0.0, 0.0))]
        with self._lock:
            self._cmd = cmd

    def let_go(self) -> None:
        """Release the deadman: zero torque, advancer stopped."""
        with self._lock:
            self._cmd = {"enable": False, "torque_norm": [0.0, 0.0], "advancer_mm_s": 0.0}

    def send(self, message: dict[str, Any]) -> int:
        """Send one other operator message (``mode``, ``setpoint``, ``estop``, ``reset``); returns its seq."""
        with self._lock:
            self._seq += 1
            seq = self._seq
            assert self._ws is not None
            self._ws.send(json.dumps({**message, "seq": seq}))
        return seq

    def ack(self, seq: int, timeout_s: float = 2.0) -> dict[str, Any]:
        """The server's answer to message ``seq`` (waits up to ``timeout_s``)."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            a = self._acks.get(seq)
            if a is not None:
                return a
            time.sleep(0.005)
        raise EmnsError(0, f"no ack for seq {seq} within {timeout_s} s")

    @property
    def last_seq(self) -> int:
        return self._seq

    def _send_loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                self._seq += 1
                msg = {"type": "command", "seq": self._seq, **self._cmd}
                try:
                    assert self._ws is not None
                    self._ws.send(json.dumps(msg))
                except ConnectionClosed as exc:
                    self.error = f"operator socket closed: {exc}"
                    return
            next_t += self._period_s
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _recv_loop(self) -> None:
        assert self._ws is not None
        while not self._stop.is_set():
            try:
                msg = json.loads(self._ws.recv(timeout=0.2))
            except TimeoutError:
                continue
            except ConnectionClosed:
                return
            if msg.get("type") == "ack" and isinstance(msg.get("seq"), int):
                self._acks[msg["seq"]] = msg
                if len(self._acks) > 4096:
                    for k in sorted(self._acks)[:2048]:
                        self._acks.pop(k, None)
                if not msg.get("ok", True) and self.error is None:
                    self.error = msg.get("error")


__all__ = ["TERMINAL_STATES", "EmnsClient", "EmnsError", "Teleop"]
