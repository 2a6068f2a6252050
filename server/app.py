"""The FastAPI application (docs/architecture.md §7.3–§7.4): REST, WebSockets, static web console.

``create_app(cfg)`` builds the app; its lifespan starts the loop process, the telemetry hub,
the live-session recorder, the trial registry and workers, the claim-timeout watcher and the
viser view, and stops them in reverse order.  Every request body is checked by
:class:`BodyGuard` before FastAPI sees it (size limit → 413 without reading past the limit;
strict JSON: ``NaN``/``Infinity`` literals → 400); every request/response is a pydantic model
with ``extra="forbid"`` and finite numbers.  No CORS middleware: cross-origin pages cannot
call the API.  Rejected requests change nothing.

Who may do what: reads (``GET``, ``/ws/telemetry``) are open to anyone who can reach the
server (bind 127.0.0.1 by default); control calls need the operator token
(``Authorization: Bearer``); ``POST /api/estop`` needs nothing (stopping is always allowed);
``POST /api/operator/claim`` and trial submission need ``X-API-Key`` when one is configured.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import re
import time
from collections import deque
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, Header, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError

from control.config import Config
from control.messages import (
    MAX_ADVANCER_MM_S,
    MAX_ANGLE_DEG,
    MAX_TORQUE_NM,
    Mode,
    SFloat,
    SInt,
    parse_command,
)
from control.recording import McapRecorder
from server.auth import Claim, ClaimError, ClaimManager, bearer_token, load_api_key
from server.loop_process import LoopDiedError, LoopProcess
from server.registry import TERMINAL, TrialRegistry
from server.telemetry_hub import TelemetryHub
from server.trial_worker import TrialManager

log = logging.getLogger("emns.server")

WEB_DIR = Path(__file__).resolve().parent.parent / "web"


# --- wire models ------------------------------------------------------------------------------


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ErrorBody(Body):
    """Every error response: what was wrong, in words."""

    detail: str


class ValidationErrorBody(Body):
    """422: the request does not match its model; ``errors`` lists each offending field."""

    detail: str
    errors: list[dict[str, Any]] = Field(default_factory=list)


# Documented on every operation (OpenAPI), so that clients and the schema fuzzer know them.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorBody, "description": "Malformed body: invalid JSON or a NaN/Infinity literal"},
    401: {"model": ErrorBody, "description": "Missing operator token or API key"},
    403: {"model": ErrorBody, "description": "Wrong or expired operator token, or wrong API key"},
    404: {"model": ErrorBody, "description": "No such trial or output, or a disabled test-only endpoint"},
    409: {"model": ErrorBody, "description": "Refused in the present state (claimed, latched, loop not running)"},
    413: {"model": ErrorBody, "description": "Request body larger than server.max_body_bytes"},
    415: {"model": ErrorBody, "description": "Request body is not application/json"},
    422: {"model": ValidationErrorBody, "description": "Request does not match its model (names the fields)"},
    504: {"model": ErrorBody, "description": "The control loop did not answer in time"},
}


class Ack(Body):
    ok: bool
    error: str | None = None
    seq: int | None = None


class ClaimRequest(Body):
    name: str = Field("operator", min_length=1, max_length=60)


class ClaimResponse(Body):
    token: str
    name: str
    claim_timeout_s: float


class ModeRequest(Body):
    mode: Mode


class SetpointRequest(Body):
    alpha_deg: SFloat = Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)
    beta_deg: SFloat = Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)


class CommandRequest(Body):
    """A teleoperation command over REST: honoured for the deadman time (250 ms) only, like
    one ``/ws/operator`` command message; ``enable`` defaults to true here."""

    seq: SInt = Field(0, ge=0)
    enable: StrictBool = True
    torque_body_nm: tuple[SFloat, SFloat] | None = None
    torque_norm: tuple[SFloat, SFloat] | None = None
    advancer_mm_s: SFloat = Field(0.0, ge=-MAX_ADVANCER_MM_S, le=MAX_ADVANCER_MM_S)
    field_mt: SFloat | None = Field(None, ge=0.0, le=20.0)

    def command(self) -> dict:
        d = {"type": "command", **self.model_dump(exclude_none=True)}
        if self.torque_body_nm is not None and max(abs(x) for x in self.torque_body_nm) > MAX_TORQUE_NM:
            raise ValueError(f"torque_body_nm: |τ| must be ≤ {MAX_TORQUE_NM} N m")
        return d


class EstopRequest(Body):
    reason: str = Field("REST e-stop", max_length=200)


class FaultKnobsRequest(Body):
    """Test-only twin fault knobs (``server.allow_fault_injection``): names of
    ``control.twin.faults.FaultKnobs``; ``clear`` resets all knobs first."""

    clear: bool = False
    set: dict[str, bool | int | float | None] = Field(default_factory=dict)


class TrialCreated(Body):
    id: str


class TrialRecord(Body):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=True)
    id: str
    name: str
    spec: dict[str, Any]
    realtime: bool
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    metrics: dict[str, Any] | None = None
    out_dir: str | None = None
    paths: dict[str, str] | None = None
    error: str | None = None


class LoopHealth(Body):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=True)
    alive: bool
    pid: int | None
    starts: int
    heartbeat_age_s: float | None
    stats: dict[str, Any] | None = None


class Health(Body):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=True)
    status: Literal["ok", "fault"]
    state: str
    reason: str | None
    uptime_s: float
    loop: LoopHealth
    operator: dict[str, Any]
    clients: dict[str, int]
    frames: dict[str, int]
    viser_url: str | None
    recording: str | None


# --- strict bodies ----------------------------------------------------------------------------


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number literal {name} is not allowed in JSON")


def strict_json_loads(data: bytes | str) -> Any:
    """``json.loads`` that rejects ``NaN``/``Infinity``/``-Infinity`` literals and JSON nested
    too deeply for the parser (``RecursionError`` → ``ValueError``, never a 500)."""
    try:
        return json.loads(data, parse_constant=_reject_constant)
    except RecursionError:
        raise ValueError("JSON nested too deeply") from None


class BodyGuard:
    """ASGI middleware: request-body size limit (413, checked on Content-Length and while
    streaming, never reading past the limit) and strict JSON (400) for every body."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        cl = headers.get(b"content-length")
        if cl is not None:
            if not cl.isdigit():
                await _reply(send, 400, "invalid Content-Length header")
                return
            if int(cl) > self.max_bytes:
                await _reply(send, 413, f"request body of {int(cl)} B exceeds the limit of {self.max_bytes} B")
                return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await _reply(send, 413, f"request body exceeds the limit of {self.max_bytes} B")
                return
            chunks.append(chunk)
            more = msg.get("more_body", False)
        body = b"".join(chunks)
        if body.strip():
            ctype = headers.get(b"content-type", b"").split(b";")[0].strip().lower()
            if ctype not in (b"application/json", b""):
                await _reply(send, 415, f"request body must be application/json, got {ctype.decode(errors='replace')}")
                return
            try:
                strict_json_loads(body)
            except (ValueError, UnicodeDecodeError) as exc:
                await _reply(send, 400, f"request body is not valid JSON: {exc}")
                return
        done = False

        async def replay() -> dict:
            nonlocal done
            if not done:
                done = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _reply(send: Any, status: int, detail: str) -> None:
    payload = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]})
    await send({"type": "http.response.body", "body": payload})


def _validation_message(errors: list[dict]) -> str:
    parts = []
    for e in errors:
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
        parts.append(f"{loc or 'body'}: {e.get('msg')}")
    return "; ".join(parts)


# --- secrets in logs ----------------------------------------------------------------------------

_SECRET_QUERY = re.compile(r"(?i)\b(token|api_key|key)=[^&\s\"']+")
_SECRET_JSON = re.compile(r"(?i)(\"(?:token|api_key)\"\s*:\s*\")[^\"]*")


class RedactSecrets(logging.Filter):
    """Replace secrets in log records with ``***``: ``token=…`` (and ``api_key=``/``key=``) query
    values — uvicorn logs every WebSocket path with its query string at info level and the
    console passes the operator token as ``/ws/operator?token=`` — and ``"token": "…"`` in JSON
    (at debug level the WebSocket protocol logs message text, e.g. the auth message)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            msg = record.getMessage()
        except Exception:
            return True
        if "token" in msg.lower() or "key" in msg.lower():
            red = _SECRET_JSON.sub(r"\1***", _SECRET_QUERY.sub(r"\1=***", msg))
            if red != msg:
                record.msg, record.args = red, None
        return True


def redact_secrets_in_logs() -> None:
    """Install :class:`RedactSecrets` on uvicorn's loggers and ours (idempotent)."""
    for name in ("uvicorn.error", "uvicorn.access", "uvicorn", "emns.server"):
        lg = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in lg.filters):
            lg.addFilter(RedactSecrets())


# --- the server state ---------------------------------------------------------------------------


class ServerState:
    """Everything the routes share (one instance per app)."""

    def __init__(self, cfg: Config, start_loop: bool = True) -> None:
        self.cfg = cfg
        s = cfg.server
        self.cfg_dict = cfg.model_dump(mode="json")
        self.start_loop = start_loop
        self.record_dir = Path(s.record_dir).resolve()
        self.record_dir.mkdir(parents=True, exist_ok=True)
        self.claims = ClaimManager(s.claim_timeout_s, load_api_key(s.api_key_env, s.api_key_file))
        self.loop = LoopProcess(self.cfg_dict, seed=s.loop_seed, allow_fault_injection=s.allow_fault_injection,
                                start_timeout_s=s.loop_start_timeout_s)
        self.hub = TelemetryHub(lambda: self.loop.ring, max_hz=s.telemetry_max_hz)
        reg_path = Path(s.registry_file)
        self.registry = TrialRegistry(reg_path if reg_path.is_absolute() else self.record_dir / reg_path)
        self.recovered = self.registry.recover()
        self.recorder: McapRecorder | None = None
        self.trials = TrialManager(self.registry, self.cfg_dict, self.record_dir / "trials",
                                   workers=s.batch_trial_workers, on_event=self.event)
        self.events: deque[dict] = deque(maxlen=500)
        self.t_start = time.time()
        self.n_operator_ws = 0
        self.loop_was_alive = False
        self.viser: Any = None
        self._seen_events: deque[tuple] = deque(maxlen=64)

    # -- events and recording --
    def event(self, kind: str, message: str, data: dict | None = None) -> None:
        ev = {"t": time.time(), "kind": kind, "message": message, "data": data or {}}
        self.events.append(ev)
        if self.recorder is not None:
            self.recorder.write("/events", ev)
        log.info("event %s: %s", kind, message)

    def record_command(self, source: str, command: dict, ack: dict) -> None:
        if self.recorder is not None:
            self.recorder.write("/commands", {"source": source, "command": command, "ack": ack})

    def on_frame_bytes(self, idx: int, wall_t: float, data: bytes) -> None:
        if self.recorder is not None:
            self.recorder.write("/telemetry", data, int(wall_t * 1e9))
        self.trials.on_frame_bytes(wall_t, data)

    def on_frame(self, frame: dict) -> None:
        for ev in frame.get("events") or ():
            key = (ev.get("t"), ev.get("code"), ev.get("message"))
            if key not in self._seen_events:
                self._seen_events.append(key)
                if self.recorder is not None:
                    self.recorder.write("/events", {"t": time.time(), "kind": f"loop.{ev.get('code')}",
                                                    "message": str(ev.get("message")), "data": ev})
        self.trials.on_frame(frame, self._fetch_trial_result)

    def _fetch_trial_result(self) -> dict | None:
        return self.loop.call("trial_result").result(timeout=self.cfg.server.loop_call_timeout_s)

    # -- loop calls --
    async def call(self, op: str, payload: Any = None, timeout_s: float | None = None) -> dict:
        fut = self.loop.call(op, payload)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout_s or self.cfg.server.loop_call_timeout_s)
        except TimeoutError:
            raise HTTPException(504, f"the control loop did not answer {op!r} in time") from None
        except LoopDiedError as exc:
            raise HTTPException(409, f"{exc}; POST /api/reset restarts it") from None

    async def submit(self, command: dict, source: str) -> dict:
        ack = await self.call("submit", {"command": command, "source": source})
        self.record_command(source, command, ack)
        return ack

    async def submit_or_409(self, command: dict, source: str) -> Ack:
        ack = await self.submit(command, source)
        if not ack.get("ok"):
            raise HTTPException(409, ack.get("error") or "refused by the control loop")
        return Ack(ok=True, error=None, seq=ack.get("seq"))

    async def release_operator(self, why: str) -> None:
        """Zero the operator's command and give the currents back (owner None)."""
        with contextlib.suppress(HTTPException):
            await self.submit({"type": "command", "enable": False}, "operator")
        with contextlib.suppress(HTTPException):
            await self.submit({"type": "claim", "owner": None}, "server")
        self.event("release", why)

    def state_now(self) -> tuple[str, str | None]:
        if not self.loop.alive:
            return "fault", self.loop.death_reason or "loop process is not running"
        f = self.hub.latest_frame()
        return (f.get("state", "idle") if f else "idle"), None


# --- dependencies -------------------------------------------------------------------------------


def require_operator(request: Request, authorization: str | None = Header(None)) -> Claim:
    """The operator claim whose token the request carries (401 missing, 403 wrong)."""
    try:
        return request.app.state.st.claims.verify(bearer_token(authorization))
    except ClaimError as exc:
        raise HTTPException(exc.status, exc.message) from None


def require_api_key(request: Request, x_api_key: str | None = Header(None)) -> None:
    """The configured API key, when there is one (401 missing, 403 wrong)."""
    try:
        request.app.state.st.claims.check_api_key(x_api_key)
    except ClaimError as exc:
        raise HTTPException(exc.status, exc.message) from None


OperatorClaim = Annotated[Claim, Depends(require_operator)]
ApiKey = Annotated[None, Depends(require_api_key)]


# --- the app --------------------------------------------------------------------------------------


def create_app(cfg: Config, start_loop: bool = True, web_dir: Path | None = None) -> FastAPI:
    """The console's FastAPI app (lifespan starts/stops the loop process and the services)."""
    st = ServerState(cfg, start_loop=start_loop)
    scfg = cfg.server

    @asynccontextmanager
    async def lifespan(app: FastAPI):  # type: ignore[no-untyped-def]
        aloop = asyncio.get_running_loop()
        redact_secrets_in_logs()
        if scfg.record_live:
            st.recorder = McapRecorder(st.record_dir / "live" / time.strftime("session-%Y%m%d-%H%M%S.mcap"),
                                       flush_interval_s=scfg.recording_flush_s,
                                       metadata={"kind": "live", "config": json.dumps(st.cfg_dict)})
        st.hub.add_listener(st.on_frame_bytes)
        st.hub.add_frame_listener(st.on_frame)
        for tid in st.recovered:
            st.event("trial_interrupted", tid)
        if start_loop:
            await aloop.run_in_executor(None, st.loop.start)
            st.loop_was_alive = True
            st.event("loop_started", f"pid {st.loop.pid}")
        st.hub.start(aloop)
        if scfg.viser_enabled:
            try:
                from server.viser_view import ViserView

                st.viser = ViserView(cfg, st.hub.latest_frame, host=scfg.viser_host, port=scfg.viser_port,
                                     max_hz=scfg.viser_max_hz)
                st.viser.start()
            except Exception as exc:
                log.error("viser view not started: %s", exc)
                st.viser = None
        watcher = asyncio.create_task(_watch(st))
        try:
            yield
        finally:
            watcher.cancel()
            if st.viser is not None:
                st.viser.stop()
            st.hub.stop()
            await aloop.run_in_executor(None, st.loop.close)
            st.trials.close()
            st.event("server_stopped", "")
            if st.recorder is not None:
                st.recorder.close()
            st.registry.close()

    app = FastAPI(title="emns-console", version="0.1.0", lifespan=lifespan, responses=ERROR_RESPONSES,
                  description="REST and WebSocket API of the eMNS micro-guidewire console (docs/architecture.md §7).")
    app.state.st = st
    app.add_middleware(BodyGuard, max_bytes=scfg.max_body_bytes)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        errs = [{k: v for k, v in e.items() if k in ("loc", "msg", "type")} for e in exc.errors()]
        return JSONResponse(status_code=422, content={"detail": _validation_message(errs), "errors": errs})

    # -- reads --
    @app.get("/api/health", response_model=Health)
    async def health() -> Health:
        stats = None
        if st.loop.alive:
            with contextlib.suppress(HTTPException):
                stats = (await st.call("stats", timeout_s=0.5)).get("stats")
        state, reason = st.state_now()
        ring = st.loop.ring
        hb = None
        if ring is not None and st.loop.alive:
            age = ring.heartbeat_age_s()
            hb = age if age != float("inf") else None
        c = st.claims.current
        return Health(
            status="fault" if state == "fault" and reason else "ok", state=state, reason=reason,
            uptime_s=time.time() - st.t_start,
            loop=LoopHealth(alive=st.loop.alive, pid=st.loop.pid, starts=st.loop.starts, heartbeat_age_s=hb,
                            stats=stats),
            operator={"claimed": c is not None, "name": c.name if c else None, "idle_s": st.claims.idle_s(),
                      "api_key_required": st.claims.api_key_required},
            clients={"telemetry": st.hub.n_clients, "operator": st.n_operator_ws},
            frames={"seen": st.hub.frames_seen, "missed": st.hub.frames_missed},
            viser_url=st.viser.url if st.viser is not None else None,
            recording=str(st.recorder.path) if st.recorder is not None else None,
        )

    @app.get("/api/state", response_model=dict[str, Any])
    async def state() -> dict[str, Any]:
        f = st.hub.latest_frame()
        if f is None:
            raise HTTPException(503, "no telemetry yet")
        if not st.loop.alive:
            f = {**f, "state": "fault",
                 "faults": [*f.get("faults", []), {"code": "loop_died", "message": st.state_now()[1], "t": f.get("t")}]}
        return f

    @app.get("/api/config", response_model=dict[str, Any])
    async def config() -> dict[str, Any]:
        return st.cfg_dict

    @app.get("/api/events", response_model=list[dict[str, Any]])
    async def events() -> list[dict[str, Any]]:
        return list(st.events)

    # -- operator claim --
    @app.post("/api/operator/claim", response_model=ClaimResponse)
    async def claim(body: ClaimRequest | None = None, x_api_key: str | None = Header(None)) -> ClaimResponse:
        name = body.name if body else "operator"
        try:
            c = st.claims.claim(name, x_api_key)
        except ClaimError as exc:
            raise HTTPException(exc.status, exc.message) from None
        if st.trials.realtime_id is not None:
            # checked before the loop is told anything: a claim would take the currents from the trial
            st.claims.force_release()
            raise HTTPException(409, f"realtime trial {st.trials.realtime_id} holds the system; cancel it first")
        if st.loop.alive:
            f0 = st.hub.latest_frame()
            seq0 = f0.get("seq", -1) if f0 else -1
            try:
                ack = await st.submit({"type": "claim", "owner": "operator"}, "server")
            except HTTPException:
                st.claims.force_release()
                raise
            if not ack.get("ok"):
                st.claims.force_release()
                raise HTTPException(409, ack.get("error") or "the loop refused the claim")
            # the loop applies the claim at its next period: return once a later frame shows it (≤ 3 s)
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end:
                f = st.hub.latest_frame()
                if f is not None and f.get("seq", -1) > seq0 + 1 and f.get("owner") == "operator":
                    break
                await asyncio.sleep(0.005)
        st.event("claim", f"operator {name!r}")
        return ClaimResponse(token=c.token, name=c.name, claim_timeout_s=st.claims.claim_timeout_s)

    @app.post("/api/operator/release", response_model=Ack)
    async def release(authorization: str | None = Header(None)) -> Ack:
        try:
            c = st.claims.release(bearer_token(authorization))
        except ClaimError as exc:
            raise HTTPException(exc.status, exc.message) from None
        if st.loop.alive:
            await st.release_operator(f"operator {c.name!r} released")
        return Ack(ok=True)

    # -- control --
    @app.put("/api/mode", response_model=Ack)
    async def mode(body: ModeRequest, _: OperatorClaim) -> Ack:
        return await st.submit_or_409({"type": "mode", "mode": body.mode}, "operator")

    @app.put("/api/setpoint", response_model=Ack)
    async def setpoint(body: SetpointRequest, _: OperatorClaim) -> Ack:
        return await st.submit_or_409({"type": "setpoint", **body.model_dump()}, "operator")

    @app.put("/api/command", response_model=Ack)
    async def command(body: CommandRequest, _: OperatorClaim) -> Ack:
        try:
            cmd = body.command()
            parse_command(cmd)
        except (ValueError, ValidationError) as exc:
            raise HTTPException(422, str(exc)) from None
        return await st.submit_or_409(cmd, "operator")

    @app.post("/api/estop", response_model=Ack)
    async def estop(body: EstopRequest | None = None) -> Ack:
        reason = body.reason if body else "REST e-stop"
        st.event("estop", reason)
        return await st.submit_or_409({"type": "estop", "reason": reason}, "server")

    @app.post("/api/reset", response_model=Ack)
    async def reset(c: OperatorClaim) -> Ack:
        if not st.loop.alive:
            await _restart_loop(st, "reset after loop death")
            return Ack(ok=True)
        return await st.submit_or_409({"type": "reset"}, "operator")

    @app.post("/api/debug/fault_knobs", response_model=Ack)
    async def fault_knobs(body: FaultKnobsRequest) -> Ack:
        if not scfg.allow_fault_injection:
            raise HTTPException(404, "fault injection is disabled (server.allow_fault_injection: false)")
        res = await st.call("fault_knobs", body.model_dump())
        if not res.get("ok"):
            raise HTTPException(409, res.get("error"))
        st.event("fault_knobs", json.dumps(body.model_dump()))
        return Ack(ok=True)

    @app.post("/api/debug/kill_loop", response_model=Ack)
    async def kill_loop() -> Ack:
        if not scfg.allow_fault_injection:
            raise HTTPException(404, "fault injection is disabled (server.allow_fault_injection: false)")
        st.loop.kill_for_test()
        return Ack(ok=True)

    # -- trials --
    from server.routes.trials import add_trial_routes

    add_trial_routes(app, st)

    # -- websockets --
    @app.websocket("/ws/telemetry")
    async def ws_telemetry(ws: WebSocket) -> None:
        await ws.accept()
        try:
            credit = int(ws.query_params.get("credit", scfg.telemetry_initial_credit))
        except ValueError:
            credit = scfg.telemetry_initial_credit
        credit = max(0, min(credit, scfg.telemetry_max_credit))
        c = st.hub.register(credit)
        lock = asyncio.Lock()

        async def send(text: str) -> None:
            async with lock:
                await ws.send_text(text)

        task = asyncio.create_task(st.hub.sender(c, send))
        try:
            while True:
                frame = await ws.receive()
                if frame["type"] == "websocket.disconnect":
                    break
                raw = frame.get("text")
                if raw is None:
                    await send(json.dumps({"type": "error", "error": "binary messages are not accepted"}))
                    continue
                try:
                    msg = strict_json_loads(raw)
                    if not isinstance(msg, dict):
                        raise ValueError("message must be a JSON object")
                    kind = msg.get("type")
                    if kind == "credit":
                        n = msg.get("n")
                        if not isinstance(n, int) or isinstance(n, bool) or not 0 < n <= scfg.telemetry_max_credit:
                            raise ValueError(f"credit n must be an integer in 1..{scfg.telemetry_max_credit}")
                        c.credit = min(c.credit + n, scfg.telemetry_max_credit)
                    elif kind == "ack":
                        c.credit = min(c.credit + 1, scfg.telemetry_max_credit)
                    else:
                        raise ValueError(f"unknown message type {kind!r} (expected 'credit' or 'ack')")
                    c.wake.set()
                except ValueError as exc:
                    await send(json.dumps({"type": "error", "error": str(exc)}))
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            task.cancel()
            st.hub.unregister(c)

    @app.websocket("/ws/operator")
    async def ws_operator(ws: WebSocket) -> None:
        await _operator_session(st, ws)

    # -- static web console (last: /api and /ws take precedence) --
    wd = web_dir or WEB_DIR
    if (wd / "index.html").exists():
        app.mount("/", StaticFiles(directory=wd, html=True), name="web")
    else:
        @app.get("/", include_in_schema=False)
        async def _no_console() -> JSONResponse:
            return JSONResponse({"detail": f"web console not found in {wd}"}, status_code=404)

    app.state.file_response = FileResponse
    return app


async def _restart_loop(st: ServerState, why: str) -> None:
    st.trials.realtime_lost("the loop process died during the trial")
    aloop = asyncio.get_running_loop()
    try:
        await aloop.run_in_executor(None, st.loop.restart)
    except LoopDiedError as exc:
        raise HTTPException(500, f"loop restart failed: {exc}") from None
    st.hub.reset_ring()
    st.loop_was_alive = True
    st.event("loop_restarted", f"{why}; pid {st.loop.pid}")
    if st.claims.current is not None:
        await st.submit({"type": "claim", "owner": "operator"}, "server")


async def _watch(st: ServerState) -> None:
    """Claim timeout and loop-death watcher (every 0.2 s)."""
    while True:
        await asyncio.sleep(0.2)
        try:
            expired = st.claims.expire()
            if expired is not None and st.loop.alive:
                await st.release_operator(f"claim of {expired.name!r} timed out "
                                          f"({st.claims.claim_timeout_s} s without a message)")
            elif expired is not None:
                st.event("release", f"claim of {expired.name!r} timed out")
            if st.loop_was_alive and not st.loop.alive:
                st.loop_was_alive = False
                st.event("loop_died", st.loop.death_reason or "loop process died")
                st.trials.realtime_lost("the loop process died during the trial")
                if st.cfg.server.loop_auto_restart:
                    with contextlib.suppress(HTTPException):
                        await _restart_loop(st, "automatic restart")
        except Exception:
            log.exception("watcher")


WS_AUTH_TIMEOUT_S = 5.0


async def _operator_session(st: ServerState, ws: WebSocket) -> None:
    """``/ws/operator``: token by ``?token=`` or a first ``{"type": "auth", "token"}`` message;
    then commands (control.messages) each acked ``{type: "ack", seq, ok, error}``."""
    await ws.accept()
    token = ws.query_params.get("token")
    try:
        if token is None:
            frame = await asyncio.wait_for(ws.receive(), WS_AUTH_TIMEOUT_S)
            if frame["type"] == "websocket.disconnect":
                return
            try:
                first = strict_json_loads(frame["text"]) if frame.get("text") is not None else None
            except ValueError:
                first = None
            if not isinstance(first, dict) or first.get("type") != "auth" or not isinstance(first.get("token"), str):
                await ws.send_text(json.dumps({"type": "error", "error": "first message must be "
                                                                         '{"type": "auth", "token": "<token>"}'}))
                await ws.close(code=4401)
                return
            token = first["token"]
        try:
            c = st.claims.verify(token)
        except ClaimError as exc:
            await ws.send_text(json.dumps({"type": "error", "error": exc.message}))
            await ws.close(code=4401 if exc.status == 401 else 4403)
            return
    except (TimeoutError, WebSocketDisconnect):
        with contextlib.suppress(Exception):
            await ws.close(code=4401)
        return
    st.n_operator_ws += 1
    await ws.send_text(json.dumps({"type": "hello", "name": c.name, "claim_timeout_s": st.claims.claim_timeout_s}))
    # A reader task queues what arrives; this task answers in order.  Newest command wins: a
    # "command" message still queued behind a newer one is acked as superseded and never reaches
    # the loop, so a server that falls behind never applies stale teleoperation commands late
    # (to the loop a late command would look fresh to the deadman).
    pending: deque[str | None] = deque()
    wake = asyncio.Event()
    gone = asyncio.Event()

    async def reader() -> None:
        try:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                if len(pending) >= OPERATOR_MAX_PENDING:
                    pending.popleft()          # overloaded: the oldest goes unanswered
                pending.append(msg.get("text"))
                wake.set()
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            gone.set()
            wake.set()

    rx = asyncio.create_task(reader())
    try:
        while not (gone.is_set() and not pending):
            await wake.wait()
            wake.clear()
            while pending:
                raw = pending.popleft()
                if raw is None:
                    await ws.send_text(json.dumps({"type": "error", "error": "binary messages are not accepted"}))
                    continue
                try:
                    st.claims.verify(token)
                except ClaimError as exc:
                    await ws.send_text(json.dumps({"type": "error", "error": exc.message}))
                    await ws.close(code=4403)
                    return
                seq = _command_seq(raw)
                if seq is not False and any(_command_seq(r) is not False for r in pending if r is not None):
                    reply = {"type": "ack", "seq": seq, "ok": True, "error": None, "superseded": True,
                             "server_t": time.time()}
                else:
                    reply = await _operator_message(st, raw)
                await ws.send_text(json.dumps(reply))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        rx.cancel()
        st.n_operator_ws -= 1
        # Disconnect = release of the deadman: an explicit zero (the claim itself stays until timeout).
        if st.loop.alive and st.claims.current is not None:
            with contextlib.suppress(HTTPException):
                await st.submit({"type": "command", "enable": False}, "operator")


OPERATOR_MAX_PENDING = 256


def _command_seq(raw: str) -> int | bool | None:
    """The ``seq`` of a valid ``command`` message (None without one), False for anything else."""
    if '"command"' not in raw:
        return False
    try:
        msg = strict_json_loads(raw)
        if not isinstance(msg, dict) or msg.get("type") != "command":
            return False
        parse_command(msg)
    except (ValueError, ValidationError):
        return False
    seq = msg.get("seq")
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


async def _operator_message(st: ServerState, raw: str) -> dict:
    seq = None
    try:
        msg = strict_json_loads(raw)
        if not isinstance(msg, dict):
            raise ValueError("message must be a JSON object")
        kind = msg.get("type")
        if kind == "ping":
            return {"type": "pong", "seq": msg.get("seq"), "server_t": time.time()}
        if kind in ("claim", "auth"):
            raise ValueError(f"message type {kind!r} is not accepted here (claim over REST)")
        if kind != "command" and "seq" in msg:
            seq = msg.pop("seq")
            if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
                raise ValueError("seq must be a non-negative integer")
        else:
            seq = msg.get("seq") if isinstance(msg.get("seq"), int) else None
        parse_command(msg)
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())
        return {"type": "ack", "seq": seq, "ok": False, "error": f"invalid message: {errs}"}
    except ValueError as exc:
        return {"type": "ack", "seq": seq, "ok": False, "error": f"invalid message: {exc}"}
    source = "server" if msg.get("type") == "estop" else "operator"
    try:
        ack = await st.submit(msg, source)
    except HTTPException as exc:
        return {"type": "ack", "seq": seq, "ok": False, "error": exc.detail}
    if msg.get("type") == "estop":
        st.event("estop", str(msg.get("reason", "operator e-stop")))
    return {"type": "ack", "seq": seq if seq is not None else ack.get("seq"), "ok": bool(ack.get("ok")),
            "error": ack.get("error"), "server_t": time.time()}


__all__ = ["TERMINAL", "BodyGuard", "ServerState", "create_app", "strict_json_loads"]
