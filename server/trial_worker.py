"""Trial execution for the server: batch trials in worker processes, realtime trials in the loop.

Batch trials (``realtime: false``) run ``control.trials.run_trial`` on a fresh twin in a spawned
process (so they cannot steal the GIL from the server or touch the live loop); progress and the
result come back over a ``multiprocessing`` queue and are written to the registry (committed
before anything is acknowledged).  Realtime trials (``realtime: true``) are started in the loop
process (``rt.start_trial(TrialDriver(spec, out_dir))``); their progress is read from the
telemetry frames' ``trial`` field and the result fetched when the driver reports a terminal
status; the server records the trial's telemetry frames to its ``recording.mcap`` and writes
``metrics.json``, ``timeseries.csv`` and ``figure.png`` from the rows the loop hands back (never
in the loop thread).  A fault or e-stop during a realtime trial ends it as failed.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.registry import TERMINAL, TrialRegistry

log = logging.getLogger("emns.trials")


def _outputs_main(spec_dict: dict, columns: dict, metrics: dict, out_dir: str, q: Any) -> None:
    """Worker-process entry: write a realtime trial's outputs from its rows (packed as columns)."""
    try:
        from pathlib import Path

        from control.trials import TrialSpec, write_outputs
        from server.loop_process import columns_to_rows

        rows = columns_to_rows(columns)
        q.put((True, write_outputs(Path(out_dir), TrialSpec.model_validate(spec_dict), rows, metrics)))
    except Exception as exc:
        q.put((False, f"{type(exc).__name__}: {exc}"))


def _batch_main(spec_dict: dict, cfg_dict: dict, out_dir: str, q: Any, cancel: Any,
                parent_pid: int | None = None) -> None:
    """Worker-process entry: run one batch trial, report progress/result on ``q``."""
    _exit_with_parent(parent_pid)
    try:
        from control.config import config_from_dict, deep_merge
        from control.trials import TrialCancelled, TrialSpec, run_trial

        spec = TrialSpec.model_validate(spec_dict)
        cfg = config_from_dict(deep_merge(cfg_dict, spec.config_overlay()))
        last = [0.0, -1.0]

        def progress(frac: float) -> None:
            now = time.monotonic()
            if frac >= 1.0 or now - last[0] >= 0.2:
                last[0] = now
                q.put(("progress", float(frac)))

        try:
            result = run_trial(spec, out_dir=out_dir, progress=progress, cancel=cancel, cfg=cfg)
        except TrialCancelled:
            q.put(("cancelled", None))
            return
        q.put(("done", result))
    except Exception as exc:
        q.put(("failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}"))


def _exit_with_parent(parent_pid: int | None = None) -> None:
    """A batch worker must not outlive a killed server: exit when the parent process is gone.

    ``parent_pid`` is the server's pid taken when it spawned the worker: a server killed while
    the worker was still starting up (imports take seconds on a loaded machine) has already
    re-parented it, so ``os.getppid()`` read here would name the adopter and never change."""
    parent = os.getppid() if parent_pid is None else parent_pid
    if os.getppid() != parent:
        os._exit(3)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(3)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class TrialManager:
    """Queues batch trials onto worker processes and tracks the realtime trial."""

    def __init__(self, registry: TrialRegistry, cfg_dict: dict, trials_dir: Path, workers: int = 1,
                 on_event: Callable[[str, str, dict], None] | None = None, scene: Any = None) -> None:
        self.registry = registry
        self.scene = scene  # control.foxglove_messages.SceneStatic for the realtime recordings' Foxglove channels
        self.cfg_dict = cfg_dict
        self.trials_dir = Path(trials_dir)
        self._ctx = mp.get_context("spawn")
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._cancel: dict[str, Any] = {}
        self._procs: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._on_event = on_event or (lambda kind, msg, data: None)
        self._threads = [threading.Thread(target=self._worker, name=f"trial-worker-{k}", daemon=True)
                         for k in range(workers)]
        for t in self._threads:
            t.start()
        # realtime trial tracking
        self.realtime_id: str | None = None
        self._rt_after_seq = -1
        self._rt_last_progress = 0.0
        self._rt_recorder: Any = None
        self._rt_updates: queue.Queue = queue.Queue()
        threading.Thread(target=self._rt_updater, name="trial-rt-updates", daemon=True).start()

    def out_dir(self, tid: str) -> Path:
        return self.trials_dir / tid

    # -- batch --
    def submit_batch(self, tid: str) -> None:
        with self._lock:
            self._cancel[tid] = self._ctx.Event()
        self._queue.put(tid)

    def cancel(self, tid: str) -> bool:
        """Cancel a queued or running batch trial (True if it was ours to cancel)."""
        with self._lock:
            ev = self._cancel.get(tid)
        if ev is None:
            return False
        ev.set()
        rec = self.registry.get(tid)
        if rec is not None and rec["status"] == "queued":
            self.registry.finish(tid, "cancelled", error="cancelled before it started")
        return True

    def _worker(self) -> None:
        while True:
            tid = self._queue.get()
            if tid is None:
                return
            with self._lock:
                cancel = self._cancel.get(tid)
            rec = self.registry.get(tid)
            if rec is None or rec["status"] != "queued" or cancel is None:
                continue
            try:
                self._run_batch(tid, rec, cancel)
            except Exception as exc:
                log.exception("batch trial %s", tid)
                self.registry.finish(tid, "failed", error=f"{type(exc).__name__}: {exc}")
            finally:
                with self._lock:
                    self._cancel.pop(tid, None)
                    self._procs.pop(tid, None)

    def _run_batch(self, tid: str, rec: dict, cancel: Any) -> None:
        out_dir = self.out_dir(tid)
        out_dir.mkdir(parents=True, exist_ok=True)
        self.registry.set_out_dir(tid, out_dir)
        self.registry.start(tid)
        self._on_event("trial_started", tid, {"name": rec["name"], "realtime": False})
        q = self._ctx.Queue()
        proc = self._ctx.Process(target=_batch_main, name=f"emns-trial-{tid}", daemon=True,
                                 args=(rec["spec"], self.cfg_dict, str(out_dir), q, cancel, os.getpid()))
        from server.loop_setup import single_threaded_blas

        with single_threaded_blas():
            proc.start()
        with self._lock:
            self._procs[tid] = proc
        cancel_seen: float | None = None
        while True:
            try:
                kind, payload = q.get(timeout=0.2)
            except queue.Empty:
                if cancel.is_set() and cancel_seen is None:
                    cancel_seen = time.monotonic()
                if cancel_seen is not None and time.monotonic() - cancel_seen > 10.0:
                    proc.kill()
                    self.registry.finish(tid, "cancelled", error="cancelled (worker killed)")
                    break
                if not proc.is_alive() and q.empty():
                    proc.join(1.0)
                    self.registry.finish(tid, "failed", error=f"trial worker died (exit code {proc.exitcode})")
                    break
                continue
            if kind == "progress":
                self.registry.progress(tid, payload)
                continue
            if kind == "done":
                self.registry.finish(tid, "done", metrics=payload.get("metrics"), paths=payload.get("paths"))
            elif kind == "cancelled":
                self.registry.finish(tid, "cancelled", error="cancelled")
            else:
                self.registry.finish(tid, "failed", error=str(payload))
            break
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
        final = self.registry.get(tid)
        self._on_event("trial_finished", tid, {"status": final["status"] if final else "?"})

    # -- realtime --
    def realtime_started(self, tid: str, after_seq: int = -1) -> None:
        """Track realtime trial ``tid``, which the loop attached after publishing frame
        ``after_seq`` (or earlier): frames up to that one say nothing about its driver."""
        from control.recording import McapRecorder

        self._rt_recorder = McapRecorder(self.out_dir(tid) / "recording.mcap",
                                         metadata={"kind": "realtime_trial", "trial_id": tid}, foxglove=self.scene,
                                         foxglove_shared=True)
        self._rt_after_seq = after_seq
        self.realtime_id = tid
        self._rt_last_progress = 0.0

    def on_frame_bytes(self, wall_t: float, data: bytes) -> None:
        """Every telemetry frame (hub thread): recorded while a realtime trial runs."""
        rec = self._rt_recorder
        if rec is not None and self.realtime_id is not None:
            rec.write("/telemetry", data, int(wall_t * 1e9))

    def foxglove_sink(self) -> Any:
        """The realtime trial recording's ``write_foxglove_frame`` while one runs (the server's
        ``FoxgloveFeed`` builds the messages), else None."""
        rec = self._rt_recorder
        return rec.write_foxglove_frame if rec is not None and self.realtime_id is not None else None

    def _close_rt_recorder(self) -> str | None:
        rec, self._rt_recorder = self._rt_recorder, None
        if rec is None:
            return None
        rec.close()
        return str(rec.path)

    def on_frame(self, frame: dict, fetch_result: Callable[[], dict | None]) -> None:
        """Track the realtime trial from a telemetry frame (hub thread: never blocks).

        The driver's end shows as a frame without it (finished or cancelled: the loop drops the
        driver in the period it ends, after setting its final state) or with a terminal status (a
        fault or e-stop).  A frame published before the loop attached the driver has no driver
        either: the hub may hand it over after the trial started, so frames up to the start's
        ``after_seq`` are not taken as the end (they were, and the result was fetched from a driver
        still running).  The result is fetched after a real end, when the driver's state is final."""
        tid = self.realtime_id
        if tid is None:
            return
        tr = frame.get("trial")
        if tr is None and frame.get("seq", -1) <= self._rt_after_seq:
            return
        if tr is None or tr.get("status") in TERMINAL:
            self.realtime_id = None
            self._rt_updates.put(("finish", tid, fetch_result))
            return
        now = time.monotonic()
        if now - self._rt_last_progress >= 0.5:
            self._rt_last_progress = now
            self._rt_updates.put(("progress", tid, float(tr.get("progress") or 0.0)))

    def realtime_lost(self, why: str) -> None:
        tid, self.realtime_id = self.realtime_id, None
        if tid is not None:
            self._rt_updates.put(("fail", tid, why))

    def _rt_updater(self) -> None:
        while True:
            kind, tid, arg = self._rt_updates.get()
            try:
                if kind == "progress":
                    self.registry.progress(tid, arg)
                elif kind == "fail":
                    self._close_rt_recorder()
                    self.registry.finish(tid, "failed", error=arg)
                else:
                    res = None
                    recording = self._close_rt_recorder()
                    try:
                        res = arg()
                    except Exception as exc:
                        self.registry.finish(tid, "failed", error=f"could not fetch the trial result: {exc}")
                        continue
                    state = (res or {}).get("state")
                    result = (res or {}).get("result") or {}
                    if state == "done" and result:
                        try:
                            paths = self._write_rt_outputs(tid, res, result.get("metrics") or {})
                        except Exception as exc:
                            self.registry.finish(tid, "failed", error=f"could not write the outputs: {exc}")
                            continue
                        if recording is not None:
                            paths["recording"] = recording
                        self.registry.finish(tid, "done", metrics=result.get("metrics"), paths=paths)
                    elif state == "cancelled":
                        self.registry.finish(tid, "cancelled", error="cancelled")
                    else:
                        self.registry.finish(tid, "failed",
                                             error=(res or {}).get("error") or f"trial ended in state {state!r}")
                    self._on_event("trial_finished", tid, {"status": state})
            except Exception:
                log.exception("realtime trial update")

    def _write_rt_outputs(self, tid: str, res: dict, metrics: dict) -> dict[str, str]:
        """metrics.json, timeseries.csv, figure.png (and spec.json) of a realtime trial, written by
        a short-lived worker process: the figure's matplotlib state (fonts, caches, ~40 MB) stays
        out of the long-running server (the soak measured +35 % RSS when it was drawn here)."""
        columns = res.get("columns") or {}
        if not columns:
            return {}
        q = self._ctx.Queue()
        proc = self._ctx.Process(target=_outputs_main, name=f"emns-outputs-{tid}", daemon=True,
                                 args=(res["spec"], columns, metrics, str(self.out_dir(tid)), q))
        proc.start()
        try:
            ok, payload = q.get(timeout=120.0)
        except queue.Empty:
            ok, payload = False, "timed out writing the trial outputs"
        finally:
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
        if not ok:
            raise RuntimeError(payload)
        return payload

    def close(self) -> None:
        self._close_rt_recorder()
        for _ in self._threads:
            self._queue.put(None)
        with self._lock:
            evs = list(self._cancel.values())
            procs = list(self._procs.values())
        for ev in evs:
            ev.set()
        for p in procs:
            p.join(3.0)
            if p.is_alive():
                p.kill()
