"""Reliability tests: a real ``emns serve`` (uvicorn subprocess + loop process + twin) on free
127.0.0.1 ports, process probes through /proc, and a figures log.

Every server a test starts is killed in teardown (SIGINT, then SIGKILL).  Measured figures are
printed and appended to ``tests/_artifacts/reliability_figures.jsonl`` (gitignored) — the
source of the table in ``docs/reliability.md``; they are never asserted as hard timings.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parents[2]
FIGURES = Path(os.environ.get("RELIABILITY_FIGURES", ROOT / "tests" / "_artifacts" / "reliability_figures.jsonl"))


def free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def record_figure(test: str, **figures: Any) -> None:
    """Print a test's measured figures and append them to the figures log (JSON lines)."""
    line = {"test": test, "t": time.strftime("%Y-%m-%dT%H:%M:%S"), **figures}
    print(f"\n[reliability] {test}: " + ", ".join(f"{k}={v}" for k, v in figures.items()), flush=True)
    with contextlib.suppress(OSError):
        FIGURES.parent.mkdir(parents=True, exist_ok=True)
        with open(FIGURES, "a") as fh:
            fh.write(json.dumps(line, default=str) + "\n")


# --- /proc probes ---------------------------------------------------------------------------------


def rss_kb(pid: int) -> int:
    """Resident set size (kB) of a process, from /proc/<pid>/status."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise ValueError(f"no VmRSS for pid {pid}")


def n_fds(pid: int) -> int:
    """Open file descriptors of a process (entries of /proc/<pid>/fd)."""
    return len(os.listdir(f"/proc/{pid}/fd"))


def n_threads(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("Threads:"):
            return int(line.split()[1])
    return 0


def pid_alive(pid: int) -> bool:
    """True if the process exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def descendants(pid: int) -> list[int]:
    """Live descendant pids of ``pid`` (ppid chains through /proc)."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z":
            parent[int(d)] = int(fields[1])
    out, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out.extend(kids)
        frontier.extend(kids)
    return out


def group_members(pgid: int) -> list[int]:
    """Live processes of a process group (a server started with ``start_new_session`` leads its
    own group, so its children — loop, batch workers, resource tracker — stay findable after it
    died and they were re-parented)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(d))
    return out


def shm_segments() -> set[str]:
    """Names of POSIX shared-memory segments (/dev/shm)."""
    try:
        return set(os.listdir("/dev/shm"))
    except OSError:
        return set()


def wait_for(pred: Callable[[], Any], timeout_s: float, poll_s: float = 0.02, what: str = "condition") -> Any:
    """Poll ``pred`` until truthy (returns its value) or raise after ``timeout_s``."""
    t_end = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > t_end:
            raise AssertionError(f"{what} not met within {timeout_s} s")
        time.sleep(poll_s)


# --- the server -----------------------------------------------------------------------------------


def base_overlay(fault_injection: bool) -> dict:
    """The reliability tests' overlay: the twin's pose sensor (no image rendering) keeps the loop
    light on a shared 2-core machine; overrun latching is relaxed so that a loaded machine does not
    latch a fault in the middle of a functional test (timing is measured and printed instead)."""
    return {
        "server": {"allow_fault_injection": fault_injection, "claim_timeout_s": 5.0, "viser_enabled": False},
        "loop": {"pose_source": "twin_pose"},
        "safety": {"overrun_fault_count": 100, "stall_fault_periods": 50.0},
        "twin": {"amplifier": {"watchdog_ms": 500.0}},
    }


def deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class Server:
    """``python -m server.cli serve`` on free ports with an overlay, in its own process group."""

    def __init__(self, tmp: Path, overlay: dict | None = None, *, fault_injection: bool = True,
                 env: dict[str, str] | None = None, record_dir: Path | None = None, log_level: str = "info",
                 settle_claim: bool = True, api_key: str | None = None) -> None:
        self.tmp = tmp
        tmp.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.record_dir = record_dir or tmp / "rec"
        self.overlay = deep_merge(base_overlay(fault_injection), overlay or {})
        self.overlay_path = tmp / "overlay.yaml"
        self.overlay_path.write_text(yaml.safe_dump(self.overlay))
        self.log_path = tmp / "server.log"
        self.api_key = api_key
        self._log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop/kill)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--config", str(self.overlay_path), "--port",
             str(self.port), "--record-dir", str(self.record_dir), "--no-viser", "--log-level", log_level],
            cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True,
            env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
        self.pid = self.proc.pid
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws = f"ws://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.url, timeout=10.0)
        try:
            self._wait_up(settle_claim)
        except BaseException:
            self.kill()
            raise

    def _wait_up(self, settle_claim: bool, timeout_s: float = 120.0) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited ({self.proc.returncode}):\n{self.read_log()}")
            try:
                r = self.http.get("/api/health")
                up = r.status_code == 200 and r.json()["loop"]["alive"]
                if up and self.http.get("/api/state").status_code == 200:
                    time.sleep(1.0)      # the loop's start-up transient (arm delay) passes
                    if settle_claim:     # start from a clean, unlatched state
                        self.release(self.claim("fixture"))
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server did not come up:\n{self.read_log()}")

    # -- lifecycle --
    def read_log(self, tail: int = 4000) -> str:
        return self.log_path.read_text(errors="replace")[-tail:]

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL the server process only (its loop process must notice and exit by itself)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)
        self._close()

    def stop(self) -> None:
        """SIGINT (graceful: the loop zeroes currents, the recording is finished), then SIGKILL."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._close()

    def reap_group(self) -> None:
        """Last resort in teardown: SIGKILL whatever is left in this server's process group."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signal.SIGKILL)

    def _close(self) -> None:
        self.http.close()
        if not self._log.closed:
            self._log.close()

    # -- helpers --
    def headers(self, token: str | None = None) -> dict[str, str]:
        h = {}
        if token is not None:
            h["Authorization"] = f"Bearer {token}"
        if self.api_key is not None:
            h["X-API-Key"] = self.api_key
        return h

    def claim(self, name: str = "tester", clear_faults: bool = True) -> str:
        r = self.http.post("/api/operator/claim", json={"name": name}, headers=self.headers())
        assert r.status_code == 200, r.text
        token = r.json()["token"]
        if clear_faults and self.state()["state"] in ("fault", "estop"):
            assert self.http.post("/api/reset", headers=self.headers(token)).status_code == 200
            self.wait_state(lambda f: f["state"] not in ("fault", "estop"))
        return token

    def release(self, token: str) -> None:
        self.http.post("/api/operator/release", headers=self.headers(token))

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def health(self) -> dict:
        return self.http.get("/api/health").json()

    def loop_pid(self) -> int:
        return self.health()["loop"]["pid"]

    def wait_state(self, pred: Callable[[dict], bool], timeout_s: float = 5.0) -> dict:
        t_end = time.monotonic() + timeout_s
        f = self.state()
        while time.monotonic() < t_end:
            if pred(f):
                return f
            time.sleep(0.02)
            f = self.state()
        raise AssertionError(f"condition not met within {timeout_s} s; last frame: {json.dumps(f)[:1500]}")

    def knobs(self, clear: bool = False, **set_: Any) -> None:
        r = self.http.post("/api/debug/fault_knobs", json={"clear": clear, "set": set_})
        assert r.status_code == 200, r.text

    def proc_figures(self) -> dict[str, int]:
        """RSS (kB), fds and threads of the server and its loop process."""
        lp = self.loop_pid()
        return {"server_rss_kb": rss_kb(self.pid), "server_fds": n_fds(self.pid), "server_threads": n_threads(self.pid),
                "loop_rss_kb": rss_kb(lp), "loop_fds": n_fds(lp)}


@pytest.fixture
def make_server(tmp_path: Path) -> Iterator[Callable[..., Server]]:
    """Factory of servers for one test; every one is stopped (and its group reaped) in teardown."""
    started: list[Server] = []

    def make(name: str = "srv", **kw: Any) -> Server:
        s = Server(tmp_path / f"{name}{len(started)}", **kw)
        started.append(s)
        return s

    try:
        yield make
    finally:
        for s in started:
            with contextlib.suppress(Exception):
                s.stop()
            s.reap_group()


# --- clients ----------------------------------------------------------------------------------------


class Telemetry:
    """A /ws/telemetry client that acks every frame and keeps them (own thread, bounded list)."""

    def __init__(self, server: Server, credit: int = 4, keep: int = 20000) -> None:
        self.ws = connect(f"{server.ws}/ws/telemetry?credit={credit}", open_timeout=10)
        self.frames: list[dict] = []
        self.keep = keep
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:
                return
            f = json.loads(raw)
            if f.get("type") == "telemetry":
                f["_rx"] = time.time()
                self.frames.append(f)
                if len(self.frames) > self.keep:
                    del self.frames[: len(self.frames) - self.keep]
                with contextlib.suppress(Exception):
                    self.ws.send(json.dumps({"type": "ack", "seq": f["seq"]}))

    def first(self, pred: Callable[[dict], bool], since_wall: float = 0.0) -> dict | None:
        for f in list(self.frames):
            if f["loop_wall_t"] >= since_wall and pred(f):
                return f
        return None

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(Exception):
            self.ws.close()
        self._t.join(2)


def operator_ws(server: Server, token: str):
    ws = connect(f"{server.ws}/ws/operator?token={token}", open_timeout=10)
    hello = json.loads(ws.recv(timeout=5))
    assert hello["type"] == "hello", hello
    return ws


def ws_send(ws, msg: dict | str, timeout_s: float = 5.0) -> dict:
    ws.send(msg if isinstance(msg, str) else json.dumps(msg))
    return json.loads(ws.recv(timeout=timeout_s))


class Driver:
    """An operator that keeps the deadman pressed at ~40 Hz from its own thread (every ack kept,
    with its round trip ``_rtt_ms``; a wrong ``seq`` is an error)."""

    def __init__(self, server: Server, token: str, torque_norm: tuple[float, float] = (0.0, 0.0)) -> None:
        self.ws = operator_ws(server, token)
        self.torque_norm = list(torque_norm)
        self.acks: list[dict] = []
        self.errors: list[str] = []
        self.seq = 1000
        self._stop = threading.Event()
        self._t: threading.Thread | None = None

    def send(self, msg: dict) -> dict:
        return ws_send(self.ws, msg)

    def start(self) -> Driver:
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.seq += 1
            t0 = time.perf_counter()
            try:
                a = ws_send(self.ws, {"type": "command", "seq": self.seq, "enable": True,
                                      "torque_norm": self.torque_norm})
            except Exception as exc:
                self.errors.append(f"{type(exc).__name__}: {exc}")
                return
            a["_rtt_ms"] = (time.perf_counter() - t0) * 1e3
            if a.get("seq") != self.seq:
                self.errors.append(f"ack seq {a.get('seq')} for command {self.seq}")
            self.acks.append(a)
            time.sleep(0.025)

    def stop(self) -> None:
        self._stop.set()
        if self._t is not None:
            self._t.join(3)

    def close(self) -> None:
        self.stop()
        with contextlib.suppress(Exception):
            self.ws.close()
