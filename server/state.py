"""What the routes and WebSockets share: :class:`ServerState`, one per app (docs/architecture.md §7).

It owns the loop process handle, the telemetry hub, the live-session recorder, the trial
registry and manager, the operator claim and the event log; :meth:`ServerState.watch` is the
claim-timeout and loop-death watcher the lifespan runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import Coroutine
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from fastapi import HTTPException

from control.foxglove_messages import SceneStatic
from control.recording import McapRecorder
from server.auth import ClaimManager, load_api_key
from server.config import AppConfig
from server.events import EventKind, EventLog, SessionEvent, TelemetryEvents, event_json_schema, event_to_wire
from server.fluoro import FluoroFrames
from server.foxglove_bridge import FoxgloveFeed
from server.loop_process import LoopDiedError, LoopProcess
from server.models import Ack
from server.registry import TrialRegistry
from server.telemetry_hub import TelemetryHub
from server.trial_worker import TrialManager
from server.tune_jobs import TuneJobs

log = logging.getLogger("emns.server")


class ServerState:
    """Everything the routes share (one instance per app)."""

    def __init__(self, cfg: AppConfig, start_loop: bool = True) -> None:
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
        scene = SceneStatic.from_config(self.cfg) if s.record_foxglove or s.foxglove_port else None
        self.scene = scene if s.record_foxglove else None          # what the recordings draw
        # each frame's Foxglove messages built once, for the Foxglove server and the recordings
        self.foxglove_feed = None if scene is None else FoxgloveFeed(scene, s.foxglove_max_hz, self._foxglove_sinks)
        self.trials = TrialManager(self.registry, self.cfg_dict, self.record_dir / "trials",
                                   workers=s.batch_trial_workers, on_event=self.event, scene=self.scene)
        self.fluoro = FluoroFrames()
        self.configured_pose_loss_ms = cfg.safety.pose_loss_ms   # what a pose-source switch restores
        self.timeline = EventLog(s.events_max)
        self.timeline.add_listener(self._record_event)
        self.telemetry_events = TelemetryEvents(self.timeline, s.constraint_min_on_s, s.constraint_min_off_s)
        self.tune = TuneJobs(self)
        self.t_start = time.time()
        self.n_operator_ws = 0
        self.loop_was_alive = False
        self.restarting = False
        self.viser: Any = None
        self.foxglove: Any = None

    # -- events and recording --
    def event(self, kind: EventKind, message: str, data: dict | None = None) -> SessionEvent:
        """A server event on the session timeline (``server/events.py``), now."""
        ev = self.timeline.add(kind, message, t_unix_s=time.time(), data=data)
        log.info("event %s: %s", kind, message)
        return ev

    def _record_event(self, ev: SessionEvent) -> None:
        """Every timeline event into the live recording (``/events``); those the telemetry frames
        do not already put on Foxglove's ``/log`` (faults, the loop's own events) go there too."""
        rec = self.recorder
        if rec is None:
            return
        rec.write("/events", event_to_wire(ev), int(ev.t_unix_s * 1e9))
        if ev.source != "loop" and ev.kind not in ("fault", "fault_cleared"):
            rec.write_log(ev.t_unix_s, f"{ev.kind}: {ev.message}", f"emns.{ev.source}")

    def start_recording(self) -> None:
        """The live-session MCAP (``record_dir/live/session-….mcap``) when ``server.record_live``."""
        s = self.cfg.server
        if s.record_live:
            self.recorder = McapRecorder(self.record_dir / "live" / time.strftime("session-%Y%m%d-%H%M%S.mcap"),
                                         flush_interval_s=s.recording_flush_s,
                                         metadata={"kind": "live", "config": json.dumps(self.cfg_dict)},
                                         foxglove=self.scene, foxglove_shared=True,
                                         schemas={"/events": event_json_schema()})

    def record_command(self, source: str, command: dict, ack: dict) -> None:
        if self.recorder is not None:
            self.recorder.write("/commands", {"source": source, "command": command, "ack": ack})

    def on_frame_bytes(self, idx: int, wall_t: float, data: bytes) -> None:
        """Every frame the loop published (hub thread): the recording, the timeline's telemetry
        events (every frame, so an episode's bounds are the loop's periods), realtime trials."""
        if self.recorder is not None:
            self.recorder.write("/telemetry", data, int(wall_t * 1e9))
        if self.foxglove_feed is not None:
            self.foxglove_feed.offer(wall_t, data)
        with contextlib.suppress(ValueError):
            self.telemetry_events.feed(json.loads(data), wall_t)
        self.trials.on_frame_bytes(wall_t, data)

    def _foxglove_sinks(self) -> list:
        """Who takes the built Foxglove messages now: the Foxglove server, the live recording, a
        realtime trial's recording."""
        sinks = [] if self.foxglove is None else [self.foxglove.publish]
        if self.recorder is not None and self.scene is not None:
            sinks.append(self.recorder.write_foxglove_frame)
        trial = self.trials.foxglove_sink()
        if trial is not None:
            sinks.append(trial)
        return sinks

    def on_frame(self, frame: dict) -> None:
        self.trials.on_frame(frame, self._fetch_trial_result)

    def _fetch_trial_result(self) -> dict | None:
        return self.loop.call("trial_result").result(timeout=self.cfg.server.loop_call_timeout_s)

    def newest_loop_seq(self) -> int:
        """``seq`` of the newest frame the loop has published (read from its ring, not the hub,
        which may still be behind); -1 before the first frame."""
        ring = self.loop.ring
        got = ring.latest() if ring is not None else None
        if got is None:
            return -1
        try:
            return int(json.loads(got[2]).get("seq", -1))
        except (ValueError, TypeError, AttributeError):
            return -1

    # -- loop calls --
    async def call(self, op: str, payload: Any = None, timeout_s: float | None = None) -> dict:
        """One loop operation (504 when it does not answer in time, 409 when the loop is dead)."""
        return await self._reply(op, self.loop.call(op, payload), timeout_s)

    async def _reply(self, op: str, fut: Future, timeout_s: float | None = None) -> dict:
        """The loop's reply to a call already sent (504 / 409 as :meth:`call`); the timeout runs
        from the first await."""
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout_s or self.cfg.server.loop_call_timeout_s)
        except TimeoutError:
            raise HTTPException(504, f"the control loop did not answer {op!r} in time") from None
        except LoopDiedError as exc:
            raise HTTPException(409, f"{exc}; POST /api/reset restarts it") from None

    def submit_nowait(self, command: dict, source: str) -> Coroutine[Any, Any, dict]:
        """Send ``command`` to the loop now and return the awaitable of its ack (the same ack and
        errors as :meth:`submit`).  Commands sent this way reach the loop in call order (one
        FIFO pipe, one reader thread there), however many are in flight, so a caller can pipeline
        (``server/ws/operator.py``)."""
        fut = self.loop.call("submit", {"command": command, "source": source})

        async def ack() -> dict:
            res = await self._reply("submit", fut)
            self.record_command(source, command, res)
            return res

        return ack()

    async def submit(self, command: dict, source: str) -> dict:
        return await self.submit_nowait(command, source)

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

    # -- the loop process's life --
    async def restart_loop(self, why: str) -> None:
        """Start a fresh loop process (the realtime trial, if any, is lost); 500 if it fails.

        The operator's claim does not time out meanwhile: a start takes seconds on a loaded
        machine, and that is the server's silence, not the operator's."""
        self.trials.realtime_lost("the loop process died during the trial")
        aloop = asyncio.get_running_loop()
        self.restarting = True
        try:
            await aloop.run_in_executor(None, self.loop.restart)
        except LoopDiedError as exc:
            raise HTTPException(500, f"loop restart failed: {exc}") from None
        finally:
            self.restarting = False
            self.claims.refresh()
        self.hub.reset_ring()
        self.loop_was_alive = True
        self.event("loop_restarted", f"{why}; pid {self.loop.pid}")
        if self.claims.current is not None:
            await self.submit({"type": "claim", "owner": "operator"}, "server")
        await self._first_frame(self.cfg.server.loop_call_timeout_s)

    async def _first_frame(self, timeout_s: float) -> None:
        """Wait (≤ ``timeout_s``) until the new loop's first frame is in the hub, so that whoever
        restarted it reads the new loop's state, never the dead one's (``TelemetryHub.latest``)."""
        t_end = time.monotonic() + timeout_s
        while self.hub.latest is None and time.monotonic() < t_end:
            await asyncio.sleep(0.01)

    async def watch(self) -> None:
        """Claim timeout and loop-death watcher (every 0.2 s; runs for the app's lifetime)."""
        while True:
            await asyncio.sleep(0.2)
            try:
                expired = None if self.restarting else self.claims.expire()
                if expired is not None and self.loop.alive:
                    await self.release_operator(f"claim of {expired.name!r} timed out "
                                                f"({self.claims.claim_timeout_s} s without a message)")
                elif expired is not None:
                    self.event("release", f"claim of {expired.name!r} timed out")
                if self.loop_was_alive and not self.loop.alive and not self.restarting:   # not a restart's stop
                    self.loop_was_alive = False
                    self.event("loop_died", self.loop.death_reason or "loop process died")
                    self.trials.realtime_lost("the loop process died during the trial")
                    if self.cfg.server.loop_auto_restart:
                        with contextlib.suppress(HTTPException):
                            await self.restart_loop("automatic restart")
            except Exception:
                log.exception("watcher")
