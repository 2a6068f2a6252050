"""Runtime benchmark (``emns bench --only runtime``), each figure printed beside its target and the
machine's floor (issue 13):

- **compute** per control period on the batch twin, without and with image tracking (the in-loop
  camera path: render + track the area of interest at the tick), per section;
- **real time** on the monotonic clock in this process (normal scheduling; ``emns bench --only
  server`` measures the SCHED_FIFO loop process of ``emns serve``), with ``twin_pose`` and with
  images (the live path: the cameras and the tracker in the camera worker process,
  ``control/camera_worker.py``): compute, period error beside the empty loop's floor
  (``benchmarks.floor``), per section, and for images the pose age when the loop first takes a
  frame beside the configured camera latency;
- **batch speed**: ``run_trial`` as ``emns trial run`` does it (fresh twin, MCAP recording and
  outputs), wall time including start-up, as a multiple of real time, and the process's CPU
  time beside it (on a loaded machine the wall time is the machine's share, the CPU time the
  trial's own cost).

The compute figures include the twin's own physics (and rendering, in batch) inside the device
calls, which a hardware backend would not spend in the loop; ``sections_without_device_io_ms``
leaves them out.  Figures depend on the machine's load (reported).
"""

from __future__ import annotations

import os
import resource
import tempfile
import threading
import time
from typing import Any

import numpy as np

from benchmarks.floor import timer_floor
from control.config import config_from_dict, deep_merge, load_config_dict

TARGETS = {
    "compute_p99_ms": {"twin_pose": 1.0, "images": 2.0},
    "period_error_p99_ms": 0.5,
    "trial_speed_x_realtime": {"twin_pose": 100.0, "images": 5.0},
}


def _runtime(overlays: list | None, pose_source: str, realtime: bool):
    from control.runtime import build_runtime
    from control.trials import TrialDriver, TrialSpec

    cfg = config_from_dict(deep_merge(load_config_dict(overlays), {"loop": {"pose_source": pose_source}}))
    rt = build_runtime(cfg, seed=0, realtime=realtime, preset="water")
    rt.backend.twin.place_tip(np.array([0.0, 0.0, 0.30]))
    # a ±3° α sine at 0.75 Hz on the attitude controller, run as a trial (rows kept, as live trials do)
    rt.start_trial(TrialDriver(TrialSpec(name="bench", controller="attitude", duration_s=3600.0,
                                         reference={"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 0.75})))
    return rt


def _pct(a: list[float]) -> dict:
    x = np.asarray(a, dtype=float)
    if not x.size:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"p50": round(float(np.percentile(x, 50)), 4), "p99": round(float(np.percentile(x, 99)), 4),
            "max": round(float(x.max()), 4), "n": int(x.size)}


def _compute(overlays, pose_source: str, n: int) -> dict:
    rt = _runtime(overlays, pose_source, realtime=False)
    total, loop_only = [], []
    for k in range(n):
        rt.clock.sleep_until(k * rt.period_s)
        t0 = time.perf_counter()
        frame = rt.step()
        total.append((time.perf_counter() - t0) * 1e3)
        # the loop's own sections, without the twin's physics/rendering inside the device calls
        loop_only.append(sum(v for s, v in frame.timing.sections_us.items() if s not in ("read", "write")) * 1e-3)
    rt.close()
    return {"step_ms": _pct(total[20:]), "sections_without_device_io_ms": _pct(loop_only[20:]),
            "sections_us": rt.timer.summary()}


def _realtime(overlays, pose_source: str, seconds: float) -> dict:
    """The real-time runner for ``seconds`` (images: the camera worker, as in ``emns serve``)."""
    from control.runners import RealTimeRunner

    rt = _runtime(overlays, pose_source, realtime=True)
    ages_ms: list[float] = []
    last = [None]

    def on_frame(frame) -> None:
        m = rt.pose.last_valid
        if m is not None and m.t_capture_s != last[0]:
            if last[0] is not None:
                ages_ms.append((frame.t_s - m.t_capture_s) * 1e3)   # age when the loop first takes it
            last[0] = m.t_capture_s

    runner = RealTimeRunner(rt, on_frame=on_frame)
    stop = threading.Event()
    timer = threading.Timer(seconds, stop.set)
    timer.start()
    try:
        runner.run(stop)
    finally:
        timer.cancel()
        latency_ms = rt.backend.twin.delays.camera_latency_s * 1e3
        rt.close()
    out = runner.stats()
    out["pose_age_when_first_used_ms"] = _pct(ages_ms)
    out["camera_latency_ms"] = latency_ms
    return out


def _trial_speed(overlays, pose_source: str, duration_s: float) -> dict:
    """``emns trial run`` of a ``duration_s`` trial in its own process: wall time incl. the
    interpreter's start and imports, x real time, and where it goes (``phases_s``: interpreter
    and imports, start-up (config, twin, controller design, recorder), the loop, the outputs
    (metrics, recording, CSV, figure); ``per_period_us``: the loop's wall time per period and
    its sections' p50, the floor a Python loop of these pieces sets)."""
    import json
    import subprocess
    import sys

    from control.trials import TrialSpec

    spec = TrialSpec(name=f"speed_{pose_source}", controller="attitude", duration_s=duration_s,
                     pose_source=pose_source, tip_distance_m=0.437,
                     reference={"axis": "alpha", "amplitude_deg": 5.0, "frequency_hz": 0.75})
    with tempfile.TemporaryDirectory(prefix="emns-bench-trial-") as tmp:
        spec_path = os.path.join(tmp, "spec.json")
        with open(spec_path, "w") as fh:
            fh.write(spec.model_dump_json())
        cmd = [sys.executable, "-m", "server.cli", "trial", "run", spec_path, "--out", os.path.join(tmp, "out")]
        for ov in overlays or []:
            cmd += ["--config", str(ov)]
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, check=True)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        with open(os.path.join(tmp, "out", "metrics.json")) as fh:
            loop = json.load(fh)["loop"]
    out = proc.stdout
    timing = json.loads(out[out.index("{"):out.rindex("}") + 1])["timing_s"]
    periods = max(int(loop["periods"]), 1)
    phases = {"interpreter_and_imports": round(wall - sum(timing.values()), 3), **timing}
    per_period = {"loop_wall": round(timing["loop"] / periods * 1e6, 1),
                  **{k: v["p50"] for k, v in loop["sections_us"].items()}}
    return {"duration_s": duration_s, "wall_s": round(wall, 3), "x_realtime": round(duration_s / wall, 2),
            "cpu_s": round(cpu, 3), "x_realtime_cpu": round(duration_s / max(cpu, 1e-9), 2),
            "step_ms": loop["compute_ms"], "phases_s": phases, "per_period_us": per_period}


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def summary(out: dict[str, Any]) -> list[str]:
    """Printable lines: each figure beside its target (and the floor for period errors)."""
    t, fl = out["targets"], out["machine_floor"]["period_error_ms"]
    lines = [f"load average {out['load_average_before']} -> {out['load_average_after']} on {out['cpu_count']} CPUs;"
             f" machine floor (empty 100 Hz loop, {out['machine_floor']['scheduling']}) period error"
             f" p50/p99/max {fl['p50']:.3f}/{fl['p99']:.3f}/{fl['max']:.3f} ms"]
    for ps in ("twin_pose", "images"):
        c = out[f"compute_{ps}"]
        sec = ", ".join(f"{k} {v['p50']:.0f}/{v['p99']:.0f}" for k, v in c["sections_us"].items())
        lines.append(f"[{ps}] batch step p50/p99 {c['step_ms']['p50']:.3f}/{c['step_ms']['p99']:.3f} ms;"
                     f" sections p50/p99 µs: {sec}")
        r = out[f"realtime_{ps}"]
        tc, tp = t["compute_p99_ms"][ps], t["period_error_p99_ms"]
        pe = r["period_error_ms"]["p99"]
        pv = "PASS" if pe <= tp else ("FLOOR" if fl["p99"] > tp else "FAIL")
        sec = ", ".join(f"{k} {v['p50']:.0f}/{v['p99']:.0f}" for k, v in r["sections_us"].items())
        lines.append(f"[{ps}] real time {r['periods']} periods: compute p50/p99/max {r['compute_ms']['p50']:.3f}/"
                     f"{r['compute_ms']['p99']:.3f}/{r['compute_ms']['max']:.3f} ms (target p99 ≤ {tc} ms:"
                     f" {_verdict(r['compute_ms']['p99'] <= tc)}), overruns {r['overruns']} (target 0:"
                     f" {_verdict(r['overruns'] == 0)}), period error p99 {pe:.3f} ms, floor p99 {fl['p99']:.3f}"
                     f" (target ≤ {tp} ms: {pv}); sections p50/p99 µs: {sec}")
        if ps == "images":
            a = r["pose_age_when_first_used_ms"]
            lines.append(f"[images] pose age when first used p50/p99/max {a['p50']:.3f}/{a['p99']:.3f}/{a['max']:.3f}"
                         f" ms (configured camera latency {r['camera_latency_ms']:g} ms); pose worker"
                         f" {r.get('pose_source')}")
        s = out[f"trial_speed_{ps}"]
        tx = t["trial_speed_x_realtime"][ps]
        lines.append(f"[{ps}] emns trial run {s['duration_s']:g} s: {s['wall_s']:.2f} s wall incl. start-up ="
                     f" {s['x_realtime']:.1f}x real time (target ≥ {tx:g}x: {_verdict(s['x_realtime'] >= tx)});"
                     f" {s['cpu_s']:.2f} s of CPU = {s['x_realtime_cpu']:.1f}x (what an unloaded core would"
                     f" reach: the wall figure shares the machine)")
        ph = ", ".join(f"{k} {v:.2f}" for k, v in s["phases_s"].items())
        pp = ", ".join(f"{k} {v:.0f}" for k, v in s["per_period_us"].items())
        lines.append(f"[{ps}] where it goes (s): {ph}; per period (µs, p50 of the sections): {pp}")
    return lines


def run(quick: bool = False, config_overlays: list | None = None) -> dict:
    n = 300 if quick else 3000
    rt_s = 5.0 if quick else 30.0
    trial_s = 5.0 if quick else 20.0
    out: dict[str, Any] = {"load_average_before": [round(x, 2) for x in os.getloadavg()], "cpu_count": os.cpu_count(),
                           "machine_floor": timer_floor(2.0 if quick else 10.0), "targets": TARGETS}
    for ps in ("twin_pose", "images"):
        out[f"compute_{ps}"] = _compute(config_overlays, ps, n if ps == "twin_pose" else n // 3)
        out[f"realtime_{ps}"] = _realtime(config_overlays, ps, rt_s)
        out[f"trial_speed_{ps}"] = _trial_speed(config_overlays, ps, trial_s)
    out["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    for line in summary(out):
        print("[runtime] " + line, flush=True)
    return out
