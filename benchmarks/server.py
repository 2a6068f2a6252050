"""Live-loop benchmark (``emns bench --only server``): a real ``emns serve`` on the twin, measured
from outside, beside the machine's floor.

0. **floor**: an empty 100 Hz sleep-and-spin loop in its own process, ``SCHED_FIFO`` like the
   control loop: the period error this machine allows at best (:mod:`benchmarks.floor`).
1. **budget** (issue 13, part 2), for each pose source (``images``, the default, and
   ``twin_pose``): the default configuration, 8 telemetry viewers that ack every frame, a websocket
   client on the viser port receiving the 3D view, ``GET /api/state`` at 10 Hz, for ``duration_s``
   (60 s; shorter with ``--quick`` or ``emns bench --duration-s``).  From the server's live MCAP
   recording (every frame the loop published): loop compute p50/p99/max, overruns, period error
   p50/p99/max, each ``timing.sections_us`` section p50/p99, the allocation solve time.
2. **web load** (shorter): 20 viewers (one slow: holds each frame 0.5 s), an operator at 50 Hz
   with the deadman held, viser, REST at 20 Hz: fresh-frame latency, the slow client's frame
   age, the operator's command round trip, and the loop figures again.
3. **steering** (as long as the web load): the budget's clients and an operator steering in
   manual torque mode, the torque turning at 0.5 Hz with half the manual limit (5 µN m; at the
   default 437 mm the pseudoinverse realises 2.3-5.9 µN m within 45 A, depending on the
   direction), so the current limit is active in most periods and not in some: the ``allocate``
   section p50/p99 with and without an active constraint, as the frames report it.

The server runs under the harness's ``LOADED_MACHINE`` policy (``tests/harness.py``): on a loaded
machine a stall would otherwise latch a fault and the rest of the run would time a loop that
drives nothing.  Overruns are counted whatever the policy, and so are the gaps that the default
stall threshold would have faulted on.  Targets are printed (PASS/FAIL) beside the figures, never
asserted; figures depend on the machine's load (``load_average`` is reported).
"""

from __future__ import annotations

import asyncio
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.floor import timer_floor
from benchmarks.live_clients import LoadSpec, load_phase
from benchmarks.timing import pct
from tests.harness import Server, cpu_s, recorded_frames

#: issue 13 part 2 (compute per pose source), architecture targets (period error, allocation)
TARGETS = {
    "compute_p99_ms": {"images": 2.0, "twin_pose": 1.0},
    "overruns": 0,
    "period_error_p99_ms": 0.5,
    "allocate_p99_us": 150.0,
    "fresh_frame_latency_p95_ms": 30.0,
    "slow_client_frame_age_max_ms": 100.0,
}
#: issue 13's figures before the work (default config, images, ``emns serve`` idle with no client,
#: 44 s, ``/api/health``; with 8 acking viewers compute p99 9.2 ms, 3 overruns in 11 s): printed
#: beside the images run's sections and compute, so the bench gives before and after
ISSUE13_BEFORE = {
    "sections_us": {"track": 4497.0, "allocate": 428.0, "read": 352.0, "estimate": 259.0, "telemetry": 180.0},
    "compute_ms": {"p50": 5.5, "p99": 8.6, "max": 12.8},
    "overruns_per_min": round(11 / 44 * 60, 1),
}
BUDGET = LoadSpec(viewers=8, slow_viewer=False, operator=False, rest_hz=10.0)
WEB_LOAD = LoadSpec(viewers=19, slow_viewer=True, operator=True, rest_hz=20.0)
STEER = LoadSpec(viewers=8, slow_viewer=False, operator=True, rest_hz=10.0, steer_norm=0.5)
_SOLVED = ("pinv", "qp", "exact", "clip", "zero")   # the frame's allocation method when it solved
DEFAULT_STALL_PERIODS = 5.0        # config/default.yaml safety.stall_fault_periods


def window_stats(frames: list[tuple[float, dict]], t0: float, t1: float, period_s: float = 0.01) -> dict[str, Any]:
    """Loop figures of the frames published in wall-time window [t0, t1]: compute (ms), period
    error (ms), overruns, skipped periods, per-section time (µs), allocation solve time (µs), the
    states, the faults, and the gaps between period starts that the default stall threshold
    (``DEFAULT_STALL_PERIODS`` periods) would have faulted on."""
    sel = [f for t, f in frames if t0 <= t <= t1]
    tim = [f.get("timing", {}) for f in sel]
    states: dict[str, int] = {}
    for f in sel:
        states[f["state"]] = states.get(f["state"], 0) + 1
    sections: dict[str, list[float]] = {}
    for x in tim:
        for k, v in (x.get("sections_us") or {}).items():
            sections.setdefault(k, []).append(v)
    alloc = [f.get("allocation") or {} for f in sel]
    solve_all = [a["solve_us"] for a in alloc if a.get("method", "none") != "none" and "solve_us" in a]
    solve_con = [a["solve_us"] for a in alloc if a.get("active_constraint") and "solve_us" in a]
    seqs = [f["seq"] for f in sel]
    # the age of each new valid capture at the first period that had it (camera latency + lateness)
    fresh_age_ms, last_cap = [], None
    for f in sel:
        tip = f.get("tip") or {}
        cap = tip.get("meas_t")
        if cap is not None and cap != last_cap and tip.get("age_ms") is not None:
            if last_cap is not None:
                fresh_age_ms.append(tip["age_ms"])
            last_cap = cap
    gaps_s = np.diff([f["t"] for f in sel]) if len(sel) > 1 else np.zeros(0)
    # the allocate section of the periods that solved an allocation, by whether the limit was active
    steer = [(f["timing"]["sections_us"]["allocate"], bool(a.get("active_constraint")))
             for f, a in zip(sel, alloc, strict=True) if f["state"] == "running" and a.get("method") in _SOLVED
             and "allocate" in (f.get("timing") or {}).get("sections_us", {})]
    return {
        "periods": len(sel),
        "expected_periods": round((t1 - t0) / period_s),
        "periods_skipped": int(seqs[-1] - seqs[0] + 1 - len(sel)) if seqs else 0,
        "overruns": (tim[-1].get("overruns", 0) - tim[0].get("overruns", 0)) if sel else 0,
        "compute_ms": pct([x["compute_ms"] for x in tim if "compute_ms" in x]),
        "period_error_ms": pct([x["period_error_ms"] for x in tim if "period_error_ms" in x]),
        "sections_us": {k: pct(v, (50, 99)) for k, v in sections.items()},
        "allocation_solve_us": pct(solve_all, (50, 99, 100)),
        "pose_age_at_delivery_ms": pct(fresh_age_ms, (50, 99, 100)),
        "constrained_solve_us": pct(solve_con, (50, 99, 100)),
        "allocate_constrained_us": pct([v for v, act in steer if act], (50, 99, 100)),
        "allocate_unconstrained_us": pct([v for v, act in steer if not act], (50, 99, 100)),
        "states": states,
        "faults_seen": sorted({x.get("code") for f in sel for x in f.get("faults") or ()}),
        "default_threshold_stalls": int((gaps_s > DEFAULT_STALL_PERIODS * period_s + 1e-6).sum()),
        "max_gap_ms": round(float(gaps_s.max()) * 1e3, 3) if gaps_s.size else float("nan"),
    }


def verdict(value: float, target: float) -> str:
    return "PASS" if value <= target else "FAIL"


def period_verdict(p99_ms: float, floor_p99_ms: float, target_ms: float) -> str:
    """PASS/FAIL against ``target_ms`` where the machine's floor allows it; where the empty loop
    itself misses the target, FLOOR (the machine, not the loop, sets the figure)."""
    if p99_ms <= target_ms:
        return "PASS"
    return "FLOOR" if floor_p99_ms > target_ms else "FAIL"


def _tri(d: dict) -> str:
    return f"{d['p50']:.3f}/{d['p99']:.3f}/{d['max']:.3f}"


class CpuMeter:
    """Cores used by the server and its loop process between marks (1.0 = one core busy)."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self.mark()

    def mark(self) -> None:
        self._t = time.monotonic()
        self._c = {k: cpu_s(p) for k, p in self.pids.items()}

    def fractions(self) -> dict[str, float]:
        dt = time.monotonic() - self._t
        return {k: round((cpu_s(p) - self._c[k]) / dt, 3) for k, p in self.pids.items()}


def one_run(pose_source: str, overlays: list | None, budget_s: float, web_s: float) -> dict[str, Any]:
    """Start a server with ``pose_source``, run the budget phase then the web-load phase."""
    with tempfile.TemporaryDirectory(prefix="emns-bench-") as tmp:
        t_start = time.monotonic()
        srv = Server(Path(tmp), pose_source=pose_source, fault_injection=False, viser=True, claim_timeout_s=None,
                     log_level="warning", config_files=[Path(o) for o in overlays or []])
        try:
            startup_s = time.monotonic() - t_start
            time.sleep(1.5)                               # the loop's start-up transient
            meter = CpuMeter({"server": srv.pid, "loop": srv.loop_pid()})
            budget = asyncio.run(load_phase(srv, BUDGET, budget_s))
            cpu_budget = meter.fractions()
            meter.mark()
            web = asyncio.run(load_phase(srv, WEB_LOAD, web_s))
            cpu_web = meter.fractions()
            meter.mark()
            steer = asyncio.run(load_phase(srv, STEER, web_s))
            cpu_steer = meter.fractions()
            health = srv.health()
            rec = health.get("recording")
        finally:
            srv.stop()
        frames = recorded_frames(rec) if rec else []
    return {
        "pose_source": pose_source,
        "startup_s": round(startup_s, 1),
        "budget": {**window_stats(frames, *budget.pop("window")), **budget, "cpu_cores": cpu_budget},
        "web_load": {**window_stats(frames, *web.pop("window")), **web, "cpu_cores": cpu_web},
        "steering": {**window_stats(frames, *steer.pop("window")), **steer, "cpu_cores": cpu_steer},
        "loop_scheduling": health["loop"]["stats"].get("scheduling", "?"),
        "camera_latency_ms": _camera_latency_s(overlays) * 1e3,
    }


def _camera_latency_s(overlays: list | None) -> float:
    """The twin cameras' configured latency (s) for this configuration."""
    from control.config import config_from_dict, load_config_dict

    cfg = config_from_dict(load_config_dict(overlays))
    lat = cfg.twin.cameras.latency_s
    return float(cfg.cameras.latency_s if lat is None else lat)


def summary(run: dict[str, Any], floor: dict[str, Any]) -> list[str]:
    """Printable lines: each figure beside its target and verdict."""
    ps, b, w, t = run["pose_source"], run["budget"], run["web_load"], TARGETS
    fp99 = floor["period_error_ms"]["p99"]
    tc, tp, ta = t["compute_p99_ms"][ps], t["period_error_p99_ms"], t["allocate_p99_us"]
    tag = f"[{ps}]"
    sec = ", ".join(f"{k} {v['p50']:.0f}/{v['p99']:.0f}" for k, v in b["sections_us"].items())
    alloc = b["sections_us"].get("allocate", {"p99": float("nan")})
    w_alloc = w["sections_us"].get("allocate", {"p99": float("nan")})
    con = b["constrained_solve_us"]
    lat, slow, rtt = w["fresh_frame_latency_ms"], w["slow_client_frame_age_ms"], w["operator_ack_rtt_ms"]
    return [*(_before_after(tag, b) if ps == "images" else []),
        f"{tag} budget phase: {b['viewers']} acking viewers, viser, REST {b['rest_hz']:g} Hz, {b['seconds']:.0f} s;"
        f" {b['periods']}/{b['expected_periods']} periods, loop {run['loop_scheduling']}, startup {run['startup_s']} s",
        f"{tag} loop compute p50/p99/max {_tri(b['compute_ms'])} ms (target p99 ≤ {tc} ms: "
        f"{verdict(b['compute_ms']['p99'], tc)})",
        f"{tag} overruns {b['overruns']} (target {t['overruns']}: {verdict(b['overruns'], t['overruns'])})",
        f"{tag} period error p50/p99/max {_tri(b['period_error_ms'])} ms, floor p99 {fp99:.3f} ms "
        f"(target p99 ≤ {tp} ms: {period_verdict(b['period_error_ms']['p99'], fp99, tp)})",
        f"{tag} sections p50/p99 µs: {sec}",
        f"{tag} pose age when first used p50/p99/max {_tri(b['pose_age_at_delivery_ms'])} ms"
        f" (configured camera latency {run['camera_latency_ms']:g} ms; a frame is never taken early)",
        f"{tag} allocate p99 {alloc['p99']:.0f} µs (target ≤ {ta:g} µs: {verdict(alloc['p99'], ta)});"
        f" solve p99 {b['allocation_solve_us']['p99']:.0f} µs; constrained solves {con['n']}"
        + (f", p99 {con['p99']:.0f} µs" if con["n"] else "")
        + (" (the loop is idle in this phase: see the web load for allocation while it steers)"
           if set(b["states"]) <= {"idle"} else ""),
        f"{tag} web load allocation (operator in attitude, states {w['states']}): allocate p99"
        f" {w_alloc['p99']:.0f} µs (target ≤ {ta:g} µs: {verdict(w_alloc['p99'], ta)}), solve p50/p99"
        f" {w['allocation_solve_us']['p50']:.0f}/{w['allocation_solve_us']['p99']:.0f} µs,"
        f" constrained solves {w['constrained_solve_us']['n']}"
        + (f", p99 {w['constrained_solve_us']['p99']:.0f} µs" if w["constrained_solve_us"]["n"] else ""),
        f"{tag} states {b['states']}; faults {b['faults_seen'] or 'none'}; gaps that would stall-fault by default"
        f" {b['default_threshold_stalls']} (max gap {b['max_gap_ms']:.0f} ms); CPU cores {b['cpu_cores']};"
        f" fresh-frame latency p95 {b['fresh_frame_latency_ms']['p95']:.1f} ms;"
        f" viser {b['viser_messages_per_s']} msg/s",
        f"{tag} web load ({w['seconds']:.0f} s, 20 viewers, operator 50 Hz): compute p99"
        f" {w['compute_ms']['p99']:.3f} ms, overruns {w['overruns']},"
        f" period error p99 {w['period_error_ms']['p99']:.3f} ms;"
        f" fresh-frame latency p50/p95 {lat['p50']:.1f}/{lat['p95']:.1f} ms (target p95 ≤"
        f" {t['fresh_frame_latency_p95_ms']} ms: {verdict(lat['p95'], t['fresh_frame_latency_p95_ms'])});"
        f" slow client frame age max {slow['max']:.1f} ms (target ≤ {t['slow_client_frame_age_max_ms']} ms:"
        f" {verdict(slow['max'], t['slow_client_frame_age_max_ms'])}); operator ack p50/p95"
        f" {rtt['p50']:.1f}/{rtt['p95']:.1f} ms ({w['operator_commands_refused']} refused)",
        _steering_line(tag, run["steering"], floor, ta),
    ]


def _steering_line(tag: str, s: dict[str, Any], floor: dict[str, Any], target_us: float) -> str:
    """The steering phase: the allocate section with and without an active current limit."""
    con, free = s["allocate_constrained_us"], s["allocate_unconstrained_us"]
    n = con["n"] + free["n"]
    share = f"{con['n'] / n * 100:.0f} %" if n else "no"
    fl = floor["period_error_ms"]
    return (f"{tag} steering ({s['seconds']:.0f} s, manual torque, states {s['states']}): {share} of the solved"
            f" periods with the current limit active; allocate p50/p99/max constrained {_tri(con)} µs (target p99 ≤"
            f" {target_us:g} µs: {verdict(con['p99'], target_us) if con['n'] else 'NOT REACHED'}), unconstrained"
            f" {_tri(free)} µs; compute p99 {s['compute_ms']['p99']:.3f} ms, overruns {s['overruns']}, period"
            f" error p99 {s['period_error_ms']['p99']:.3f} ms (floor p50/p99/max {_tri(fl)} ms)")


def _before_after(tag: str, b: dict[str, Any]) -> list[str]:
    """Every section of ``timing.sections_us`` and the compute beside issue 13's figures before the work."""
    bef, secs = ISSUE13_BEFORE["sections_us"], b["sections_us"]

    def one(k: str) -> str:
        was = f"{bef[k]:.0f}" if k in bef else "?"
        now = f"{secs[k]['p50']:.0f}/{secs[k]['p99']:.0f}" if k in secs else "?"
        return f"{k} {was} -> {now}"

    per = ", ".join(one(k) for k in dict.fromkeys([*bef, *secs]))
    c, minutes = ISSUE13_BEFORE["compute_ms"], b["seconds"] / 60.0
    return [f"{tag} before -> after, sections µs (issue 13, idle server -> this budget phase p50/p99): {per}",
            f"{tag} before -> after, compute p50/p99/max {c['p50']}/{c['p99']}/{c['max']} ->"
            f" {_tri(b['compute_ms'])} ms, overruns per minute {ISSUE13_BEFORE['overruns_per_min']} ->"
            f" {b['overruns'] / max(minutes, 1e-9):.1f}"]


def run(quick: bool = False, config_overlays: list | None = None, duration_s: float | None = None) -> dict[str, Any]:
    budget_s = duration_s or (8.0 if quick else 60.0)
    web_s = min(budget_s, 5.0 if quick else 15.0)
    load_before = [round(x, 2) for x in os.getloadavg()]
    floor = timer_floor(2.0 if quick else 10.0)
    runs = {ps: one_run(ps, config_overlays, budget_s, web_s) for ps in ("images", "twin_pose")}
    out = {"load_average_before": load_before, "load_average_after": [round(x, 2) for x in os.getloadavg()],
           "cpu_count": os.cpu_count(), "budget_s": budget_s, "web_load_s": web_s, "targets": TARGETS,
           "empty_loop_floor": floor, "runs": runs}
    print(f"[server] load average {load_before} on {os.cpu_count()} CPUs", flush=True)
    fl = floor["period_error_ms"]
    print(f"[server] machine floor: an empty 100 Hz loop ({floor['scheduling']}) has period error"
          f" p50/p99/max {_tri(fl)} ms, {floor['late_over_0p5ms_fraction'] * 100:.1f} % of periods > 0.5 ms late",
          flush=True)
    for r in runs.values():
        for line in summary(r, floor):
            print("[server] " + line, flush=True)
    print(f"[server] load average after {out['load_average_after']} (figures on a loaded machine when it is"
          f" above {os.cpu_count()})", flush=True)
    return out
