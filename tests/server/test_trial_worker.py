"""The server's tracking of a realtime trial from telemetry frames (TrialManager.on_frame).

The race of a live run: the hub handed over a frame published before the loop attached the
driver (no ``trial`` field) after the trial had started; the manager took it for the trial's
end and fetched the result from a driver still running ("trial ended in state 'running'").
Oracle: a scripted loop whose driver state follows the frames, and the registry read back.
"""

from __future__ import annotations

import time
from pathlib import Path

from server.registry import TERMINAL, TrialRegistry
from server.trial_worker import TrialManager


def wait_status(reg: TrialRegistry, tid: str, timeout_s: float = 10.0) -> dict:
    t_end = time.monotonic() + timeout_s
    rec = reg.get(tid)
    while rec is not None and rec["status"] not in TERMINAL and time.monotonic() < t_end:
        time.sleep(0.01)
        rec = reg.get(tid)
    assert rec is not None
    return rec


def started(tmp_path: Path, after_seq: int) -> tuple[TrialRegistry, TrialManager, str]:
    reg = TrialRegistry(tmp_path / "reg.sqlite")
    mgr = TrialManager(reg, {}, tmp_path / "trials")
    tid = reg.create("t", {"name": "t"}, realtime=True)
    reg.start(tid)
    mgr.realtime_started(tid, after_seq=after_seq)
    return reg, mgr, tid


def test_frame_from_before_the_start_is_not_the_end(tmp_path: Path) -> None:
    driver = {"state": "running"}
    fetched: list[str] = []

    def fetch() -> dict:
        fetched.append(driver["state"])
        return {"ok": True, "state": driver["state"], "result": None, "error": None}

    reg, mgr, tid = started(tmp_path, after_seq=41)
    try:
        mgr.on_frame({"seq": 40, "trial": None}, fetch)          # published before the attach
        mgr.on_frame({"seq": 41, "trial": None}, fetch)          # the frame of the attaching period
        assert mgr.realtime_id == tid
        mgr.on_frame({"seq": 42, "trial": {"name": "t", "progress": 0.5, "status": "running"}}, fetch)
        assert mgr.realtime_id == tid and reg.get(tid)["status"] == "running" and not fetched
        driver["state"] = "cancelled"                            # the loop drops the driver ...
        mgr.on_frame({"seq": 43, "trial": None}, fetch)          # ... and the next frame shows it gone
        assert mgr.realtime_id is None
        rec = wait_status(reg, tid)
        assert rec["status"] == "cancelled" and fetched == ["cancelled"]
    finally:
        mgr.close()
        reg.close()


def test_terminal_status_in_a_frame_ends_the_trial(tmp_path: Path) -> None:
    def fetch() -> dict:
        return {"ok": True, "state": "failed", "result": None, "error": "the system went to estop"}

    reg, mgr, tid = started(tmp_path, after_seq=10)
    try:
        # a fault ends the trial in the loop's own frame handler: the status rides on the frame
        mgr.on_frame({"seq": 5, "trial": {"name": "t", "progress": 0.1, "status": "failed"}}, fetch)
        rec = wait_status(reg, tid)
        assert rec["status"] == "failed" and "estop" in rec["error"]
    finally:
        mgr.close()
        reg.close()
