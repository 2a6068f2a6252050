"""Runners of ``Runtime.step``: real time on the monotonic clock, batch on the simulated clock.

The real-time runner keeps Python's garbage collector out of the period: at start-up it
collects and freezes everything built so far (``gc.freeze``: the runtime, models, caches are
never scanned again), disables automatic collection, and runs a young-generation collection
only in slack time — after a period's work, when the next deadline is at least
``gc_slack_s`` away — every ``gc_every`` periods (a full one every ``gc_full_every``).  The work a
period leaves for after its frame (``Runtime.slack_work``: the 20 Hz torque headroom, 36 LPs, and
in real time the actuation model's re-expansion at the pose) runs there too; without the slack
the next ``step`` does the headroom first.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from control.runtime import Runtime
    from control.telemetry import TelemetryFrame


class RealTimeRunner:
    """Runs ``runtime.step`` every period on the runtime's (monotonic) clock.

    Deadlines are ``t0 + k T`` (no drift); a period that ends after the next deadline counts as
    an overrun and missed periods are skipped (never burst to catch up).  ``stats()`` gives
    period-error and compute-time percentiles over a sliding window, and per-section times.
    """

    def __init__(self, runtime: Runtime, on_frame: Callable[[TelemetryFrame], None] | None = None,
                 window: int = 6000, manage_gc: bool = True, gc_every: int = 20, gc_full_every: int = 6000,
                 gc_slack_s: float = 0.004) -> None:
        self.rt = runtime
        self.on_frame = on_frame
        self.period_errors_ms: deque[float] = deque(maxlen=window)
        self.compute_ms: deque[float] = deque(maxlen=window)
        self.periods = 0
        self.skipped = 0
        self.manage_gc = manage_gc
        self.gc_every = gc_every
        self.gc_full_every = gc_full_every
        self.gc_slack_s = gc_slack_s
        self.gc_runs = 0
        self.gc_max_ms = 0.0

    def run(self, stop: threading.Event, max_periods: int | None = None) -> None:
        rt, clock, T = self.rt, self.rt.clock, self.rt.period_s
        was_enabled = gc.isenabled()
        if self.manage_gc:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            self._run(rt, clock, T, stop, max_periods)
        finally:
            if self.manage_gc:
                gc.unfreeze()
                if was_enabled:
                    gc.enable()

    def _run(self, rt: Runtime, clock, T: float, stop: threading.Event, max_periods: int | None) -> None:
        # ticks on the clock's k T grid: the cameras' trigger (control.twin.delays.trigger_phase_s) is on it
        t0 = math.ceil(clock.now() / T) * T
        k = 0
        while not stop.is_set() and (max_periods is None or self.periods < max_periods):
            deadline = t0 + k * T
            clock.sleep_until(deadline)
            start = clock.now()
            frame = rt.step(start - deadline)
            end = clock.now()
            self.periods += 1
            self.period_errors_ms.append((start - deadline) * 1e3)
            self.compute_ms.append((end - start) * 1e3)
            k += 1
            if end > t0 + k * T:
                rt.note_overrun()
                k_next = math.ceil((end - t0) / T)
                self.skipped += k_next - k
                k = k_next
            if self.on_frame is not None:
                self.on_frame(frame)
            if t0 + k * T - clock.now() >= self.gc_slack_s:
                rt.slack_work(refresh_model=True)   # else the next step does it first (in its compute)
            if self.manage_gc and self.periods % self.gc_every == 0:
                self._collect_in_slack(clock.now(), t0 + k * T)

    def _collect_in_slack(self, now: float, next_deadline: float) -> None:
        if next_deadline - now < self.gc_slack_s:
            return  # no slack this period: try again at the next turn
        w0 = time.perf_counter()
        gc.collect(2 if self.periods % self.gc_full_every == 0 else 0)
        self.gc_runs += 1
        self.gc_max_ms = max(self.gc_max_ms, (time.perf_counter() - w0) * 1e3)

    def stats(self) -> dict:
        out = loop_stats(self.period_errors_ms, self.compute_ms, self.rt.overruns, self.periods, self.skipped)
        out["sections_us"] = self.rt.timer.summary()
        out["gc"] = {"managed": self.manage_gc, "collections": self.gc_runs, "max_ms": round(self.gc_max_ms, 3)}
        # ``pose_worker``: "cameras" | "fluoroscopy" (a worker process answers the exposures) or None
        pose_stats = getattr(self.rt.backend.pose, "stats", None)
        out["pose_source"] = {"pose_worker": None, **(pose_stats() if pose_stats is not None else {})}
        return out


class BatchRunner:
    """Runs the same step on the simulated clock: period k at exactly k T, as fast as possible."""

    def __init__(self, runtime: Runtime) -> None:
        self.rt = runtime
        self.compute_ms: list[float] = []

    def run(self, n_periods: int, on_frame: Callable[[TelemetryFrame], None] | None = None,
            progress: Callable[[float], None] | None = None, cancel: threading.Event | None = None) -> None:
        rt, clock, T = self.rt, self.rt.clock, self.rt.period_s
        t0 = clock.now()
        every = max(1, n_periods // 100)
        perf = time.perf_counter
        for k in range(n_periods):
            if cancel is not None and cancel.is_set():
                break
            clock.sleep_until(t0 + k * T)
            w0 = perf()
            frame = rt.step()
            rt.slack_work()   # the headroom the period left: in its compute time, as in one period
            self.compute_ms.append((perf() - w0) * 1e3)
            if on_frame is not None:
                on_frame(frame)
            if progress is not None and (k % every == 0 or k == n_periods - 1):
                progress((k + 1) / n_periods)

    def stats(self) -> dict:
        out = loop_stats([0.0] * len(self.compute_ms), self.compute_ms, self.rt.overruns, len(self.compute_ms), 0)
        out["sections_us"] = self.rt.timer.summary()
        return out


def loop_stats(period_errors_ms, compute_ms, overruns: int, periods: int, skipped: int) -> dict:
    """Period error and compute time percentiles (ms) of a run."""
    def pct(samples) -> dict[str, float]:
        # one partition per window (the loop process pushes these at 2 Hz from the loop thread)
        a = np.fromiter(samples, dtype=float, count=len(samples))
        if not a.size:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        q = np.percentile(a, (50.0, 99.0, 100.0))
        return {"p50": round(float(q[0]), 4), "p99": round(float(q[1]), 4), "max": round(float(q[2]), 4)}

    return {
        "periods": periods,
        "overruns": overruns,
        "skipped_periods": skipped,
        "period_error_ms": pct(period_errors_ms),
        "compute_ms": pct(compute_ms),
    }


__all__ = ["BatchRunner", "RealTimeRunner", "loop_stats"]
