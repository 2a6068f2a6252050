"""Server load benchmark (``emns bench --only benchmarks_load``): a real ``emns serve`` on the twin
under web load, measured from outside.

For each pose source (``images``, the default, and ``twin_pose``) it starts ``emns serve`` in a
subprocess on free 127.0.0.1 ports (the viser view on), then

The run relaxes the supervisor's timing faults (overrun count, stall length, amplifier watchdog)
so that a stall on a loaded machine does not latch a fault and leave the loop idle for the rest of
the run; the frames' states, the faults seen and the stalls the default thresholds would have
faulted on are reported.

1. **idle**: no clients — the loop's period error (start of each period minus its deadline,
   ``timing.period_error_ms`` of every frame in the live MCAP recording) p50/p99/max;
0. **floor**: an empty 100 Hz sleep-and-spin loop in its own process, real-time scheduled like the
   control loop — the period error this machine allows at best (on a shared VM the host's vCPU
   scheduling dominates it);
2. **load**: 20 ``/ws/telemetry`` clients (19 ack every frame; one slow client holds each frame
   0.5 s before acking), an operator on ``/ws/operator`` sending commands at 50 Hz with the
   deadman held (attitude mode), a websocket client on the viser port draining the 3D view, and
   ``GET /api/state`` polled at 20 Hz — the period error again; the fresh-frame latency of the
   normal clients (the frame's ``loop_wall_t``, stamped by the loop when it publishes the frame, to
   the client's receive time; same machine clock) p50/p95; the slow client's frame age at receipt
   (max); the operator's command → ack round trip p50/p95; the REST latency.

All clients run on one asyncio loop in this process.  Targets are printed beside the figures,
never asserted.  Figures depend on the machine's load (``load_average`` is reported).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent

TARGETS = {
    "period_error_p99_ms": 0.5,
    "period_error_p99_increase_under_load_ms": 0.2,
    "fresh_frame_latency_p95_ms": 30.0,
    "slow_client_frame_age_max_ms": 100.0,
}
N_CLIENTS = 20                # telemetry clients, one of them slow
SLOW_HOLD_S = 0.5             # the slow client keeps each frame this long before acking
OPERATOR_HZ = 50.0
REST_HZ = 20.0


def free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(values: list[float] | np.ndarray, qs: tuple[float, ...] = (50, 99, 100)) -> dict[str, float | int]:
    """Percentiles (ms values in, rounded) keyed p50/p95/p99/max, plus n."""
    a = np.asarray(values, dtype=float)
    out: dict[str, float | int] = {"n": int(a.size)}
    for q in qs:
        key = "max" if q == 100 else f"p{q:g}"
        out[key] = round(float(np.percentile(a, q)), 3) if a.size else float("nan")
    return out


# --- the server ---------------------------------------------------------------------------------


class Server:
    """``emns serve`` in a subprocess on free ports with a recording directory of its own."""

    def __init__(self, tmp: Path, overlays: list | None, pose_source: str) -> None:
        self.port, self.viser_port = free_port(), free_port()
        self.record_dir = tmp / "rec"
        ov = tmp / "load_overlay.yaml"
        ov.write_text(yaml.safe_dump({
            "loop": {"pose_source": pose_source},
            # timing is measured here, not the supervisor: on a loaded machine a stall or a burst of
            # overruns would latch a fault and the rest of the run would time a loop that drives
            # nothing (the faults that the default thresholds would have raised are counted)
            "safety": {"overrun_fault_count": 100, "stall_fault_periods": 50.0},
            "twin": {"amplifier": {"watchdog_ms": 500.0}},
        }))
        cfg_args = [a for o in (overlays or []) for a in ("--config", str(o))]
        self.log_path = tmp / "server.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", *cfg_args, "--config", str(ov), "--port", str(self.port),
             "--viser-port", str(self.viser_port), "--record-dir", str(self.record_dir)],
            cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws = f"ws://127.0.0.1:{self.port}"

    def wait_up(self, timeout_s: float = 120.0) -> None:
        import httpx

        t_end = time.monotonic() + timeout_s
        with httpx.Client(base_url=self.url, timeout=5.0) as h:
            while time.monotonic() < t_end:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"emns serve exited ({self.proc.returncode}):\n{self.log()}")
                with contextlib.suppress(httpx.HTTPError):
                    if h.get("/api/health").json()["loop"]["alive"] and h.get("/api/state").status_code == 200:
                        return
                time.sleep(0.2)
        raise RuntimeError(f"emns serve did not come up within {timeout_s} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-3000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()

    def frames(self) -> list[tuple[float, dict]]:
        """(wall time s, frame) of every telemetry frame in the live recording."""
        from control.recording import read_messages

        out = []
        for path in sorted((self.record_dir / "live").glob("*.mcap")):
            for _, t_ns, frame in read_messages(path, {"/telemetry"}):
                out.append((t_ns * 1e-9, frame))
        return out


def process_tree(pid: int) -> list[int]:
    """``pid`` and its child processes (Linux ``/proc``; just ``[pid]`` elsewhere)."""
    out = [pid]
    with contextlib.suppress(OSError):
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as fh:
                out += [int(c) for c in fh.read().split()]
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux ``/proc``; NaN elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            f = fh.read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


class CpuMeter:
    """CPU used by the server process and by the loop process (its child) between marks."""

    def __init__(self, server_pid: int, loop_pid: int | None) -> None:
        self.pids = {"server": server_pid, **({"loop": loop_pid} if loop_pid else {})}
        self.mark()

    def mark(self) -> None:
        self._t = time.monotonic()
        self._c = {k: cpu_s(p) for k, p in self.pids.items()}

    def fractions(self) -> dict[str, float]:
        """Cores used since the last mark (1.0 = one core busy)."""
        dt = time.monotonic() - self._t
        return {k: round((cpu_s(p) - self._c[k]) / dt, 3) for k, p in self.pids.items()}


def get_json(url: str) -> dict:
    import httpx

    return httpx.get(url, timeout=5.0).json()


# --- the clients (one asyncio loop) -------------------------------------------------------------


async def telemetry_client(url: str, stop: asyncio.Event, lat_ms: list[float], slow: bool) -> None:
    """Acks every frame (normal) or holds each frame SLOW_HOLD_S before acking (slow); records
    receive time − ``loop_wall_t`` of every frame."""
    from websockets.asyncio.client import connect

    async with connect(f"{url}/ws/telemetry?credit={1 if slow else 4}", max_size=2**22) as ws:
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            t_rx = time.time()
            msg = json.loads(raw)
            if msg.get("type") != "telemetry":
                continue
            lat_ms.append((t_rx - msg["loop_wall_t"]) * 1e3)
            if slow:
                await asyncio.sleep(SLOW_HOLD_S)
            await ws.send(json.dumps({"type": "ack", "seq": msg["seq"]}))


async def operator_client(url: str, token: str, stop: asyncio.Event, rtt_ms: list[float],
                          refused: list[str]) -> None:
    """Attitude mode, then ``command`` messages at OPERATOR_HZ with enable held; records the ack
    round trip of every command."""
    from websockets.asyncio.client import connect

    sent: dict[int, float] = {}
    async with connect(f"{url}/ws/operator?token={token}") as ws:
        hello = json.loads(await ws.recv())
        if hello.get("type") != "hello":
            raise RuntimeError(f"operator websocket refused: {hello}")
        await ws.send(json.dumps({"type": "mode", "mode": "attitude", "seq": 0}))

        async def receiver() -> None:
            async for raw in ws:
                t_rx = time.perf_counter()
                msg = json.loads(raw)
                if msg.get("type") != "ack":
                    continue
                if not msg.get("ok"):
                    refused.append(str(msg.get("error")))
                t_tx = sent.pop(msg.get("seq"), None)
                if t_tx is not None:
                    rtt_ms.append((t_rx - t_tx) * 1e3)

        rx = asyncio.create_task(receiver())
        seq, dt = 0, 1.0 / OPERATOR_HZ
        t_next = time.perf_counter()
        try:
            while not stop.is_set():
                seq += 1
                sent[seq] = time.perf_counter()
                await ws.send(json.dumps({"type": "command", "seq": seq, "enable": True, "torque_norm": [0.0, 0.0]}))
                t_next += dt
                await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
            await ws.send(json.dumps({"type": "command", "seq": seq + 1, "enable": False}))
            await asyncio.sleep(0.1)
        finally:
            rx.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await rx


async def viser_client(port: int, stop: asyncio.Event, counts: dict[str, int]) -> None:
    """A websocket client on the viser port (the browser's protocol version), draining messages."""
    from websockets.asyncio.client import connect

    async with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{version('viser')}"],
                       max_size=2**26) as ws:
        while not stop.is_set():
            try:
                msg = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            counts["messages"] += 1
            counts["bytes"] += len(msg)


async def rest_poller(url: str, stop: asyncio.Event, lat_ms: list[float]) -> None:
    import httpx

    async with httpx.AsyncClient(base_url=url, timeout=5.0) as h:
        dt = 1.0 / REST_HZ
        while not stop.is_set():
            t0 = time.perf_counter()
            r = await h.get("/api/state")
            if r.status_code == 200:
                lat_ms.append((time.perf_counter() - t0) * 1e3)
            await asyncio.sleep(max(0.0, dt - (time.perf_counter() - t0)))


async def load_phase(srv: Server, seconds: float) -> dict[str, Any]:
    """Every client at once; figures from the measurement window only (after a 1 s warm-up)."""
    import httpx

    async with httpx.AsyncClient(base_url=srv.url, timeout=10.0) as h:
        r = await h.post("/api/operator/claim", json={"name": "load-benchmark"})
        r.raise_for_status()
        token = r.json()["token"]
        hd = {"Authorization": f"Bearer {token}"}
        if (await h.get("/api/state")).json()["state"] in ("fault", "estop"):
            await h.post("/api/reset", headers=hd)       # e.g. a start-up transient on a loaded machine
        stop = asyncio.Event()
        normal: list[list[float]] = [[] for _ in range(N_CLIENTS - 1)]
        slow: list[float] = []
        rtt: list[float] = []
        refused: list[str] = []
        rest: list[float] = []
        viser_counts = {"messages": 0, "bytes": 0}
        tasks = [asyncio.create_task(telemetry_client(srv.ws, stop, lat, False)) for lat in normal]
        tasks += [asyncio.create_task(telemetry_client(srv.ws, stop, slow, True)),
                  asyncio.create_task(operator_client(srv.ws, token, stop, rtt, refused)),
                  asyncio.create_task(viser_client(srv.viser_port, stop, viser_counts)),
                  asyncio.create_task(rest_poller(srv.url, stop, rest))]
        await asyncio.sleep(1.0)                          # connect and settle
        marks = [len(x) for x in normal] + [len(slow), len(rtt), len(rest), viser_counts["messages"],
                                            viser_counts["bytes"]]
        t0 = time.time()
        health_during = (await h.get("/api/health")).json()
        await asyncio.sleep(seconds)
        t1 = time.time()
        stop.set()
        results = await asyncio.gather(*tasks, return_exceptions=True)
        await h.post("/api/operator/release", headers=hd)
    errors = [f"{type(e).__name__}: {e}" for e in results if isinstance(e, BaseException)]
    lat = [v for x, m in zip(normal, marks, strict=False) for v in x[m:]]
    k = N_CLIENTS - 1
    n_normal = [len(x) - m for x, m in zip(normal, marks, strict=False)]
    return {
        "window": (t0, t1),
        "fresh_frame_latency_ms": pct(lat, (50, 95, 99, 100)),
        "normal_client_rate_hz": round(float(np.mean(n_normal)) / seconds, 1),
        "slow_client_frame_age_ms": pct(slow[marks[k]:], (50, 100)),
        "operator_ack_rtt_ms": pct(rtt[marks[k + 1]:], (50, 95, 100)),
        "operator_commands_refused": len(refused),
        "operator_refusals": sorted(set(refused))[:3],
        "rest_state_latency_ms": pct(rest[marks[k + 2]:], (50, 95, 100)),
        "viser_messages_per_s": round((viser_counts["messages"] - marks[k + 3]) / seconds, 1),
        "viser_kb_per_s": round((viser_counts["bytes"] - marks[k + 4]) / seconds / 1e3, 1),
        "server_clients": health_during["clients"],
        "client_errors": errors,
    }


# --- the machine's floor ----------------------------------------------------------------------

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


def timer_floor(seconds: float) -> dict[str, Any]:
    """The period error of an empty 100 Hz loop (sleep, then spin to each deadline; real-time
    scheduled like the control loop) in its own process: what the machine allows at best."""
    out = subprocess.run([sys.executable, "-c", _FLOOR_CODE, str(seconds)], capture_output=True, text=True,
                         timeout=seconds + 30, check=True)
    res = json.loads(out.stdout)
    late = np.asarray(res["late_ms"])
    return {"scheduling": res["scheduling"], "period_error_ms": pct(late),
            "late_over_0p5ms_fraction": round(float((late > 0.5).mean()), 4)}


# --- one run ------------------------------------------------------------------------------------


def _window_stats(frames: list[tuple[float, dict]], t0: float, t1: float) -> dict[str, Any]:
    sel = [f for t, f in frames if t0 <= t <= t1]
    pe = [f["timing"]["period_error_ms"] for f in sel if "period_error_ms" in f.get("timing", {})]
    states: dict[str, int] = {}
    for f in sel:
        states[f["state"]] = states.get(f["state"], 0) + 1
    seqs = [f["seq"] for f in sel]
    gaps_s = np.diff([f["t"] for f in sel]) if len(sel) > 1 else np.zeros(0)
    return {
        "period_error_ms": pct(pe),
        "compute_ms": pct([f["timing"]["compute_ms"] for f in sel]),
        "periods": len(sel),
        "periods_skipped": int(seqs[-1] - seqs[0] + 1 - len(sel)) if seqs else 0,
        "expected_periods": round((t1 - t0) * 100.0),
        "overruns": (sel[-1]["timing"]["overruns"] - sel[0]["timing"]["overruns"]) if sel else 0,
        "states": states,
        "faults_seen": sorted({x.get("code") for f in sel for x in f.get("faults") or ()}),
        # stalls the default supervisor threshold (5 periods between two starts) would have latched
        "default_threshold_stalls": int((gaps_s > 0.05 + 1e-6).sum()),
        "max_gap_ms": round(float(gaps_s.max()) * 1e3, 3) if gaps_s.size else float("nan"),
    }


def one_run(pose_source: str, overlays: list | None, idle_s: float, load_s: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="emns-load-") as tmp:
        srv = Server(Path(tmp), overlays, pose_source)
        try:
            t_start = time.monotonic()
            srv.wait_up()
            startup_s = time.monotonic() - t_start
            time.sleep(1.5)                               # the loop's start-up transient
            loop_pid = get_json(srv.url + "/api/health")["loop"]["pid"]
            meter = CpuMeter(srv.proc.pid, loop_pid if loop_pid in process_tree(srv.proc.pid) else None)
            t_idle0 = time.time()
            time.sleep(idle_s)
            t_idle1 = time.time()
            cpu_idle = meter.fractions()
            health_idle = get_json(srv.url + "/api/health")
            meter.mark()
            load = asyncio.run(load_phase(srv, load_s))
            cpu_load = meter.fractions()
            health_load = get_json(srv.url + "/api/health")
        except BaseException:
            srv.stop()
            raise
        srv.stop()
        frames = srv.frames()
    idle = _window_stats(frames, t_idle0, t_idle1)
    loaded = _window_stats(frames, *load.pop("window"))
    return {
        "pose_source": pose_source,
        "startup_s": round(startup_s, 1),
        "idle": {**idle, "cpu_cores": cpu_idle, "health_loop_stats": health_idle["loop"]["stats"]},
        "load": {**loaded, **load, "cpu_cores": cpu_load, "health_loop_stats": health_load["loop"]["stats"]},
    }


def _verdict(value: float, target: float) -> str:
    return "ok" if value <= target else "MISSED"


def _tri(d: dict) -> str:
    return f"{d['p50']:.3f}/{d['p99']:.3f}/{d['max']:.3f}"


def summary(run: dict[str, Any]) -> list[str]:
    """Printable lines: each figure beside its target."""
    i, ld, t = run["idle"], run["load"], TARGETS
    pe_i, pe_l = i["period_error_ms"], ld["period_error_ms"]
    lat, slow, rtt = ld["fresh_frame_latency_ms"], ld["slow_client_frame_age_ms"], ld["operator_ack_rtt_ms"]
    inc = pe_l["p99"] - pe_i["p99"]
    tp, ti = t["period_error_p99_ms"], t["period_error_p99_increase_under_load_ms"]
    tl, ts = t["fresh_frame_latency_p95_ms"], t["slow_client_frame_age_max_ms"]
    tag = f"[{run['pose_source']}]"
    return [
        f"{tag} period error idle   p50/p99/max {_tri(pe_i)} ms (target p99 ≤ {tp} ms: {_verdict(pe_i['p99'], tp)};"
        f" {i['periods']}/{i['expected_periods']} periods, {i['overruns']} overruns)",
        f"{tag} period error loaded p50/p99/max {_tri(pe_l)} ms (target p99 ≤ {tp} ms: {_verdict(pe_l['p99'], tp)};"
        f" {inc:+.3f} ms vs idle, target ≤ +{ti}: {_verdict(inc, ti)};"
        f" {ld['periods']}/{ld['expected_periods']} periods, {ld['overruns']} overruns)",
        f"{tag} fresh-frame latency p50/p95 {lat['p50']:.1f}/{lat['p95']:.1f} ms"
        f" (target p95 ≤ {tl} ms: {_verdict(lat['p95'], tl)}; {ld['normal_client_rate_hz']} frames/s per client)",
        f"{tag} slow client frame age max {slow['max']:.1f} ms (target ≤ {ts} ms: {_verdict(slow['max'], ts)};"
        f" {slow['n']} frames)",
        f"{tag} operator ack round trip p50/p95 {rtt['p50']:.1f}/{rtt['p95']:.1f} ms"
        f" ({rtt['n']} commands, {ld['operator_commands_refused']} refused);"
        f" REST /api/state p50 {ld['rest_state_latency_ms']['p50']:.1f} ms; viser {ld['viser_messages_per_s']} msg/s",
        f"{tag} states idle {i['states']}, loaded {ld['states']}; faults seen {ld['faults_seen'] or 'none'};"
        f" gaps > 50 ms (a stall fault with the default thresholds) idle {i['default_threshold_stalls']},"
        f" loaded {ld['default_threshold_stalls']} (max gap {ld['max_gap_ms']:.0f} ms)",
        f"{tag} CPU (cores) idle {i['cpu_cores']}, loaded {ld['cpu_cores']};"
        f" loop scheduling {ld['health_loop_stats'].get('scheduling', '?')}",
    ]


def run(quick: bool = False, config_overlays: list | None = None) -> dict[str, Any]:
    idle_s, load_s = (4.0, 8.0) if quick else (20.0, 40.0)
    load_before = [round(x, 2) for x in os.getloadavg()]
    floor = timer_floor(2.0 if quick else 10.0)
    runs = {ps: one_run(ps, config_overlays, idle_s, load_s) for ps in ("images", "twin_pose")}
    out = {"load_average_before": load_before, "load_average_after": [round(x, 2) for x in os.getloadavg()],
           "cpu_count": os.cpu_count(), "idle_s": idle_s, "load_s": load_s, "targets": TARGETS,
           "empty_loop_floor": floor, "runs": runs}
    print(f"[benchmarks_load] load average {load_before} on {os.cpu_count()} CPUs", flush=True)
    fl = floor["period_error_ms"]
    print(f"[benchmarks_load] machine floor: an empty 100 Hz loop ({floor['scheduling']}) has period error"
          f" p50/p99/max {_tri(fl)} ms, {floor['late_over_0p5ms_fraction'] * 100:.1f} % of periods > 0.5 ms late",
          flush=True)
    for r in runs.values():
        for line in summary(r):
            print("[benchmarks_load] " + line, flush=True)
    return out
