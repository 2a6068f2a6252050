"""The control loop in its own process (docs/architecture.md §5), and the server's handle on it.

Process structure: the server process (uvicorn, WebSockets, viser, recorder, registry) starts
one loop process (``multiprocessing`` spawn context) that builds
``control.runtime.build_runtime(cfg, realtime=True)`` and runs ``RealTimeRunner`` in its main
thread.  Exchanges:

- **Commands** go over a one-way pipe (server → loop) as ``(req_id, op, payload)`` and their
  replies come back over a second pipe (loop → server) as ``(req_id, result)``.  On the server
  side a sender thread with a bounded queue and a reader thread resolve ``Future`` objects, so
  no server code ever blocks on the loop (callers wait on the future with a timeout).  In the
  loop process ``submit`` runs on the pipe thread (``rt.submit`` is thread-safe); trial and
  fault-knob operations are queued and run in the loop thread between two steps.
- **Telemetry** comes back through :class:`~server.frame_ring.FrameRing`, a ``multiprocessing.shared_memory``
  ring of fixed-size slots, each guarded by a seqlock (version odd while being written).  The
  writer (the loop) never waits for a reader and overwrites the oldest slot, so nothing can
  back up; readers take the newest frame (newest wins) or, when they keep up, every frame
  since their last read (the recorder does).
- **Stats** (``RealTimeRunner.stats``: timing percentiles, sections, the pose source) are pushed
  by the loop every ``STATS_PERIOD_S`` on the reply pipe under ``STATS_REQ_ID`` (computed in
  the loop thread after a period's frame, like any queued operation); the server keeps the
  newest with its arrival time, so ``/api/health`` never waits on a busy loop and says how old
  its figures are (``LoopProcess.latest_stats``).
- **Fault injection** (``server.allow_fault_injection``): the ``fault_knobs`` operation sets the
  twin's knobs and :data:`REPLY_DELAY_KNOB`, which holds every reply back by a fixed latency
  (a slow round trip, docs/architecture.md §7.3; ``tests/server/test_operator_flow.py``).

The loop process asks for real-time scheduling (``server.loop_priority``: SCHED_FIFO, else
nice −10) before it starts any thread, so all its threads (loop, command pipe, replies) run
above the web server and other load and no lower-priority thread can hold the GIL the loop
waits for; OpenCV runs single-threaded in it and the GIL switch interval is 1 ms.  With at
least three usable CPUs the loop process is pinned to the last one (``server.loop_setup``).
The real-time runner keeps the garbage collector out of the period (``control.runners``:
``gc.freeze`` after start-up, collections only in slack time).
The loop process (and every batch-trial worker) starts with single-threaded BLAS
(``server.loop_setup.single_threaded_blas``).

If the loop process dies, the pipes hit EOF, every pending call fails with "loop process
died", ``LoopProcess.alive`` turns false, and the server reports it; the twin lives in the
loop process and dies with it (its currents are gone with it; on hardware the amplifier
firmware watchdog ramps the coils to zero when commands stop, docs/architecture.md §3/§6).  The loop
process exits when the server dies (its command pipe hits EOF); ``rt.close()`` zeroes currents.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import math
import multiprocessing as mp
import os
import queue
import threading
import time
import traceback
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

from server.frame_ring import FrameRing
from server.loop_setup import realtime_setup, single_threaded_blas

if TYPE_CHECKING:
    from control.telemetry import TelemetryFrame

log = logging.getLogger("emns.loop")

STATS_REQ_ID = -1
"""Request id of the loop's unsolicited stats messages on the reply pipe (requests count from 1)."""
STATS_PERIOD_S = 0.5
"""How often the loop pushes its stats (s): 2 Hz."""

REPLY_DELAY_KNOB = "reply_delay_ms"
"""Fault knob of the loop process itself (``POST /api/debug/fault_knobs``, with the twin's):
every reply to the server leaves the loop this long (ms, 0..5000) after it was made, the
command already applied -- a slow round trip as on a starved server, without slowing the loop.
``clear`` sets it back to 0."""
REPLY_DELAY_MAX_MS = 5000.0


def reply_delay_error(delay_ms: object) -> str | None:
    """Why ``delay_ms`` is not a value of :data:`REPLY_DELAY_KNOB` (None if it is, or is absent)."""
    if delay_ms is None:
        return None
    if (isinstance(delay_ms, bool) or not isinstance(delay_ms, int | float) or not math.isfinite(delay_ms)
            or not 0.0 <= delay_ms <= REPLY_DELAY_MAX_MS):
        return f"fault knob {REPLY_DELAY_KNOB} must be a number of ms in 0..{REPLY_DELAY_MAX_MS:.0f}, not {delay_ms!r}"
    return None


class LoopDiedError(RuntimeError):
    """The loop process is not running (died or not started)."""


def _finite(obj: Any) -> Any:
    """JSON-able copy with non-finite floats replaced by None (strict JSON for every client)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _finite(obj.tolist())
    return obj


# --- the loop process --------------------------------------------------------------------------


def fault_knobs_of(rt: Any) -> Any:
    """The twin's FaultKnobs object reachable from a runtime (None if the backend has none)."""
    for path in ("fault_knobs", "faults", "backend.twin.faults", "backend.twin.fault_knobs", "twin.faults",
                 "backend.faults",
                 "devices.faults"):
        obj = rt
        for part in path.split("."):
            obj = getattr(obj, part, None)
            if obj is None:
                break
        if obj is not None and hasattr(obj, "set") and hasattr(obj, "clear"):
            return obj
    return None


def rows_to_columns(rows: list[dict]) -> dict[str, list]:
    """Per-period rows (same keys) as columns: far cheaper to pickle than a list of dicts."""
    keys = list(rows[0]) if rows else []
    return {k: [r.get(k) for r in rows] for k in keys}


def columns_to_rows(cols: dict[str, list]) -> list[dict]:
    keys = list(cols)
    return [dict(zip(keys, vals, strict=True)) for vals in zip(*cols.values(), strict=True)]


def trial_result(d: Any) -> dict:
    """The reply to ``trial_result``: the last trial driver's state, result, spec and (when done)
    its rows as columns."""
    if d is None:
        return {"ok": False, "error": "no trial has run in this loop"}
    done = d.state == "done"
    return {"ok": True, "error": d.error, "state": d.state, "result": _finite(d.result),
            "spec": d.spec.model_dump(mode="json"), "columns": rows_to_columns(list(d.rows)) if done else None}


def _loop_main(cfg_dict: dict, ring_name: str, req_conn: Any, rep_conn: Any, seed: int,
               allow_fault_injection: bool) -> None:
    """Entry point of the loop process (spawned)."""
    scfg = cfg_dict.get("server") or {}
    scheduling = realtime_setup(scfg.get("loop_priority", "realtime"), int(scfg.get("loop_rt_priority", 10)))
    # imported here, not on the first trial: an import inside the loop thread stalls the loop
    from control.commands import GainsCommand, RevertGainsCommand
    from control.config import config_from_dict
    from control.fluoroscopy.display import display_frame
    from control.runners import RealTimeRunner
    from control.runtime import build_runtime
    from control.sysid.live import start_identification
    from control.sysid.multisine import SysidConfig
    from control.telemetry import encode_frame
    from control.trials import TrialDriver, TrialSpec

    replies: queue.SimpleQueue = queue.SimpleQueue()      # (monotonic time queued, (req_id, result)) or None
    reply_delay_s = [0.0]                                 # the REPLY_DELAY_KNOB fault knob

    def reply(item: tuple[int, dict] | None) -> None:
        replies.put(None if item is None else (time.monotonic(), item))

    def reply_sender() -> None:
        while True:
            got = replies.get()
            if got is None:
                return
            t_queued, item = got
            wait_s = t_queued + reply_delay_s[0] - time.monotonic()
            if wait_s > 0.0:
                time.sleep(wait_s)      # each reply that long after it was made: a latency, not a rate limit
            try:
                rep_conn.send(item)
            except (OSError, EOFError, BrokenPipeError):
                return

    threading.Thread(target=reply_sender, name="loop-replies", daemon=True).start()
    ring = FrameRing.attach(ring_name)
    ring.set_pid(os.getpid())
    try:
        cfg = config_from_dict(cfg_dict)
        rt = build_runtime(cfg, seed=seed, realtime=True)
    except Exception as exc:
        reply((0, {"ok": False, "error": f"runtime start failed: {exc}",
                         "traceback": traceback.format_exc()}))
        time.sleep(0.5)
        raise
    stop = threading.Event()
    pending: queue.SimpleQueue = queue.SimpleQueue()

    driver_box: list[Any] = [None]
    ident_box: list[Any] = [None]

    def loop_op(op: str, payload: Any) -> dict:
        if op in ("start_trial", "start_identify") and rt.trial is not None:
            return {"ok": False, "error": "a trial or identification is running in the loop: wait for it to end"}
        if op == "start_identify":
            # the server checked the seat token of an operator who owns the loop (docs/architecture.md §7.3)
            ident_box[0] = start_identification(rt, SysidConfig.model_validate(payload["sysid"]))
            return {"ok": True, "error": None, "hold_deg": ident_box[0].snapshot()["hold_deg"]}
        if op == "start_trial":
            # No out_dir: the outputs (CSV, figure) are written by the server from the rows
            # (``trial_result``), never in the loop thread (a figure takes ~1 s to render).
            driver = TrialDriver(TrialSpec.model_validate(payload["spec"]), None)
            rt.start_trial(driver)
            driver_box[0] = driver
            return {"ok": True, "error": None}
        if op == "cancel_trial":
            rt.cancel_trial()
            return {"ok": True, "error": None}
        if op == "fault_knobs":
            if not allow_fault_injection:
                return {"ok": False, "error": "fault injection is disabled (server.allow_fault_injection)"}
            twin_set = dict(payload.get("set", {}))
            delay_ms = twin_set.pop(REPLY_DELAY_KNOB, None)
            err = reply_delay_error(delay_ms)
            if err is not None:
                return {"ok": False, "error": err}
            knobs = fault_knobs_of(rt)
            if knobs is None and (twin_set or delay_ms is None):
                return {"ok": False, "error": "this backend has no fault knobs"}
            if knobs is not None:
                if payload.get("clear"):
                    knobs.clear()
                knobs.set(**twin_set)           # ValueError (nothing set) for an unknown knob
            if payload.get("clear"):
                reply_delay_s[0] = 0.0
            if delay_ms is not None:
                reply_delay_s[0] = float(delay_ms) * 1e-3
            return {"ok": True, "error": None}
        return {"ok": False, "error": f"unknown loop operation {op!r}"}

    next_stats = [time.monotonic()]

    def publish_stats() -> None:
        now = time.monotonic()
        if now >= next_stats[0]:
            next_stats[0] = now + STATS_PERIOD_S
            reply((STATS_REQ_ID, {**_finite(runner.stats()), "scheduling": scheduling}))

    def on_frame(frame: TelemetryFrame) -> None:
        d = rt.trial
        if d is not None and frame.state in ("fault", "estop"):
            # a fault or e-stop zeroes the currents: the trial's data would be meaningless
            faults = "; ".join(f"{f.code}: {f.message}" for f in frame.faults)
            d.fail(f"the system went to {frame.state} during the trial ({faults or 'e-stop'})")
            rt.end_trial()
            frame = dataclasses.replace(frame, trial=d.status())
        ring.write(encode_frame(frame))
        publish_stats()
        while True:
            try:
                req_id, op, payload = pending.get_nowait()
            except queue.Empty:
                break
            try:
                res = loop_op(op, payload)
            except Exception as exc:
                res = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            reply((req_id, res))

    def pipe_reader() -> None:
        while not stop.is_set():
            try:
                req_id, op, payload = req_conn.recv()
            except (EOFError, OSError):
                stop.set()          # the server is gone: stop the loop (rt.close zeroes currents)
                return
            if op == "submit":
                try:
                    res = rt.submit(payload["command"], source=payload["source"])
                except Exception as exc:
                    res = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "seq": None}
                reply((req_id, res))
            elif op == "ping":
                reply((req_id, {"ok": True, "error": None, "pid": os.getpid()}))
            elif op == "identify_result":
                d = ident_box[0]
                reply((req_id, {"ok": False, "error": "no identification has run in this loop"} if d is None
                             else {"ok": True, "error": None, **d.snapshot()}))
            elif op in ("gains", "revert_gains"):
                # a confirmed proposal only (server/tune_jobs.py); queued, applied between two periods
                try:
                    cmd = GainsCommand.model_validate(payload) if op == "gains" else RevertGainsCommand()
                    res = rt.submit(cmd, source="server")
                except Exception as exc:
                    res = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "seq": None}
                reply((req_id, res))
            elif op == "gains_state":
                bank = rt.controllers
                prev = bank.previous_gains
                reply((req_id, {"ok": True, "error": None, "in_effect": bank.gains.as_dict(),
                                      "previous": None if prev is None else prev.as_dict()}))
            elif op == "trial_result":
                # here, not in the loop thread: packing thousands of rows is Python work that yields
                # the GIL to the loop (1 ms switch interval); one big pickle of dicts would not
                reply((req_id, trial_result(driver_box[0])))
            elif op == "fluoro_frame":
                # here, not in the loop thread: the newest exposure's two ROI images, copied as bytes
                # (the server encodes them; server/routes/fluoro.py)
                try:
                    res = display_frame(rt.backend.pose, int((payload or {}).get("after", 0)))
                except Exception as exc:
                    res = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                reply((req_id, res))
            elif op == "stop":
                reply((req_id, {"ok": True, "error": None}))
                stop.set()
            else:
                pending.put((req_id, op, payload))

    runner = RealTimeRunner(rt, on_frame=on_frame)
    threading.Thread(target=pipe_reader, name="loop-commands", daemon=True).start()
    reply((0, {"ok": True, "error": None, "pid": os.getpid()}))     # ready
    try:
        runner.run(stop)
    finally:
        try:
            rt.close()
        finally:
            reply(None)
            ring.close()


class LoopProcess:
    """Server-side handle on the loop process: start/stop/restart, non-blocking calls."""

    def __init__(self, cfg_dict: dict, seed: int = 0, allow_fault_injection: bool = False,
                 start_timeout_s: float = 60.0) -> None:
        self._cfg_dict = cfg_dict
        self._seed = seed
        self._allow_faults = allow_fault_injection
        self._start_timeout_s = start_timeout_s
        self._ctx = mp.get_context("spawn")
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._pending: dict[int, Future] = {}
        self.proc: Any = None
        self.ring: FrameRing | None = None
        self.starts = 0
        self.death_reason: str | None = None
        self._send_q: queue.Queue | None = None
        self._stopping = False
        self._stats: tuple[float, dict] | None = None     # (monotonic arrival, stats) pushed by the loop

    # -- lifecycle --
    def start(self) -> None:
        """Spawn the loop process and wait (≤ start_timeout_s) until its runtime is built."""
        ring = FrameRing.create()
        req_r, req_w = self._ctx.Pipe(duplex=False)
        rep_r, rep_w = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(target=_loop_main, name="emns-loop", daemon=True,
                                 args=(self._cfg_dict, ring.name, req_r, rep_w, self._seed, self._allow_faults))
        with single_threaded_blas():
            proc.start()
        req_r.close()
        rep_w.close()
        if not rep_r.poll(self._start_timeout_s):
            proc.kill()
            ring.close()
            raise LoopDiedError(f"loop process did not start within {self._start_timeout_s} s")
        try:
            _, ready = rep_r.recv()
        except EOFError:
            proc.join(1.0)
            ring.close()
            raise LoopDiedError(f"loop process exited during start-up (exit code {proc.exitcode})") from None
        if not ready.get("ok"):
            proc.join(2.0)
            ring.close()
            raise LoopDiedError(ready.get("error") or "loop process failed to start")
        old_ring = self.ring
        self.proc, self.ring = proc, ring
        self._stopping = False
        self.death_reason = None
        self._stats = None
        self.starts += 1
        send_q: queue.Queue = queue.Queue(maxsize=256)
        self._send_q = send_q
        threading.Thread(target=self._sender, args=(req_w, send_q), name="loop-send", daemon=True).start()
        threading.Thread(target=self._reader, args=(rep_r, proc), name="loop-recv", daemon=True).start()
        if old_ring is not None:
            old_ring.close()

    def _sender(self, conn: Any, q: queue.Queue) -> None:
        while True:
            item = q.get()
            if item is None:
                conn.close()
                return
            try:
                conn.send(item)
            except (OSError, BrokenPipeError, EOFError):
                self._fail_pending("loop process died")
                return

    def _reader(self, conn: Any, proc: Any) -> None:
        while True:
            try:
                req_id, res = conn.recv()
            except (EOFError, OSError):
                break
            if req_id == STATS_REQ_ID:
                if proc is self.proc:
                    self._stats = (time.monotonic(), res)
                continue
            with self._lock:
                fut = self._pending.pop(req_id, None)
            if fut is not None and not fut.done():
                fut.set_result(res)
        proc.join(2.0)
        if proc is self.proc and not self._stopping:
            if self.death_reason is None:
                self.death_reason = f"loop process died (exit code {proc.exitcode})"
            log.error(self.death_reason)
        self._fail_pending("loop process died")

    def _fail_pending(self, why: str) -> None:
        with self._lock:
            futs, self._pending = list(self._pending.values()), {}
        for f in futs:
            if not f.done():
                f.set_exception(LoopDiedError(why))

    @property
    def alive(self) -> bool:
        proc = self.proc
        if proc is None:
            return False
        if not proc.is_alive():
            # noted here too, not only by the reader thread: whoever sees the death first names it
            if self.death_reason is None and not self._stopping:
                self.death_reason = f"loop process died (exit code {proc.exitcode})"
            return False
        return self.death_reason is None

    def latest_stats(self) -> tuple[dict, float] | None:
        """The newest stats the loop pushed and their age (s), or None before the first push
        (never blocks: the loop pushes them every ``STATS_PERIOD_S``)."""
        got = self._stats
        return None if got is None else (got[1], time.monotonic() - got[0])

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def call(self, op: str, payload: Any = None) -> Future:
        """Send one request; the future resolves to the loop's reply dict (or LoopDiedError)."""
        fut: Future = Future()
        if not self.alive or self._send_q is None:
            fut.set_exception(LoopDiedError(self.death_reason or "loop process is not running"))
            return fut
        req_id = next(self._ids)
        with self._lock:
            self._pending[req_id] = fut
        try:
            self._send_q.put_nowait((req_id, op, payload))
        except queue.Full:
            with self._lock:
                self._pending.pop(req_id, None)
            fut.set_exception(LoopDiedError("loop process is not taking commands (queue full)"))
        return fut

    def submit(self, command: dict, source: str) -> Future:
        return self.call("submit", {"command": command, "source": source})

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the loop to stop (it zeroes the currents in rt.close), kill it if it does not."""
        proc = self.proc
        if proc is None:
            return
        self._stopping = True
        if proc.is_alive():
            with contextlib.suppress(Exception):
                self.call("stop").result(timeout=min(timeout_s, 2.0))
            proc.join(timeout_s)
            if proc.is_alive():
                proc.kill()
                proc.join(2.0)
        if self._send_q is not None:
            self._send_q.put(None)
        self._fail_pending("loop process stopped")

    def restart(self) -> None:
        self.stop()
        self.start()

    def kill_for_test(self) -> None:
        """SIGKILL the loop process (tests of the loop-death path)."""
        if self.proc is not None:
            self.proc.kill()

    def close(self) -> None:
        self.stop()
        if self.ring is not None:
            self.ring.close()
            self.ring = None
