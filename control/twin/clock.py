"""Backend clocks: simulated time for batch runs, the monotonic clock for real time."""

from __future__ import annotations

import time

from control.devices import Clock


class SimClock(Clock):
    """Simulated time (s): ``now()`` is the simulated time, ``sleep_until(t)`` just sets it
    (never backwards).  Batch runs with a SimClock go as fast as the computation allows."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t = float(t0_s)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t_s: float) -> None:
        if t_s > self._t:
            self._t = float(t_s)

    def advance(self, dt_s: float) -> None:
        """Advance by ``dt_s`` ≥ 0 (a stall in batch mode)."""
        if dt_s < 0.0:
            raise ValueError(f"cannot advance a clock backwards (dt_s = {dt_s})")
        self._t += float(dt_s)


class MonotonicClock(Clock):
    """Real time: seconds of ``time.monotonic()`` since construction.  ``sleep_until`` sleeps
    to ``spin_s`` before the deadline and then spins, for sub-millisecond accuracy."""

    def __init__(self, spin_s: float = 0.0015) -> None:
        self._t0 = time.monotonic()
        self._spin_s = float(spin_s)

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t_s: float) -> None:
        deadline = self._t0 + t_s
        remaining = deadline - time.monotonic()
        if remaining > self._spin_s:
            time.sleep(remaining - self._spin_s)
        while time.monotonic() < deadline:
            pass

    def advance(self, dt_s: float) -> None:
        """Block for ``dt_s`` of real time (a stall in real time)."""
        if dt_s < 0.0:
            raise ValueError(f"cannot advance a clock backwards (dt_s = {dt_s})")
        self.sleep_until(self.now() + dt_s)
