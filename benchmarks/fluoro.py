"""The fluoroscopy display's cost to the loop (``emns bench --only fluoro``).

A real ``emns serve`` with ``pose_source: fluoroscopy`` (``tests/harness.py``), measured in two
phases of ``duration_s`` each (20 s; 6 s with ``--quick``):

1. **before**: nobody watches the images (the exposure worker renders and reconstructs both
   views per exposure, as it must for the pose, and sends the exposure back with it);
2. **after**: a console client fetches every exposure as ``web/js/fluoro.js`` does
   (``GET /api/fluoro/frame?after=k`` back to back): the loop's command thread copies the two
   ROI images, the server encodes them as PNG.

From the server's live recording (every period): loop compute p50/p99/max, period error,
overruns and the ``track`` section (where the worker's exposure is taken); the client's frames/s and
the server's encode time; CPU of the server and the loop process.  Figures depend on the
machine's load (printed); nothing is asserted.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from benchmarks.server import CpuMeter, window_stats
from benchmarks.timing import pct
from tests.harness import Server, recorded_frames


def _watch(srv: Server, stop: threading.Event, out: dict[str, Any]) -> None:
    after, shown, enc = 0, 0, []
    while not stop.is_set():
        f = srv.get(f"/api/fluoro/frame?after={after}")
        if f.get("views") and f["index"] > after:
            after = f["index"]
            shown += 1
            enc.append(f["encode_ms"])
    out.update(frames=shown, encode_ms=enc)


def run(quick: bool = False, config_overlays: list | None = None, duration_s: float | None = None) -> dict[str, Any]:
    phase_s = duration_s or (6.0 if quick else 20.0)
    load = [round(x, 2) for x in os.getloadavg()]
    with tempfile.TemporaryDirectory(prefix="emns-bench-fluoro-") as tmp:
        srv = Server(Path(tmp), pose_source="fluoroscopy", fault_injection=False, claim_timeout_s=None,
                     log_level="warning", config_files=[Path(o) for o in config_overlays or []])
        try:
            time.sleep(1.5)                                   # start-up transient
            meter = CpuMeter({"server": srv.pid, "loop": srv.loop_pid()})
            t0 = time.time()
            time.sleep(phase_s)
            t1 = time.time()
            cpu_before = meter.fractions()
            meter.mark()
            stop, got = threading.Event(), {}
            th = threading.Thread(target=_watch, args=(srv, stop, got), daemon=True)
            th.start()
            time.sleep(phase_s)
            stop.set()
            th.join(5)
            t2 = time.time()
            cpu_after = meter.fractions()
            rate = srv.get("/api/config")["fluoroscopy"]["frame_rate_hz"]
            rec = srv.health().get("recording")
        finally:
            srv.stop()
        frames = recorded_frames(rec) if rec else []
    before, after = window_stats(frames, t0, t1), window_stats(frames, t1, t2)
    out = {"load_average": load, "phase_s": phase_s, "frame_rate_hz": rate,
           "before": {**before, "cpu_cores": cpu_before},
           "after": {**after, "cpu_cores": cpu_after, "frames_shown_per_s": round(got.get("frames", 0) / (t2 - t1), 2),
                     "encode_ms": pct(got.get("encode_ms", []))}}
    print(f"[fluoro] load average {load}; {phase_s:g} s per phase; exposures at {rate:g} frames/s", flush=True)
    for name in ("before", "after"):
        r = out[name]
        c, e, tr = r["compute_ms"], r["period_error_ms"], r["sections_us"].get("track", {})
        print(f"[fluoro] {name:6s}: compute p50/p99/max {c['p50']:.2f}/{c['p99']:.2f}/{c['max']:.2f} ms, "
              f"period error p99 {e['p99']:.2f} ms, overruns {r['overruns']}, track p50/p99 "
              f"{tr.get('p50', float('nan')):.0f}/{tr.get('p99', float('nan')):.0f} us, "
              f"cpu server/loop {r['cpu_cores']['server']}/{r['cpu_cores']['loop']}", flush=True)
    a = out["after"]
    print(f"[fluoro] viewer: {a['frames_shown_per_s']} frames/s shown; PNG encode (both views) p50/p99 "
          f"{a['encode_ms']['p50']:.2f}/{a['encode_ms']['p99']:.2f} ms", flush=True)
    return out
