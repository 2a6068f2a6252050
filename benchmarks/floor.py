"""The machine's floor: the period error of an empty 100 Hz loop, real-time scheduled like the
control loop, in its own process -- what this machine allows at best (on a shared VM the host's
vCPU scheduling dominates it)."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import numpy as np

from benchmarks.timing import pct

_FLOOR_CODE = r'''
import json, os, sys, time
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10)); sched = "SCHED_FIFO 10"
except (OSError, AttributeError):
    sched = "normal"
T, n = 0.01, int(float(sys.argv[1]) / 0.01)
t0 = time.monotonic(); late = []
for k in range(1, n + 1):
    d = t0 + k * T
    r = d - time.monotonic()
    if r > 0.0015:
        time.sleep(r - 0.0015)
    while time.monotonic() < d:
        pass
    late.append((time.monotonic() - d) * 1e3)
print(json.dumps({"scheduling": sched, "late_ms": late}))
'''


def floor_stats(late_ms: list[float] | np.ndarray) -> dict[str, Any]:
    """p50/p99/max (ms) of the lateness of each period start, and the fraction > 0.5 ms late."""
    late = np.asarray(late_ms, dtype=float)
    return {"period_error_ms": pct(late), "late_over_0p5ms_fraction": round(float((late > 0.5).mean()), 4)}


def timer_floor(seconds: float) -> dict[str, Any]:
    """Run the empty loop for ``seconds``; its scheduling and :func:`floor_stats`."""
    out = subprocess.run([sys.executable, "-c", _FLOOR_CODE, str(seconds)], capture_output=True, text=True,
                         timeout=seconds + 30, check=True)
    res = json.loads(out.stdout)
    return {"scheduling": res["scheduling"], **floor_stats(res["late_ms"])}
