"""Small timing helpers for benchmarks: repeated calls → percentile figures in µs; percentiles of
measured samples."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_calls(fn: Callable[[], object], n: int, warmup: int = 20) -> np.ndarray:
    """Wall-clock durations (µs) of ``n`` calls of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out[k] = (time.perf_counter_ns() - t0) * 1e-3
    return out


def summary_us(samples_us: np.ndarray, target_p99_us: float | None = None) -> dict:
    """Median, p99 and max of µs samples (and the target, if any, with whether it is met)."""
    s = np.asarray(samples_us, dtype=float)
    out = {
        "n": int(s.size),
        "median_us": round(float(np.median(s)), 2),
        "p99_us": round(float(np.percentile(s, 99)), 2),
        "max_us": round(float(s.max()), 2),
    }
    if target_p99_us is not None:
        out["target_p99_us"] = target_p99_us
        out["meets_target"] = bool(out["p99_us"] <= target_p99_us)
    return out


def pct(values: list[float] | np.ndarray, qs: tuple[float, ...] = (50, 99, 100)) -> dict[str, float | int]:
    """Percentiles of ``values`` (rounded to 1e-3, same unit) keyed p50/p95/p99/max, plus n."""
    a = np.asarray(values, dtype=float)
    out: dict[str, float | int] = {"n": int(a.size)}
    for q in qs:
        key = "max" if q == 100 else f"p{q:g}"
        out[key] = round(float(np.percentile(a, q)), 3) if a.size else float("nan")
    return out
