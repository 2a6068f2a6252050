"""The server process SIGKILLed mid-recording, with trials queued, running and done and an operator
driving.  What must hold (docs/architecture.md §6): the loop process and the batch workers do not outlive the
server (no orphan keeps driving a coil or burning a core), the live recording reads back every
frame up to its last flush (≤ 1 s before the kill, consecutive ``seq``), the operator commands
acknowledged before that flush are in it, and a server restarted on the same record directory
lists every trial id that was acknowledged — finished ones with their metrics, interrupted ones
marked failed.
"""

from __future__ import annotations

import itertools
import signal
import subprocess
import sys
import time
from pathlib import Path

from control.recording import read_messages
from tests.harness import ROOT, Driver, Server, group_members, record_figure, shm_segments, wait_for

SPEC = {"name": "kill_probe", "tip_distance_m": 0.437, "pose_source": "twin_pose",
        "reference": {"axis": "alpha", "amplitude_deg": 3.0, "frequency_hz": 0.75}, "realtime": False}


def describe(pid: int) -> str:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:200]
        ppid = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1]
    except OSError:
        return f"{pid} (gone)"
    return f"{pid} ppid {ppid}: {cmd}"


def test_server_sigkill_mid_recording(make_server) -> None:
    a: Server = make_server("a", overlay={"server": {"batch_trial_workers": 2}})
    rec_dir = a.record_dir
    post = lambda spec: a.http.post("/api/trials", json=spec, headers=a.headers())  # noqa: E731
    done_ids = []
    for k in range(2):
        r = post({**SPEC, "name": f"short_{k}", "duration_s": 0.5})
        assert r.status_code == 200, r.text
        done_ids.append(r.json()["id"])
    wait_for(lambda: all(a.http.get(f"/api/trials/{t}").json()["status"] == "done" for t in done_ids), 120.0,
             poll_s=0.3, what="short trials done")
    long_id = post({**SPEC, "name": "long", "duration_s": 600.0}).json()["id"]
    wait_for(lambda: a.http.get(f"/api/trials/{long_id}").json()["status"] == "running", 60.0, poll_s=0.2,
             what="long trial running")
    # an operator drives while the server dies
    token = a.claim("kill")
    drv = Driver(a, token, (0.03, 0.02))
    assert drv.send({"type": "mode", "mode": "manual"})["ok"]
    drv.start()
    time.sleep(2.0)
    # the kill lands while the second worker is still starting up (spawn + imports take seconds)
    fresh_id = post({**SPEC, "name": "fresh", "duration_s": 600.0}).json()["id"]
    wait_for(lambda: a.http.get(f"/api/trials/{fresh_id}").json()["status"] == "running", 30.0, poll_s=0.05,
             what="fresh trial running")
    queued_ids = [post({**SPEC, "name": f"queued_{k}", "duration_s": 1.0}).json()["id"] for k in range(2)]
    acked = {*done_ids, long_id, fresh_id, *queued_ids}
    h = a.health()
    rec_path = Path(h["recording"])
    loop_pid = h["loop"]["pid"]
    members = group_members(a.pid)
    member_desc = [describe(p) for p in members]
    assert loop_pid in members and len(members) >= 4, member_desc  # server, loop, 2 batch workers (+ tracker)
    ring_shm = {line.split("/dev/shm/")[1].strip() for line in Path(f"/proc/{loop_pid}/maps").read_text().splitlines()
                if "/dev/shm/" in line}
    assert ring_shm, "the loop maps no shared-memory ring"
    # (an ack the server gave a command superseded by a newer one in its queue: never sent to the loop)
    acks_before = [(x["server_t"], x["seq"]) for x in list(drv.acks) if not x.get("superseded")]
    t_kill = time.time()
    a.proc.send_signal(signal.SIGKILL)
    a.proc.wait(10)
    drv.close()
    # nothing of the dead server keeps running
    t_end = time.monotonic() + 30.0     # a worker still importing (seconds under load) exits when it can
    while group_members(a.pid) and time.monotonic() < t_end:
        time.sleep(0.05)
    orphan_s = time.time() - t_kill
    left = group_members(a.pid)
    assert not left, (f"processes outlived the killed server (loop pid {loop_pid}): {[describe(p) for p in left]}; "
                      f"before: {member_desc}")
    a._close()
    # the recording: readable, frames consecutive up to the last flush, ≤ 1 s before the kill
    msgs = list(read_messages(rec_path))
    tele = [(t * 1e-9, m) for c, t, m in msgs if c == "/telemetry"]
    seqs = [m["seq"] for _, m in tele]
    assert len(tele) > 100
    gaps = [(x, y) for x, y in itertools.pairwise(seqs) if y != x + 1]
    assert not gaps or h["frames"]["missed"] > 0, gaps[:5]      # only frames the hub itself reported missed
    loss_s = t_kill - tele[-1][0]
    assert loss_s <= 1.0, loss_s
    cmd_seqs = {m["command"].get("seq") for c, _, m in msgs if c == "/commands" and m["source"] == "operator"}
    old_acks = [seq for t, seq in acks_before if t < tele[-1][0] - 0.05]
    assert old_acks and all(seq in cmd_seqs for seq in old_acks), set(old_acks) - cmd_seqs
    # a new server on the same record directory: every acknowledged trial id is there
    b: Server = make_server("b", record_dir=rec_dir)
    listed = {t["id"]: t for t in b.http.get("/api/trials").json()}
    assert acked <= set(listed), acked - set(listed)
    for t in done_ids:
        assert listed[t]["status"] == "done" and listed[t]["metrics"]["samples"] > 0
        assert b.http.get(f"/api/trials/{t}/timeseries").status_code == 200
    for t in [long_id, fresh_id, *queued_ids]:
        assert listed[t]["status"] == "failed" and "interrupted" in listed[t]["error"], listed[t]
    b.stop()
    shm_left = ring_shm & shm_segments()                 # the dead server's frame ring was unlinked
    record_figure("kill_server_mid_recording", frames_recorded=len(tele), seq_gaps=len(gaps),
                  hub_missed=h["frames"]["missed"], recording_loss_s=round(loss_s, 3),
                  acked_commands_checked=len(old_acks), processes_in_group_before=len(members),
                  all_children_gone_s=round(orphan_s, 2), trials_acked=len(acked),
                  trials_listed_after_restart=len(acked & set(listed)),
                  ring_shm_left=sorted(shm_left))
    assert not shm_left, shm_left


def test_batch_worker_exits_when_its_server_died_during_its_start_up() -> None:
    """The parent pid is the spawner's, not whoever adopted the worker: a worker whose server is
    already gone when its watcher starts exits at once (regression: it ran on as an orphan)."""
    code = ("import os, sys, time\n"
            "from server.trial_worker import _exit_with_parent\n"
            "_exit_with_parent(parent_pid=os.getppid() + 10**6)\n"  # a parent that is not (any more) ours
            "time.sleep(10)\n"
            "sys.exit(0)\n")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=60, capture_output=True)
    assert r.returncode == 3, r.stderr.decode()[-500:]
    assert time.monotonic() - t0 < 10.0
