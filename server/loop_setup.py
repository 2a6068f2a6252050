"""Process set-up of the loop process (docs/architecture.md §5): real-time scheduling, CPU
pinning and single-threaded BLAS/OpenCV, applied before the loop process starts any thread.

``realtime_setup`` asks for SCHED_FIFO (else nice −10), sets the GIL switch interval to 1 ms and
OpenCV to one thread, and pins the process to a spare CPU when there are at least three
(``pin_to_spare_cpu``).  ``single_threaded_blas`` is the environment a loop or batch-trial
worker is spawned with: the loop's matrices are tiny, and a BLAS thread pool on a loaded machine
turns a 4×4 ``expm`` from 0.2 ms into 10–20 ms (threads spinning for cores).
"""

from __future__ import annotations

import contextlib
import os
from typing import Any

BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def single_threaded_blas() -> Any:
    """Environment for spawning a child process whose numpy/scipy use one BLAS thread
    (variables already set by the user are kept)."""
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARS}
    for k in BLAS_THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def pin_to_spare_cpu(min_cpus: int = 3) -> str:
    """Pin the calling (loop) process to the last CPU it may use when it may use at least
    ``min_cpus`` (one for the loop, the rest for the server and everything else); returns a
    note for the scheduling report ("" when not pinned: on 2 cores the loop is better off free
    to run on whichever core is idle, above the rest by its priority)."""
    if not hasattr(os, "sched_getaffinity"):
        return ""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < min_cpus:
        return ""
    try:
        os.sched_setaffinity(0, {cpus[-1]})
    except OSError as exc:
        return f", not pinned ({exc})"
    return f", pinned to CPU {cpus[-1]}"


def realtime_setup(priority: str, rt_priority: int) -> str:
    """Scheduling for the calling (loop) process; returns what was applied.  Threads started
    afterwards inherit it (Linux)."""
    import sys

    sys.setswitchinterval(0.001)
    with contextlib.suppress(ImportError):
        import cv2

        cv2.setNumThreads(1)
    pinned = pin_to_spare_cpu()
    if priority == "normal":
        return "normal" + pinned
    why = "asked for"
    if priority == "realtime":
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            return f"SCHED_FIFO {rt_priority}{pinned}"
        except (OSError, AttributeError) as exc:
            why = f"SCHED_FIFO refused: {exc}"
    try:
        os.nice(-10)
        return f"nice -10 ({why}){pinned}"
    except OSError as exc:
        return f"normal ({why}; nice refused: {exc}){pinned}"
