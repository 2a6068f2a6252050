"""Reads, open to anyone who can reach the server: ``/api/health``, ``/api/state`` (the newest
telemetry frame) and ``/api/config`` (the timeline, ``/api/events``, is ``server/routes/events.py``)."""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, HTTPException

from server.deps import State
from server.models import Health, LoopHealth

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=Health)
async def health(st: State) -> Health:
    # the newest stats the loop pushed (2 Hz, server/loop_process.py), never a round trip to a busy loop
    got = st.loop.latest_stats() if st.loop.alive else None
    stats, stats_age = got if got is not None else (None, None)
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
                        stats=stats, stats_age_s=stats_age),
        operator={"claimed": c is not None, "name": c.name if c else None, "idle_s": st.claims.idle_s(),
                  "api_key_required": st.claims.api_key_required},
        clients={"telemetry": st.hub.n_clients, "operator": st.n_operator_ws},
        frames={"seen": st.hub.frames_seen, "missed": st.hub.frames_missed},
        viser_url=st.viser.url if st.viser is not None else None,
        recording=str(st.recorder.path) if st.recorder is not None else None,
    )


@router.get("/state", response_model=dict[str, Any])
async def state(st: State) -> dict[str, Any]:
    f = st.hub.latest_frame()
    if f is None:
        raise HTTPException(503, "no telemetry yet")
    if not st.loop.alive:
        f = {**f, "state": "fault",
             "faults": [*f.get("faults", []), {"code": "loop_died", "message": st.state_now()[1], "t": f.get("t")}]}
    return f


@router.get("/config", response_model=dict[str, Any])
async def config(st: State) -> dict[str, Any]:
    return st.cfg_dict
