"""Soak test of ``emns serve`` on the twin (``make soak``; not part of ``make test``).

For ``--duration-s`` (default ``$SOAK_S`` or 600 s): telemetry clients join and leave (graceful
and abrupt), batch trials are submitted (some cancelled), realtime trials run while nobody
holds the console, the operator claim changes hands between two operators who drive at 40 Hz.
Reports (printed, and as JSON with ``--out``):

- memory growth: RSS of the server and the loop process after the warm-up and at the end
  (fails above ``--max-growth``, default 10 %);
- overrun bursts: the longest run of consecutive overrun periods, from the live recording (every
  frame the loop published);
- leaks: processes of the server's process group left after a graceful stop, its frame ring in
  /dev/shm, open file descriptors of the server at the start and end.

Exit status 0 when memory stays within the bound and nothing leaked, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.harness import (  # noqa: E402
    Driver,
    Server,
    Telemetry,
    abrupt_close,
    n_fds,
    record_figure,
    recorded_frames,
    rss_kb,
    shm_segments,
)

SPEC = {"name": "soak", "tip_distance_m": 0.437, "pose_source": "twin_pose",
        "reference": {"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 0.75}}


def overrun_bursts(frames: list[tuple[float, dict]]) -> dict:
    """Longest run of consecutive overrun periods and the number of overrun periods, from the
    cumulative ``timing.overruns`` of consecutive frames (a loop restart resets the counter)."""
    longest = run = total = 0
    prev = None
    for _, f in frames:
        o = f["timing"]["overruns"]
        if prev is not None and o >= prev:
            inc = o - prev
            total += inc
            run = run + 1 if inc > 0 else 0
            longest = max(longest, run)
        prev = o
    return {"max_consecutive_overruns": longest, "overrun_periods": total, "frames": len(frames)}


class Soak:
    def __init__(self, server: Server, duration_s: float, seed: int) -> None:
        self.s = server
        self.duration_s = duration_s
        self.rng = random.Random(seed)
        self.stop = threading.Event()
        self.counts: dict[str, int] = {}
        self.errors: list[str] = []

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    def guard(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception as exc:            # a soak records and goes on; the report shows them
            self.errors.append(f"{fn.__name__}: {type(exc).__name__}: {exc}"[:300])

    # -- activities (each its own thread, all bounded by self.stop) --
    def telemetry_churn(self) -> None:
        clients: list[tuple[float, Telemetry]] = []
        while not self.stop.wait(self.rng.uniform(0.5, 2.5)):
            now = time.monotonic()
            for t_end, c in [x for x in clients if x[0] < now]:
                clients.remove((t_end, c))
                if self.rng.random() < 0.5:
                    c._stop.set()
                    abrupt_close(c.ws)
                else:
                    c.close()
                self.count("telemetry_left")
            if len(clients) < 10:
                clients.append((now + self.rng.uniform(1.0, 15.0), Telemetry(self.s, credit=4, keep=200)))
                self.count("telemetry_joined")
        for _, c in clients:
            c.close()

    def trials(self) -> None:
        while not self.stop.wait(self.rng.uniform(5.0, 12.0)):
            r = self.s.http.post("/api/trials", json={**SPEC, "duration_s": 2.0, "realtime": False})
            if r.status_code != 200:
                self.errors.append(f"batch trial refused: {r.status_code} {r.text[:200]}")
                continue
            tid = r.json()["id"]
            self.count("batch_submitted")
            if self.rng.random() < 0.4:
                time.sleep(self.rng.uniform(0.0, 1.5))
                c = self.s.http.post(f"/api/trials/{tid}/cancel")
                self.count("batch_cancel_" + ("ok" if c.status_code == 200 else str(c.status_code)))

    def operators(self) -> None:
        names = ["alice", "bob"]
        k = 0
        while not self.stop.is_set():
            name = names[k % 2]
            k += 1
            r = self.s.http.post("/api/operator/claim", json={"name": name})
            if r.status_code != 200:
                self.count(f"claim_{r.status_code}")
                self.stop.wait(1.0)
                continue
            token = r.json()["token"]
            self.count("claims")
            if self.s.state()["state"] in ("fault", "estop"):
                self.s.http.post("/api/reset", headers={"Authorization": f"Bearer {token}"})
                self.count("resets")
            drv = Driver(self.s, token, (self.rng.uniform(-0.03, 0.03), self.rng.uniform(-0.03, 0.03)))
            try:
                drv.send({"type": "mode", "mode": self.rng.choice(["manual", "attitude"])})
                drv.start()
                self.stop.wait(self.rng.uniform(8.0, 20.0))
                drv.stop()
                self.count("operator_acks", len(drv.acks))
                self.count("operator_nacks", sum(1 for a in drv.acks if not a["ok"]))
                if drv.errors:
                    self.errors.extend(drv.errors[:3])
            finally:
                drv.close()
                self.s.http.post("/api/operator/release", headers={"Authorization": f"Bearer {token}"})
            # now and then, with nobody holding the console, a short realtime trial
            if not self.stop.is_set() and self.rng.random() < 0.5:
                live = {k: v for k, v in SPEC.items() if k not in ("tip_distance_m", "pose_source")}
                r = self.s.http.post("/api/trials", json={**live, "duration_s": 2.0, "realtime": True})
                self.count("realtime_" + ("ok" if r.status_code == 200 else str(r.status_code)))
                if r.status_code == 200:
                    tid = r.json()["id"]
                    t_end = time.monotonic() + 20
                    while time.monotonic() < t_end and not self.stop.is_set():
                        if self.s.http.get(f"/api/trials/{tid}").json()["status"] not in ("queued", "running"):
                            break
                        time.sleep(0.3)
            self.stop.wait(self.rng.uniform(0.0, 1.0))

    def run(self) -> dict:
        s = self.s
        threads = [threading.Thread(target=self.guard, args=(fn,), daemon=True)
                   for fn in (self.telemetry_churn, self.trials, self.operators)]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        warm_s = min(30.0, 0.1 * self.duration_s)
        samples = []
        start = None
        next_sample = t0
        while time.monotonic() - t0 < self.duration_s:
            now = time.monotonic()
            if now >= next_sample:
                h = s.health()
                lp = h["loop"]["pid"]
                smp = {"t_s": round(now - t0, 1), "server_rss_kb": rss_kb(s.pid), "loop_rss_kb": rss_kb(lp),
                       "server_fds": n_fds(s.pid), "loop_pid": lp, "telemetry_clients": h["clients"]["telemetry"],
                       "loop_starts": h["loop"]["starts"]}
                samples.append(smp)
                if start is None and now - t0 >= warm_s:
                    start = smp
                next_sample = now + 10.0
                print(f"soak {smp['t_s']:7.1f} s  server {smp['server_rss_kb'] / 1024:6.1f} MB  "
                      f"loop {smp['loop_rss_kb'] / 1024:6.1f} MB  fds {smp['server_fds']:4d}  "
                      f"clients {smp['telemetry_clients']:3d}  {dict(sorted(self.counts.items()))}", flush=True)
            time.sleep(0.5)
        self.stop.set()
        for t in threads:
            t.join(30)
        time.sleep(2.0)
        h = s.health()
        end = {"server_rss_kb": rss_kb(s.pid), "loop_rss_kb": rss_kb(h["loop"]["pid"]), "server_fds": n_fds(s.pid),
               "telemetry_clients": h["clients"]["telemetry"], "loop_pid": h["loop"]["pid"]}
        start = start or samples[0]
        return {"start": start, "end": end, "samples": samples, "health_end": h}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration-s", type=float, default=float(os.environ.get("SOAK_S", "600")))
    ap.add_argument("--max-growth", type=float, default=0.10, help="allowed RSS growth (fraction)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the report as JSON")
    args = ap.parse_args(argv)
    logging.getLogger("websockets").setLevel(logging.CRITICAL)   # client-side noise of abrupt closes
    if not args.duration_s > 0:
        ap.error("--duration-s must be > 0")
    tmp = Path(tempfile.mkdtemp(prefix="emns-soak-"))
    print(f"soak: {args.duration_s:.0f} s, work dir {tmp}", flush=True)
    s = Server(tmp, overlay={"server": {"claim_timeout_s": 10.0, "batch_trial_workers": 1}},
               fault_injection=False, log_level="warning")
    rep: dict = {}
    try:
        lp0 = s.loop_pid()
        ring = {ln.split("/dev/shm/")[1].strip() for ln in Path(f"/proc/{lp0}/maps").read_text().splitlines()
                if "/dev/shm/" in ln}
        rec_path = s.health()["recording"]
        t_wall0 = time.time()
        soak = Soak(s, args.duration_s, args.seed)
        res = soak.run()
        frames = recorded_frames(rec_path, t_wall0)
        bursts = overrun_bursts(frames)
        st = res["health_end"]["loop"]["stats"]
    finally:
        left = s.stop()            # the group's processes still there after the graceful stop
    shm_left = sorted(ring & shm_segments())

    def growth(key: str) -> float:
        return (res["end"][key] - res["start"][key]) / res["start"][key]

    rep = {
        "duration_s": args.duration_s,
        "server_rss_kb": [res["start"]["server_rss_kb"], res["end"]["server_rss_kb"]],
        "server_rss_growth": round(growth("server_rss_kb"), 4),
        "loop_rss_kb": [res["start"]["loop_rss_kb"], res["end"]["loop_rss_kb"]],
        "loop_rss_growth": round(growth("loop_rss_kb"), 4)
        if res["start"]["loop_pid"] == res["end"]["loop_pid"] else None,
        "server_fds": [res["start"]["server_fds"], res["end"]["server_fds"]],
        "telemetry_clients_end": res["end"]["telemetry_clients"],
        **bursts,
        "loop_periods": st["periods"], "loop_overruns": st["overruns"], "loop_skipped": st["skipped_periods"],
        "period_error_ms_window": st["period_error_ms"], "compute_ms_window": st["compute_ms"],
        "loop_starts": res["health_end"]["loop"]["starts"],
        "processes_left_after_stop": left, "ring_shm_left": shm_left,
        "activity": dict(sorted(soak.counts.items())), "errors": soak.errors[:20], "n_errors": len(soak.errors),
    }
    ok = (rep["server_rss_growth"] <= args.max_growth and (rep["loop_rss_growth"] or 0.0) <= args.max_growth
          and not left and not shm_left)
    rep["ok"] = ok
    print(json.dumps(rep, indent=2), flush=True)
    record_figure("soak", **{k: v for k, v in rep.items() if k not in ("errors",)})
    if args.out is not None:
        args.out.write_text(json.dumps({**rep, "samples": res["samples"]}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
