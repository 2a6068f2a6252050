"""One harness for a real ``emns serve``: a subprocess on 127.0.0.1 with free ports and a config
overlay, ready when ``/api/health`` says the loop is alive, stopped with no orphan process; a
telemetry client, an operator, claim helpers and ``/proc`` probes.

Used by every live suite (``tests/server``, ``tests/reliability``, ``tests/web``), by
``scripts/soak.py`` and by the live-loop benchmark (``benchmarks/server.py``).  It imports no
pytest, so scripts can use it.

The overlay policy
------------------
Every server started here gets :data:`LOADED_MACHINE` under the caller's overlay.  It relaxes the
supervisor's *timing* faults, and nothing else, because the suites run on a shared 2-core machine
(CI, or ~8 agents) where a 100+ ms scheduling gap is ordinary, and what they test is the server's
paths, not the loop's timing (that is ``benchmarks/server.py``'s job, which counts the faults the
default thresholds would have raised):

- ``safety.overrun_fault_count`` 10 → 100: a burst of overruns does not latch a fault mid-test;
- ``safety.stall_fault_periods`` 5 → 50: a stall must last 0.5 s (not 50 ms) to fault; the stall
  path itself is tested with an injected 1 s stall (``tests/reliability/test_faults.py``);
- ``twin.amplifier.watchdog_ms`` 50 → 500: the twin amplifier's command watchdog waits as long as
  the stall fault does, so a scheduling gap is not a coil fault either;
- ``safety.pose_loss_ms`` 100 → 400: a gap also ages the pose; pose loss itself is tested with a
  dropped or frozen camera (here, in ``tests/reliability`` and in ``tests/control``).

Functional choices (pose source, fault-injection endpoint, viser, claim timeout) are arguments of
:class:`Server`, not part of the policy.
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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import yaml
from websockets.sync.client import connect

from control.config import deep_merge

ROOT = Path(__file__).resolve().parents[1]
FIGURES = Path(os.environ.get("RELIABILITY_FIGURES", ROOT / "tests" / "_artifacts" / "reliability_figures.jsonl"))

#: The one tolerant-timing overlay of every live suite (see the module docstring for why).
LOADED_MACHINE: dict[str, Any] = {
    "safety": {"overrun_fault_count": 100, "stall_fault_periods": 50.0, "pose_loss_ms": 400.0},
    "twin": {"amplifier": {"watchdog_ms": 500.0}},
}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred: Callable[[], Any], timeout_s: float, poll_s: float = 0.02, what: str = "condition") -> Any:
    """Poll ``pred`` until truthy (returns its value) or raise AssertionError after ``timeout_s``."""
    t_end = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > t_end:
            raise AssertionError(f"{what} not met within {timeout_s} s")
        time.sleep(poll_s)


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


# --- /proc probes (Linux) -----------------------------------------------------------------------


def _stat_fields(pid: int) -> list[str]:
    """Fields of /proc/<pid>/stat after the command name (state is [0], ppid [1], pgrp [2])."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def _status_value(pid: int, key: str) -> int | None:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return None


def rss_kb(pid: int) -> int:
    """Resident set size (kB) of a process."""
    v = _status_value(pid, "VmRSS")
    if v is None:
        raise ValueError(f"no VmRSS for pid {pid}")
    return v


def n_threads(pid: int) -> int:
    return _status_value(pid, "Threads") or 0


def n_fds(pid: int) -> int:
    """Open file descriptors of a process."""
    return len(os.listdir(f"/proc/{pid}/fd"))


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (NaN if it is gone)."""
    try:
        f = _stat_fields(pid)
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def pid_alive(pid: int) -> bool:
    """True if the process exists and is not a zombie."""
    try:
        return _stat_fields(pid)[0] != "Z"
    except OSError:
        return False


def group_members(pgid: int) -> list[int]:
    """Live processes of a process group (a server leads its own, so its children -- loop, batch
    workers, resource tracker -- stay findable after it died and they were re-parented)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError):
            f = _stat_fields(int(d))
            if f[0] != "Z" and int(f[2]) == pgid:
                out.append(int(d))
    return out


def shm_segments() -> set[str]:
    """Names of POSIX shared-memory segments (/dev/shm)."""
    try:
        return set(os.listdir("/dev/shm"))
    except OSError:
        return set()


def record_figure(test: str, **figures: Any) -> None:
    """Print measured figures and append them to the figures log (JSON lines, gitignored) -- the
    source of the tables in ``docs/reliability.md``; never asserted as hard timings."""
    line = {"test": test, "t": time.strftime("%Y-%m-%dT%H:%M:%S"), **figures}
    print(f"\n[reliability] {test}: " + ", ".join(f"{k}={v}" for k, v in figures.items()), flush=True)
    with contextlib.suppress(OSError):
        FIGURES.parent.mkdir(parents=True, exist_ok=True)
        with open(FIGURES, "a") as fh:
            fh.write(json.dumps(line, default=str) + "\n")


def recorded_frames(path: Path | str, t_from: float = 0.0, t_to: float = float("inf")) -> list[tuple[float, dict]]:
    """(wall time s, frame) of every /telemetry frame of an MCAP recording in [t_from, t_to]
    (tolerates the truncated tail of a recording still being written)."""
    from control.recording import read_messages

    return [(t_ns * 1e-9, m) for _, t_ns, m in read_messages(path, {"/telemetry"}) if t_from <= t_ns * 1e-9 <= t_to]


def recorded_through(path: Path | str, t_reach: float, t_from: float = 0.0, write_timeout_s: float = 60.0,
                     max_reads: int = 20) -> list[tuple[float, dict]]:
    """:func:`recorded_frames` from ``t_from`` once the recording holds a frame published at or
    after wall time ``t_reach``.  Reading a recording parses every record (an 8000-frame one took
    100 s at load 18, and held up the reader's other threads -- a test's deadman driver -- for up
    to 9 s), so it is read only after the file was written at or after ``t_reach`` (the file's
    time, a cheap poll), and again only after a newer write; how long a read takes is not bounded
    (the machine's speed is not under test), the recorder is: a write within ``write_timeout_s``,
    the frame within ``max_reads`` writes (the recorder flushes every 0.5 s)."""
    path = Path(path)

    def written_after(t_s: float) -> float:
        return wait_for(lambda: (m := path.stat().st_mtime if path.exists() else 0.0) > t_s and m,
                        write_timeout_s, 0.1, f"a write of {path.name} after {t_s:.3f}")

    seen = written_after(t_reach)
    for _ in range(max_reads):
        fr = recorded_frames(path, t_from)
        if fr and fr[-1][0] >= t_reach:
            return fr
        seen = written_after(seen)
    raise AssertionError(f"{path.name}: no frame published at or after {t_reach:.3f} in {max_reads} writes after it")


# --- the server ---------------------------------------------------------------------------------


class Server:
    """``python -m server.cli serve`` in its own process group, on free ports, with
    :data:`LOADED_MACHINE` under ``overlay``.  Ready on return (loop alive, first frame out)."""

    def __init__(self, tmp: Path, overlay: dict | None = None, *, pose_source: str | None = "twin_pose",
                 fault_injection: bool = True, viser: bool = False, foxglove: bool = False,
                 claim_timeout_s: float | None = 5.0,
                 record_dir: Path | None = None, log_level: str = "info", env: dict[str, str] | None = None,
                 api_key: str | None = None, settle_claim: bool = True, config_files: list[Path] | None = None,
                 ready_timeout_s: float = 120.0, wait_timeout_s: float = 5.0) -> None:
        self.tmp = Path(tmp)
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.port, self.viser_port = free_port(), free_port()
        self.foxglove_port = free_port() if foxglove else 0
        self.record_dir = record_dir or self.tmp / "rec"
        base: dict[str, Any] = {"server": {"allow_fault_injection": fault_injection, "viser_enabled": viser}}
        if claim_timeout_s is not None:
            base["server"]["claim_timeout_s"] = claim_timeout_s
        if pose_source is not None:      # the twin's pose sensor (no rendering) keeps a shared machine free
            base["loop"] = {"pose_source": pose_source}
        self.overlay = deep_merge(deep_merge(LOADED_MACHINE, base), overlay or {})
        self.overlay_path = self.tmp / "overlay.yaml"
        self.overlay_path.write_text(yaml.safe_dump(self.overlay))
        self.log_path = self.tmp / "server.log"
        self.api_key = api_key
        self.wait_timeout_s = wait_timeout_s      # wait_state's default patience
        cfg = [a for f in (config_files or []) for a in ("--config", str(f))]
        self._log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop/kill)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", *cfg, "--config", str(self.overlay_path),
             "--port", str(self.port), "--viser-port", str(self.viser_port), "--record-dir", str(self.record_dir),
             "--foxglove-port", str(self.foxglove_port), "--log-level", log_level, *([] if viser else ["--no-viser"])],
            cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True,
            env={**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1", **(env or {})})
        self.pid = self.proc.pid
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws = f"ws://127.0.0.1:{self.port}"
        # no default headers (auth is per call); a long timeout: a loop restart on a loaded machine has
        # taken > 10 s (what the tests time is not the REST round trip)
        self.http = httpx.Client(base_url=self.url, timeout=60.0)
        try:
            self._wait_ready(ready_timeout_s)
            if settle_claim:     # start from a clean, unlatched state (a start-up transient may fault)
                self.release(self.claim("harness"))
        except BaseException:
            self.kill()
            self.reap_group()
            raise

    def _wait_ready(self, timeout_s: float) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"emns serve exited ({self.proc.returncode}):\n{self.read_log()}")
            with contextlib.suppress(httpx.HTTPError, ValueError, KeyError):
                h = self.http.get("/api/health")
                if h.status_code == 200 and h.json()["loop"]["alive"] and self.state().get("seq", 0) > 0:
                    return
            time.sleep(0.2)
        raise RuntimeError(f"emns serve not ready within {timeout_s} s:\n{self.read_log()}")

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

    def stop(self, timeout_s: float = 20.0) -> list[int]:
        """SIGINT (graceful: the loop zeroes currents, the recording is finished), SIGKILL after
        ``timeout_s``; then SIGKILL what is left of the process group.  Returns the pids that were
        still in the group after the graceful stop (an empty list: no orphans)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._close()
        left: list[int] = []
        with contextlib.suppress(AssertionError):
            wait_for(lambda: not group_members(self.pid), 5.0, 0.1)
        left = group_members(self.pid)
        self.reap_group()
        return left

    def reap_group(self) -> None:
        """SIGKILL whatever is left in this server's process group."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signal.SIGKILL)

    def _close(self) -> None:
        self.http.close()
        if not self._log.closed:
            self._log.close()

    # -- REST helpers --
    def headers(self, token: str | None = None) -> dict[str, str]:
        h = {}
        if token is not None:
            h["Authorization"] = f"Bearer {token}"
        if self.api_key is not None:
            h["X-API-Key"] = self.api_key
        return h

    def get(self, path: str) -> Any:
        """GET ``path``; its JSON body (raises on a 4xx/5xx)."""
        r = self.http.get(path)
        r.raise_for_status()
        return r.json()

    def post(self, path: str, body: dict | None = None, token: str | None = None) -> Any:
        """POST ``body`` as JSON; the JSON reply (raises on a 4xx/5xx)."""
        r = self.http.post(path, json=body, headers=self.headers(token))
        r.raise_for_status()
        return r.json() if r.content else {}

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def health(self) -> dict:
        return self.http.get("/api/health").json()

    def loop_pid(self) -> int:
        return self.health()["loop"]["pid"]

    def wait_state(self, pred: Callable[[dict], bool], timeout_s: float | None = None,
                   what: str = "condition") -> dict:
        """Poll /api/state until ``pred(frame)`` (for ``timeout_s``, default ``wait_timeout_s``); the
        frame.  AssertionError with the last frame."""
        timeout_s = self.wait_timeout_s if timeout_s is None else timeout_s
        t_end = time.monotonic() + timeout_s
        f: dict = {}
        while True:
            with contextlib.suppress(httpx.HTTPError, ValueError):
                f = self.state()
                if pred(f):
                    return f
            if time.monotonic() > t_end:
                raise AssertionError(f"{what} not met within {timeout_s} s; last frame: {json.dumps(f)[:1500]}")
            time.sleep(0.02)

    def wait_trial(self, tid: str, pred: Callable[[dict], bool], timeout_s: float = 60.0,
                   what: str = "trial condition") -> dict:
        """Poll GET /api/trials/{tid} until ``pred(record)``; the record."""
        rec: dict = {}

        def check() -> bool:
            nonlocal rec
            rec = self.http.get(f"/api/trials/{tid}").json()
            return pred(rec)

        try:
            wait_for(check, timeout_s, 0.1, what)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; last record: {json.dumps(rec)[:1500]}") from None
        return rec

    def claim(self, name: str = "tester", clear_faults: bool = True) -> str:
        """Claim the console; with ``clear_faults`` a latched fault/e-stop is reset first."""
        r = self.http.post("/api/operator/claim", json={"name": name}, headers=self.headers())
        assert r.status_code == 200, r.text
        token = r.json()["token"]
        if clear_faults and self.state()["state"] in ("fault", "estop"):
            assert self.http.post("/api/reset", headers=self.headers(token)).status_code == 200
            self.wait_state(lambda f: f["state"] not in ("fault", "estop"), what="reset")
        return token

    def release(self, token: str) -> None:
        self.http.post("/api/operator/release", headers=self.headers(token))

    def knobs(self, clear: bool = False, **set_: Any) -> None:
        """Set (or clear) the twin's fault knobs (needs ``fault_injection``)."""
        r = self.http.post("/api/debug/fault_knobs", json={"clear": clear, "set": set_})
        assert r.status_code == 200, r.text

    def proc_figures(self) -> dict[str, int]:
        """RSS (kB), fds and threads of the server and its loop process."""
        lp = self.loop_pid()
        return {"server_rss_kb": rss_kb(self.pid), "server_fds": n_fds(self.pid), "server_threads": n_threads(self.pid),
                "loop_rss_kb": rss_kb(lp), "loop_fds": n_fds(lp)}


# --- clients --------------------------------------------------------------------------------------


class Telemetry:
    """A /ws/telemetry client that acks every frame and keeps the newest ``keep`` (own thread);
    each kept frame carries its receive wall time as ``_rx``."""

    def __init__(self, server: Server, credit: int = 4, keep: int = 20000) -> None:
        self.ws = connect(f"{server.ws}/ws/telemetry?credit={credit}", open_timeout=10, max_size=2**22)
        self.frames: list[dict] = []
        self.keep = keep
        self._lock = threading.Lock()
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
            if f.get("type") != "telemetry":
                continue
            f["_rx"] = time.time()
            with self._lock:
                self.frames.append(f)
                if len(self.frames) > self.keep:
                    del self.frames[: len(self.frames) - self.keep]
            with contextlib.suppress(Exception):
                self.ws.send(json.dumps({"type": "ack", "seq": f["seq"]}))

    def snapshot(self) -> list[dict]:
        with self._lock:
            return list(self.frames)

    def since(self, t_wall: float) -> list[dict]:
        """Frames the loop published at or after wall time ``t_wall``."""
        return [f for f in self.snapshot() if f["loop_wall_t"] >= t_wall]

    def first(self, pred: Callable[[dict], bool], since_wall: float = 0.0) -> dict | None:
        return next((f for f in self.since(since_wall) if pred(f)), None)

    def wait(self, pred: Callable[[list[dict]], Any], timeout_s: float = 10.0, what: str = "telemetry") -> Any:
        """Wait until ``pred(frames so far)`` is truthy; its value."""
        return wait_for(lambda: pred(self.snapshot()), timeout_s, 0.02, what)

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(Exception):
            self.ws.close()
        self._t.join(2)


def operator_ws(server: Server, token: str):
    """An operator websocket past its ``hello``."""
    ws = connect(f"{server.ws}/ws/operator?token={token}", open_timeout=10)
    hello = json.loads(ws.recv(timeout=5))
    assert hello["type"] == "hello", hello
    return ws


def ws_send(ws, msg: dict | str, timeout_s: float = 5.0) -> dict:
    """Send one message, return the next reply."""
    ws.send(msg if isinstance(msg, str) else json.dumps(msg))
    return json.loads(ws.recv(timeout=timeout_s))


def abrupt_close(ws) -> None:
    """Drop a client connection without a close handshake (TCP FIN/RST)."""
    with contextlib.suppress(OSError):
        ws.socket.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        ws.socket.close()


class Presence:
    """An operator console that stays open: pings on its own /ws/operator every ``every_s`` (each
    message refreshes the claim), from its own thread, until closed.  A context manager."""

    def __init__(self, server: Server, token: str, every_s: float = 0.5) -> None:
        self.ws = operator_ws(server, token)
        self.every_s = every_s
        self.pongs = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(self.every_s):
            seq += 1
            try:
                if ws_send(self.ws, {"type": "ping", "seq": seq}).get("type") == "pong":
                    self.pongs += 1
            except Exception:
                return

    def close(self) -> None:
        self._stop.set()
        self._t.join(5)
        with contextlib.suppress(Exception):
            self.ws.close()

    def __enter__(self) -> Presence:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


ACK_TIMEOUT_S = 30.0   # a driver's wait for one ack before it gives up (and its claim lapses)


class Driver:
    """An operator that keeps the deadman pressed at 40 Hz from its own thread, at a fixed
    cadence as the console does (``web/app.js`` sends every 20 ms and never waits for a reply):
    the heartbeat does not slow down when the acks' round trip grows (on a loaded machine it has
    taken > 600 ms, and a driver that waited for each ack let the deadman lapse mid-test).  A
    second thread reads the acks (every ack kept, with its round trip ``_rtt_ms``; an ack that
    is not for the oldest unanswered command is an error)."""

    PERIOD_S = 0.025

    def __init__(self, server: Server, token: str, torque_norm: tuple[float, float] = (0.0, 0.0)) -> None:
        self.ws = operator_ws(server, token)
        self.torque_norm = list(torque_norm)
        self.acks: list[dict] = []
        self.errors: list[str] = []
        self.seq = 1000
        self._sent: dict[int, float] = {}      # unanswered commands: seq -> send time (perf_counter)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t: threading.Thread | None = None
        self._rx: threading.Thread | None = None

    def send(self, msg: dict) -> dict:
        """One message and its reply (before ``start`` or after ``stop``)."""
        return ws_send(self.ws, msg)

    def start(self) -> Driver:
        self._rx = threading.Thread(target=self._read, daemon=True)
        self._t = threading.Thread(target=self._run, daemon=True)
        self._rx.start()
        self._t.start()
        return self

    def _oldest_wait_s(self) -> float:
        return time.perf_counter() - min(self._sent.values()) if self._sent else 0.0

    def _run(self) -> None:
        t_next = time.perf_counter()
        while not self._stop.is_set():
            with self._lock:
                if self._oldest_wait_s() > ACK_TIMEOUT_S:
                    self.errors.append(f"no ack for command {min(self._sent)} in {ACK_TIMEOUT_S:.0f} s")
                    return
                self.seq += 1
                self._sent[self.seq] = time.perf_counter()
                msg = {"type": "command", "seq": self.seq, "enable": True, "torque_norm": list(self.torque_norm)}
            try:
                self.ws.send(json.dumps(msg))
            except Exception as exc:
                self.errors.append(f"{type(exc).__name__}: {exc}")
                return
            t_next = max(t_next + self.PERIOD_S, time.perf_counter())   # a late tick is not caught up in a burst
            self._stop.wait(t_next - time.perf_counter())

    def _read(self) -> None:
        while True:
            with self._lock:
                sender_done = self._t is None or not self._t.is_alive()
                if self._stop.is_set() and sender_done and (not self._sent or self._oldest_wait_s() > ACK_TIMEOUT_S):
                    return
            try:
                a = json.loads(self.ws.recv(timeout=0.2))
            except TimeoutError:
                continue
            except Exception as exc:
                if not self._stop.is_set():
                    self.errors.append(f"{type(exc).__name__}: {exc}")
                return
            with self._lock:
                seq, oldest = a.get("seq"), min(self._sent) if self._sent else None
                if seq != oldest:
                    self.errors.append(f"ack seq {seq} while command {oldest} was the oldest unanswered")
                t_sent = self._sent.pop(seq, None)
                if t_sent is not None:
                    a["_rtt_ms"] = (time.perf_counter() - t_sent) * 1e3
                self.acks.append(a)

    def stop(self) -> None:
        """Stop sending and wait for the acks of the commands in flight (the socket is quiet after)."""
        self._stop.set()
        if self._t is not None:
            self._t.join(3)
        if self._rx is not None:
            self._rx.join(ACK_TIMEOUT_S + 1)

    def close(self) -> None:
        self.stop()
        with contextlib.suppress(Exception):
            self.ws.close()
