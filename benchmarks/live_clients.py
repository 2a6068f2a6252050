"""The live benchmark's clients, all on one asyncio loop in the benchmark's process: telemetry
viewers (acking every frame, or slow), an operator holding the deadman, a websocket client on the
viser port, and a REST poller.  :func:`load_phase` runs a :class:`LoadSpec` for a given time."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from dataclasses import dataclass
from importlib.metadata import version
from typing import Any

import numpy as np

from benchmarks.timing import pct
from tests.harness import Server

SLOW_HOLD_S = 0.5             # the slow viewer keeps each frame this long before acking
OPERATOR_HZ = 50.0
STEER_HZ = 0.5                # the steering operator's torque direction turns at this rate


@dataclass(frozen=True)
class LoadSpec:
    """What runs during a phase: ``viewers`` acking telemetry clients (plus one slow one), an
    operator at OPERATOR_HZ with the deadman held, REST polling at ``rest_hz``; a viser client
    always.  The operator holds the attitude setpoint (``steer_norm`` 0) or steers in manual
    torque mode: ``torque_norm`` of magnitude ``steer_norm`` (of ``controllers.manual.
    max_torque_nm``) turning at STEER_HZ, so that part of each turn lies beyond what the
    pseudoinverse realises within the current limit at the pose (the constrained allocation
    active) and part within it."""

    viewers: int
    slow_viewer: bool
    operator: bool
    rest_hz: float
    steer_norm: float = 0.0


async def telemetry_client(url: str, stop: asyncio.Event, lat_ms: list[float], slow: bool) -> None:
    """Acks every frame (normal) or holds each frame SLOW_HOLD_S before acking (slow); records
    receive time − ``loop_wall_t`` (ms, same machine clock) of every frame."""
    from websockets.asyncio.client import connect

    async with connect(f"{url}/ws/telemetry?credit={1 if slow else 4}", max_size=2**22) as ws:
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            t_rx = time.time()
            msg = json.loads(raw)
            if msg.get("type") != "telemetry":
                continue
            lat_ms.append((t_rx - msg["loop_wall_t"]) * 1e3)
            if slow:
                await asyncio.sleep(SLOW_HOLD_S)
            await ws.send(json.dumps({"type": "ack", "seq": msg["seq"]}))


async def operator_client(url: str, token: str, stop: asyncio.Event, rtt_ms: list[float],
                          refused: list[str], steer_norm: float = 0.0) -> None:
    """Attitude mode (``steer_norm`` 0) or manual torque mode steering (see ``LoadSpec``), then
    ``command`` messages at OPERATOR_HZ with enable held; records the ack round trip (ms) of
    every command."""
    from websockets.asyncio.client import connect

    sent: dict[int, float] = {}
    async with connect(f"{url}/ws/operator?token={token}") as ws:
        hello = json.loads(await ws.recv())
        if hello.get("type") != "hello":
            raise RuntimeError(f"operator websocket refused: {hello}")
        await ws.send(json.dumps({"type": "mode", "mode": "manual" if steer_norm else "attitude", "seq": 0}))

        async def receiver() -> None:
            async for raw in ws:
                t_rx = time.perf_counter()
                msg = json.loads(raw)
                if msg.get("type") != "ack":
                    continue
                if not msg.get("ok"):
                    refused.append(str(msg.get("error")))
                t_tx = sent.pop(msg.get("seq"), None)
                if t_tx is not None:
                    rtt_ms.append((t_rx - t_tx) * 1e3)

        rx = asyncio.create_task(receiver())
        seq, dt = 0, 1.0 / OPERATOR_HZ
        t_next = t_start = time.perf_counter()
        try:
            while not stop.is_set():
                seq += 1
                sent[seq] = now = time.perf_counter()
                phi = 2.0 * np.pi * STEER_HZ * (now - t_start)
                torque = [round(steer_norm * np.cos(phi), 6), round(steer_norm * np.sin(phi), 6)]
                await ws.send(json.dumps({"type": "command", "seq": seq, "enable": True, "torque_norm": torque}))
                t_next += dt
                await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
            await ws.send(json.dumps({"type": "command", "seq": seq + 1, "enable": False}))
            await asyncio.sleep(0.1)
        finally:
            rx.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await rx


async def viser_client(port: int, stop: asyncio.Event, counts: dict[str, int]) -> None:
    """A websocket client on the viser port (the browser's protocol version), draining messages."""
    from websockets.asyncio.client import connect

    async with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{version('viser')}"],
                       max_size=2**26) as ws:
        while not stop.is_set():
            try:
                msg = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            counts["messages"] += 1
            counts["bytes"] += len(msg)


async def rest_poller(url: str, stop: asyncio.Event, hz: float, lat_ms: list[float]) -> None:
    """``GET /api/state`` at ``hz``; the latency (ms) of every 200."""
    import httpx

    async with httpx.AsyncClient(base_url=url, timeout=5.0) as h:
        dt = 1.0 / hz
        while not stop.is_set():
            t0 = time.perf_counter()
            r = await h.get("/api/state")
            if r.status_code == 200:
                lat_ms.append((time.perf_counter() - t0) * 1e3)
            await asyncio.sleep(max(0.0, dt - (time.perf_counter() - t0)))


async def load_phase(srv: Server, spec: LoadSpec, seconds: float) -> dict[str, Any]:
    """Every client of ``spec`` at once; figures from the measurement window only (after a 1 s
    warm-up).  ``window`` is the wall-time window (s) to cut the loop's frames with."""
    import httpx

    async with httpx.AsyncClient(base_url=srv.url, timeout=10.0) as h:
        token = None
        if spec.operator:
            r = await h.post("/api/operator/claim", json={"name": "benchmark"})
            r.raise_for_status()
            token = r.json()["token"]
            if (await h.get("/api/state")).json()["state"] in ("fault", "estop"):
                await h.post("/api/reset", headers={"Authorization": f"Bearer {token}"})
        stop = asyncio.Event()
        normal: list[list[float]] = [[] for _ in range(spec.viewers)]
        slow: list[float] = []
        rtt: list[float] = []
        refused: list[str] = []
        rest: list[float] = []
        viser = {"messages": 0, "bytes": 0}
        tasks = [asyncio.create_task(telemetry_client(srv.ws, stop, lat, False)) for lat in normal]
        tasks += [asyncio.create_task(viser_client(srv.viser_port, stop, viser)),
                  asyncio.create_task(rest_poller(srv.url, stop, spec.rest_hz, rest))]
        if spec.slow_viewer:
            tasks.append(asyncio.create_task(telemetry_client(srv.ws, stop, slow, True)))
        if token is not None:
            tasks.append(asyncio.create_task(operator_client(srv.ws, token, stop, rtt, refused, spec.steer_norm)))
        await asyncio.sleep(1.0)                          # connect and settle
        marks = [len(x) for x in normal]
        m_slow, m_rtt, m_rest, m_msg, m_bytes = len(slow), len(rtt), len(rest), viser["messages"], viser["bytes"]
        t0 = time.time()
        clients = (await h.get("/api/health")).json()["clients"]
        await asyncio.sleep(seconds)
        t1 = time.time()
        stop.set()
        results = await asyncio.gather(*tasks, return_exceptions=True)
        if token is not None:
            await h.post("/api/operator/release", headers={"Authorization": f"Bearer {token}"})
    lat = [v for x, m in zip(normal, marks, strict=True) for v in x[m:]]
    return {
        "window": (t0, t1),
        "seconds": seconds,
        "viewers": spec.viewers,
        "rest_hz": spec.rest_hz,
        "fresh_frame_latency_ms": pct(lat, (50, 95, 99, 100)),
        "viewer_rate_hz": round(float(np.mean([len(x) - m for x, m in zip(normal, marks, strict=True)])) / seconds, 1),
        "slow_client_frame_age_ms": pct(slow[m_slow:], (50, 100)),
        "operator_ack_rtt_ms": pct(rtt[m_rtt:], (50, 95, 100)),
        "operator_commands_refused": len(refused),
        "operator_refusals": sorted(set(refused))[:3],
        "rest_state_latency_ms": pct(rest[m_rest:], (50, 95, 100)),
        "viser_messages_per_s": round((viser["messages"] - m_msg) / seconds, 1),
        "viser_kb_per_s": round((viser["bytes"] - m_bytes) / seconds / 1e3, 1),
        "server_clients": clients,
        "client_errors": [f"{type(e).__name__}: {e}" for e in results if isinstance(e, BaseException)],
    }
