"""Fault matrix on a running ``emns serve`` (twin, ``server.allow_fault_injection: true``).

Every fault is injected while an operator drives (deadman held at ~40 Hz, currents of several
amperes).  Each test asserts the safe state docs/architecture.md §6 prescribes — the state, zero commanded
currents and torque, latched until an explicit reset where §6 says so — and measures, from the
server's own live recording (every frame the loop published, stamped with the loop's wall
clock), the time from the injection to the safe state and to zero commanded currents.  The
figures are printed and logged (``docs/reliability.md``), never asserted as hard timings.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.harness import Driver, Presence, Server, pid_alive, record_figure, recorded_through, wait_for, ws_send


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # the pose-loss limit is part of what these tests measure (detection time): the default 100 ms,
    # not the harness's loaded-machine 400 ms
    s = Server(Path(tmp_path_factory.mktemp("faults")), {"safety": {"pose_loss_ms": 100.0}}, fault_injection=True,
               log_level="warning")
    try:
        yield s
    finally:
        s.stop()
        s.reap_group()


def first(frames: list[tuple[float, dict]], t0: float, pred: Callable[[dict], bool]) -> tuple[float, dict] | None:
    for w, f in frames:
        if w >= t0 and pred(f):
            return w, f
    return None


def zero_cmd(f: dict) -> bool:
    return all(x == 0 for x in f["currents"]["cmd"]) and all(x == 0 for x in f["torque"]["cmd_body_nm"])


def max_abs(xs: list[float]) -> float:
    return max(abs(x) for x in xs)


class Session:
    """One fault test: claim, manual mode, a driver holding the deadman with a steady torque
    (3 %/2 % of the maximum: ~6 A on coil 0 at the 437 mm tip in water, the tip at rest ~10°/14°)."""

    def __init__(self, s: Server, torque_norm: tuple[float, float] = (0.03, 0.02), mode: str = "manual") -> None:
        self.s = s
        s.knobs(clear=True)
        self.token = s.claim("faults")
        self.drv = Driver(s, self.token, torque_norm)
        assert self.drv.send({"type": "mode", "mode": mode, "seq": 1})["ok"]
        self.drv.start()
        self.rec = s.health()["recording"]
        f = s.wait_state(lambda f: f["state"] == "running" and max_abs(f["currents"]["cmd"]) > 2.0, timeout_s=10)
        time.sleep(0.5)                       # steady: the commanded currents have settled
        self.i_before = max_abs(f["currents"]["cmd"])

    def inject(self, **knobs: object) -> float:
        t = time.time()
        self.s.knobs(**knobs)
        return t

    def frames(self, t_from: float) -> list[tuple[float, dict]]:
        """The recorded frames from ``t_from`` (-0.5 s) once the recording holds one published now
        or later: everything before the call is on disk (a fixed wait past the recorder's flush
        interval assumed a server process that gets the CPU on time)."""
        return recorded_through(self.rec, time.time(), t_from - 0.5)

    def reset(self) -> None:
        self.s.knobs(clear=True)
        r = self.s.http.post("/api/reset", headers=self.s.headers(self.token))
        assert r.status_code == 200, f"{r.text} (driver errors: {self.drv.errors})"
        self.s.wait_state(lambda f: f["state"] not in ("fault", "estop"))

    def close(self) -> None:
        self.drv.close()
        with contextlib.suppress(Exception):
            self.s.knobs(clear=True)
        with contextlib.suppress(Exception):
            self.s.http.post("/api/reset", headers=self.s.headers(self.token))
        self.s.release(self.token)


def latched_fault_case(s: Server, name: str, knobs: dict, codes: set[str], after_inject: Callable | None = None,
                       timeout_s: float = 5.0, clear_before_check: bool = True) -> dict:
    """Inject, wait for a latched fault with one of ``codes``; assert zero commanded currents and
    torque from then on, the latch holding after the fault is cleared, reset bringing it back."""
    ses = Session(s)
    try:
        t_inj = ses.inject(**knobs)
        if after_inject is not None:
            after_inject(ses)
        f = s.wait_state(lambda f: f["state"] == "fault" and any(x["code"] in codes for x in f["faults"]),
                         timeout_s=timeout_s)
        got = sorted({x["code"] for x in f["faults"]})
        fr = ses.frames(t_inj)
        det = first(fr, t_inj, lambda f: f["state"] == "fault")
        assert det is not None
        zero = first(fr, det[0], zero_cmd)
        assert zero is not None, "commanded currents never reached zero"
        after = [g for w, g in fr if w >= zero[0]]
        assert after and all(zero_cmd(g) and g["state"] == "fault" for g in after), "not held at zero / latched"
        if clear_before_check:
            s.knobs(clear=True)
        time.sleep(0.4)
        f2 = s.state()
        assert f2["state"] == "fault" and zero_cmd(f2), f2["state"]        # latched after the cause is gone
        ses.drv.stop()
        ses.reset()
        fig = {"injected": knobs, "fault_codes": got, "currents_before_a": round(ses.i_before, 2),
               "detect_ms": round((det[0] - t_inj) * 1e3, 1), "zero_currents_ms": round((zero[0] - t_inj) * 1e3, 1),
               "meas_after_a": [round(x, 2) for x in after[-1]["currents"]["meas"]],
               "frames_checked_after": len(after)}
        record_figure(f"fault_{name}", **fig)
        return fig
    finally:
        ses.close()


def test_camera_dropout_pose_loss(server: Server) -> None:
    fig = latched_fault_case(server, "camera_dropout", {"camera_dropout": True}, {"pose_loss"})
    assert "pose_loss" in fig["fault_codes"]


def test_camera_freeze_pose_loss(server: Server) -> None:
    fig = latched_fault_case(server, "camera_freeze", {"camera_freeze": True}, {"pose_loss"})
    assert "pose_loss" in fig["fault_codes"]


def test_amplifier_fault(server: Server) -> None:
    fig = latched_fault_case(server, "amplifier_fault", {"amplifier_fault_coil": 1}, {"amplifier"})
    assert "amplifier" in fig["fault_codes"]


def _flip_torque(ses: Session) -> None:
    """Reverse the operator's torque: the commanded currents move away from the stuck/lost ones."""
    time.sleep(0.05)
    ses.drv.torque_norm[:] = [-x for x in ses.drv.torque_norm]


def test_stuck_coil_current(server: Server) -> None:
    fig = latched_fault_case(server, "stuck_coil", {"stuck_coil": 0}, {"current_tracking", "thermal"},
                             after_inject=_flip_torque)
    assert "current_tracking" in fig["fault_codes"]


def test_command_loss(server: Server) -> None:
    fig = latched_fault_case(server, "command_loss", {"command_loss": True}, {"current_tracking", "amplifier"},
                             after_inject=_flip_torque)
    assert {"current_tracking", "amplifier"} & set(fig["fault_codes"])


def test_loop_stall(server: Server) -> None:
    # base overlay: stall fault at 50 periods (0.5 s, relaxed for a loaded machine); 1.0 s stall
    fig = latched_fault_case(server, "loop_stall", {"loop_stall_s": 1.0}, {"loop_stall"}, timeout_s=8.0)
    assert "loop_stall" in fig["fault_codes"]


def test_pose_outliers_rejected_without_fault(server: Server) -> None:
    s = server
    ses = Session(s)
    try:
        t_inj = ses.inject(pose_outlier_prob=0.2, pose_outlier_offset_m=0.01)
        time.sleep(2.0)
        s.knobs(clear=True)
        t_end = time.time()
        fr = [(w, f) for w, f in ses.frames(t_inj) if t_inj + 0.05 <= w <= t_end]
        assert len(fr) > 50
        rejected = [f for _, f in fr if "jump" in (f["tip"].get("reason") or "")]
        reacquired = sum(1 for _, f in fr for e in f.get("events") or () if e.get("code") == "pose_reacquired")
        # accepted poses: error of the position in use against the twin's truth
        err_mm = [1e3 * sum((a - b) ** 2 for a, b in zip(f["tip"]["p"], f["truth"]["p"], strict=True)) ** 0.5
                  for _, f in fr if f["tip"]["valid"]]
        states = {f["state"] for _, f in fr}
        assert "fault" not in states and "estop" not in states, states
        assert rejected, "no outlier was rejected"
        assert s.state()["state"] in ("running", "hold")
        record_figure("fault_pose_outliers", injected={"pose_outlier_prob": 0.2, "pose_outlier_offset_m": 0.01},
                      frames=len(fr), rejected_frames=len(rejected), reacquisitions=reacquired,
                      states=sorted(states), pos_error_mm_p50=round(sorted(err_mm)[len(err_mm) // 2], 3),
                      pos_error_mm_max=round(max(err_mm), 3))
    finally:
        ses.close()


def test_operator_network_drop_deadman_and_claim_timeout(server: Server) -> None:
    """(a) the operator's socket is dropped without a close handshake → the server's explicit
    zero (enable released) → hold; (b) the operator goes silent on an open socket → deadman
    (250 ms) → hold; then the claim times out (5 s here) → released, owner None."""
    s = server
    figs = {}
    for variant in ("socket_dropped", "silent"):
        ses = Session(s)
        try:
            time.sleep(0.3)
            ses.drv.stop()                                    # the driver thread stops sending...
            t_drop = time.time()
            if variant == "socket_dropped":                   # ...and its TCP connection is cut
                with contextlib.suppress(OSError):
                    ses.drv.ws.socket.shutdown(socket.SHUT_RDWR)
                with contextlib.suppress(OSError):
                    ses.drv.ws.socket.close()
            f = s.wait_state(lambda f: f["state"] == "hold", timeout_s=3)
            assert f["owner"] == "operator"
            g = wait_for(lambda: s.health()["operator"]["claimed"] is False, 15.0, poll_s=0.05,
                         what="claim released")
            t_released = time.time()
            assert g
            f = s.wait_state(lambda f: f["owner"] is None and f["mode"] == "idle", timeout_s=3)
            assert zero_cmd(f)
            fr = ses.frames(t_drop)
            hold = first(fr, t_drop, lambda f: f["state"] == "hold")
            zero = first(fr, t_drop, lambda f: max_abs(f["currents"]["cmd"]) == 0)
            assert hold is not None and zero is not None
            assert all(g["state"] != "running" for w, g in fr if w >= hold[0]), "running again after the drop"
            assert all(max_abs(g["torque"]["cmd_body_nm"]) == 0 for w, g in fr if w >= hold[0])
            # the old token is dead
            assert s.http.put("/api/mode", json={"mode": "manual"}, headers=s.headers(ses.token)).status_code == 403
            figs[variant] = {"currents_before_a": round(ses.i_before, 2),
                             "hold_ms": round((hold[0] - t_drop) * 1e3, 1),
                             "zero_currents_ms": round((zero[0] - t_drop) * 1e3, 1),
                             "hold_reason": hold[1].get("hold_reason"),
                             "claim_released_s": round(t_released - t_drop, 2)}
        finally:
            ses.close()
    record_figure("fault_operator_network_drop", **figs)


def test_loop_process_killed(server: Server) -> None:
    s = server
    ses = Session(s)
    try:
        pid = s.loop_pid()
        starts = s.health()["loop"]["starts"]
        t_kill = time.time()
        os.kill(pid, signal.SIGKILL)
        h = wait_for(lambda: (h := s.health())["status"] == "fault" and h, 5.0, what="loop death reported")
        t_rep = time.time()
        assert h["state"] == "fault" and not h["loop"]["alive"] and "loop process died" in h["reason"]
        f = s.state()
        assert f["state"] == "fault" and any(x["code"] == "loop_died" for x in f["faults"])
        # control is refused while the loop is dead; the operator's acks say so
        r = s.http.put("/api/mode", json={"mode": "manual"}, headers=s.headers(ses.token))
        assert r.status_code == 409 and "loop" in r.json()["detail"]
        ses.drv.stop()
        nack = ws_send(ses.drv.ws, {"type": "command", "seq": 9, "enable": True, "torque_norm": [0.5, 0]})
        assert nack["ok"] is False and nack["seq"] == 9 and "loop" in nack["error"]
        wait_for(lambda: not pid_alive(pid), 5.0, what="killed loop reaped")
        # reset restarts it: a fresh loop, idle, zero currents, the claim handed over (the
        # operator's console stays open meanwhile: a restart on a loaded machine can outlast the
        # 5 s claim timeout of a silent operator)
        with Presence(s, ses.token):
            t_reset = time.time()
            assert s.http.post("/api/reset", headers=s.headers(ses.token)).status_code == 200
            t_up = time.time()
            h2 = s.health()
            assert h2["status"] == "ok" and h2["loop"]["alive"] and h2["loop"]["starts"] == starts + 1
            assert h2["loop"]["pid"] != pid
            # the state served once reset has answered is the new loop's, never the dead one's last
            # frame (which said manual)
            assert s.state()["mode"] == "idle"
            f = s.wait_state(lambda f: f["owner"] == "operator", timeout_s=10.0, what="the claim handed over")
        assert f["mode"] == "idle" and max_abs(f["currents"]["cmd"]) == 0
        record_figure("fault_loop_killed", currents_before_a=round(ses.i_before, 2),
                      death_reported_ms=round((t_rep - t_kill) * 1e3, 1),
                      restart_s=round(t_up - t_reset, 2), starts=h2["loop"]["starts"])
    finally:
        ses.close()
