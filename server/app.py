"""The FastAPI application (docs/architecture.md §7.3–§7.4): REST, WebSockets, static web console.

``create_app(cfg)`` builds the app from one router per resource (``server/routes``), the
WebSocket endpoints (``server/ws``), the body guard (``server/middleware``) and the error
handlers (``server/errors``); its lifespan starts the loop process, the telemetry hub, the
live-session recorder, the claim-timeout watcher and the viser view, and stops them in reverse
order.  Every request/response is a pydantic model (``server/models``) with unknown fields
forbidden and finite numbers; rejected requests change nothing.

Who may do what: reads (``GET``, ``/ws/telemetry``) are open to anyone who can reach the
server (bind 127.0.0.1 by default); control calls need the operator token
(``Authorization: Bearer``); ``POST /api/estop`` needs nothing (stopping is always allowed);
``POST /api/operator/claim`` and trial submission need ``X-API-Key`` when one is configured.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from control.config import Config
from server.config import AppConfig, app_config
from server.errors import install_error_handlers
from server.middleware import BodyGuard, redact_secrets_in_logs
from server.models import ERROR_RESPONSES
from server.routes import control, debug, events, fluoro, health, operator, trials, tune, view3d
from server.state import ServerState
from server.ws import operator as ws_operator
from server.ws import telemetry as ws_telemetry

log = logging.getLogger("emns.server")

WEB_DIR = Path(__file__).resolve().parent.parent / "web"


async def _start(st: ServerState) -> None:
    aloop = asyncio.get_running_loop()
    redact_secrets_in_logs()
    st.start_recording()
    st.hub.add_listener(st.on_frame_bytes)
    st.hub.add_frame_listener(st.on_frame)
    for tid in st.recovered:
        st.event("trial_interrupted", tid)
    if st.start_loop:
        await aloop.run_in_executor(None, st.loop.start)
        st.loop_was_alive = True
        st.event("loop_started", f"pid {st.loop.pid}")
    st.hub.start(aloop)
    s = st.cfg.server
    def viser() -> Any:
        from server.view3d import ViserView

        return ViserView(st.cfg, st.hub.latest_frame, host=s.viser_host, port=s.viser_port, max_hz=s.viser_max_hz,
                         steer=_steer_hooks(st, aloop))

    def foxglove() -> Any:
        from server.foxglove_bridge import FoxgloveBridge

        if st.foxglove_feed is None:                 # built whenever a Foxglove port is configured
            raise RuntimeError("no Foxglove feed")
        return FoxgloveBridge(st.foxglove_feed.static, host=s.host, port=s.foxglove_port)

    if st.start_loop and s.viser_enabled:          # the views follow the loop's frames: none without it
        st.viser = _start_view("viser view", viser)
    if st.start_loop and s.foxglove_port:
        st.foxglove = _start_view("Foxglove server", foxglove)


def _steer_hooks(st: ServerState, aloop: asyncio.AbstractEventLoop) -> Any:
    """The 3D view's click-to-steer hooks: the claim check and the loop submit of this server
    (the view calls them from viser's worker threads; the submit runs on the server's loop)."""
    from control.controllers.resolve import plant_of
    from server.view3d.steer import SteerHooks

    try:
        k = float(plant_of(st.cfg).K_rad_per_nm)
    except ValueError as exc:
        log.warning("3D click-to-steer: %s; setpoints cannot be classified and are not sent", exc)
        k = None

    def submit(command: dict) -> dict:
        return asyncio.run_coroutine_threadsafe(st.submit(command, "operator"), aloop).result(timeout=10.0)

    return SteerHooks(verify=st.claims.verify, submit=submit, deadman_ms=float(st.cfg.safety.deadman_ms),
                      k_rad_per_nm=k)


def _start_view(what: str, make: Callable[[], Any]) -> Any:
    """Build and start a view-only follower of the telemetry (viser, Foxglove); a view that cannot
    start (port taken, missing package) is logged and left out: the console runs without it."""
    try:
        view = make()
        view.start()
        return view
    except Exception as exc:
        log.error("%s not started: %s", what, exc)
        return None


async def _stop(st: ServerState) -> None:
    if st.foxglove is not None:
        st.foxglove.stop()
    if st.viser is not None:
        st.viser.stop()
    st.hub.stop()
    await asyncio.get_running_loop().run_in_executor(None, st.loop.close)
    st.trials.close()
    st.event("server_stopped", "")
    if st.recorder is not None:
        st.recorder.close()
    st.registry.close()


def create_app(cfg: Config | AppConfig, start_loop: bool = True, web_dir: Path | None = None) -> FastAPI:
    """The console's FastAPI app; ``start_loop=False`` runs it without a loop process (routing only:
    no loop, no viser view, no Foxglove server)."""
    st = ServerState(app_config(cfg), start_loop=start_loop)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await _start(st)
        watcher = asyncio.create_task(st.watch())
        try:
            yield
        finally:
            watcher.cancel()
            await _stop(st)

    app = FastAPI(title="emns-console", version="0.1.0", lifespan=lifespan, responses=ERROR_RESPONSES,
                  description="REST and WebSocket API of the eMNS micro-guidewire console (docs/architecture.md §7).")
    app.state.st = st
    app.add_middleware(BodyGuard, max_bytes=st.cfg.server.max_body_bytes)
    install_error_handlers(app)
    for module in (health, operator, control, debug, trials, tune, events, fluoro, view3d, ws_telemetry, ws_operator):
        app.include_router(module.router)
    # the static web console last: /api and /ws take precedence
    wd = web_dir or WEB_DIR
    if (wd / "index.html").exists():
        app.mount("/", StaticFiles(directory=wd, html=True), name="web")
    else:
        @app.get("/", include_in_schema=False)
        async def _no_console() -> JSONResponse:
            return JSONResponse({"detail": f"web console not found in {wd}"}, status_code=404)
    return app


__all__ = ["create_app"]
