"""Named section timing of the control period (LeRobot ``CycleTimer`` style).

``with timer.section("read"): ...`` times one section; ``timer.end()`` closes the period and
keeps its row in a fixed window (a preallocated array: no allocation per period beyond the one
dict a frame keeps); ``summary()`` gives p50/p99/max per section over that window (µs).
"""

from __future__ import annotations

import time
from types import TracebackType

import numpy as np

_now = time.perf_counter


class CycleTimer:
    """Times the sections of one period; reuse one instance for every period."""

    __slots__ = ("_hist", "_n", "_name", "_t", "_t_start", "marks_us", "sections")

    def __init__(self, sections: tuple[str, ...], window: int = 6000) -> None:
        self.sections = sections
        self.marks_us: dict[str, float] = {}
        self._hist = np.zeros((window, len(sections)))
        self._n = 0
        self._name = ""
        self._t = 0.0
        self._t_start = 0.0

    def start(self) -> None:
        """Begin a period (a fresh ``marks_us``: the previous frame keeps its own)."""
        self.marks_us = {}
        self._t_start = _now()

    def section(self, name: str) -> CycleTimer:
        """Context manager timing the section ``name`` (one of ``sections``)."""
        self._name = name
        return self

    def __enter__(self) -> None:
        self._t = _now()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.marks_us[self._name] = (_now() - self._t) * 1e6

    @property
    def elapsed_us(self) -> float:
        """Time since ``start()`` (µs)."""
        return (_now() - self._t_start) * 1e6

    def end(self) -> float:
        """Close the period: store its row in the window; returns the sum of the sections (µs)."""
        m = self.marks_us
        row = self._hist[self._n % self._hist.shape[0]]
        for k, name in enumerate(self.sections):
            row[k] = m.get(name, 0.0)
        self._n += 1
        return sum(m.values())

    def summary(self) -> dict[str, dict[str, float]]:
        """p50/p99/max per section over the window (µs); empty before the first period."""
        n = min(self._n, self._hist.shape[0])
        if n == 0:
            return {}
        q = np.percentile(self._hist[:n], [50.0, 99.0, 100.0], axis=0)
        return {name: {"p50": round(float(q[0, k]), 1), "p99": round(float(q[1, k]), 1),
                       "max": round(float(q[2, k]), 1)} for k, name in enumerate(self.sections)}
