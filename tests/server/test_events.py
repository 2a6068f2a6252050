"""The session timeline's pure parts (``server/events.py``): the bounded log and its pages, the
constraint-episode debouncer against episodes known by construction, and the events derived
from synthetic telemetry frames (faults, loop events, gains, a loop restart)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from jsonschema import validate

from server.events import ConstraintEpisodes, EventLog, TelemetryEvents, event_json_schema, event_to_wire


def test_log_is_bounded_and_pages_in_order() -> None:
    log = EventLog(maxlen=10)
    for i in range(25):
        log.add("claim", f"c{i}", t_unix_s=100.0 + i)
    assert len(log) == 10 and log.newest_id == 25
    first = log.page(0, 4)
    assert first.truncated and first.oldest_id == 16 and [e.id for e in first.events] == [16, 17, 18, 19]
    got, since = [], 0
    while True:
        p = log.page(since, 3)
        if not p.events:
            break
        got += [e.id for e in p.events]
        since = p.next_since
    assert got == list(range(16, 26))
    assert not log.page(20, 3).truncated and log.page(25, 3).events == [] and log.page(25, 3).next_since == 25
    with pytest.raises(ValueError, match="unknown event kind"):
        log.add("teleport", "x", t_unix_s=0.0)        # type: ignore[arg-type]
    assert log.newest_id == 25                        # nothing added


def test_event_wire_matches_its_schema() -> None:
    log = EventLog()
    ev = log.add("constraint_end", "x", t_unix_s=5.0, source="telemetry", t_loop_s=1.5, duration_s=0.25,
                 data={"start_id": 1, "bad": float("nan"), "v": (1.0, 2.0)})
    wire = event_to_wire(ev)
    validate(wire, event_json_schema())
    assert wire["t"] == 5.0 and wire["data"] == {"start_id": 1, "bad": None, "v": [1.0, 2.0]}
    json.dumps(wire, allow_nan=False)


def episodes_by_hand(t: np.ndarray, active: np.ndarray, on_s: float, off_s: float) -> list[tuple[float, float]]:
    """The oracle: maximal runs of active samples, joined across gaps shorter than ``off_s``,
    kept when they last at least ``on_s`` (computed on the whole signal at once)."""
    runs, start = [], None
    for k in range(len(t)):
        if active[k] and start is None:
            start = k
        if start is not None and (k == len(t) - 1 or not active[k + 1]):
            runs.append([t[start], t[k]])
            start = None
    merged: list[list[float]] = []
    for r in runs:
        if merged and r[0] - merged[-1][1] < off_s + 1e-12:
            merged[-1][1] = r[1]
        else:
            merged.append(r)
    return [(a, b) for a, b in merged if b - a >= on_s]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_constraint_episodes_match_the_runs_of_the_signal(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.arange(3000) * 0.01
    active = np.zeros(len(t), dtype=bool)
    k = 0
    while k < len(t):                                   # bursts of 1..80 periods, gaps of 1..60
        n_on = int(rng.integers(1, 80))
        active[k:k + n_on] = True
        k += n_on + int(rng.integers(1, 60))
    active[-70:] = False                                # the signal ends quiet: every episode closes
    on_s, off_s = 0.05, 0.25
    ep = ConstraintEpisodes(on_s, off_s)
    starts, ends = [], []
    for tk, ak in zip(t, active, strict=True):
        for what, t0, t1 in ep.step(float(tk), bool(ak)):
            (starts if what == "start" else ends).append((t0, t1))
    expect = episodes_by_hand(t, active, on_s, off_s)
    assert len(expect) >= 5
    assert np.allclose(ends, expect)
    assert np.allclose([s[0] for s in starts], [e[0] for e in expect])


def frame(seq: int, t: float, *, faults=(), events=(), active=False, kp=2e-5) -> dict:
    return {"seq": seq, "t": t, "faults": list(faults), "events": list(events),
            "allocation": {"active_constraint": active}, "controller": {"kp_nm_per_rad": kp}}


def test_telemetry_events_faults_loop_events_gains_and_restart() -> None:
    log = EventLog()
    te = TelemetryEvents(log, 0.05, 0.15)
    wall0 = 1000.0
    mode_ev = {"t": 0.5, "code": "mode", "message": "idle -> manual"}
    claim_ev = {"t": 0.4, "code": "claim", "message": "owner operator"}
    for k in range(100):                                # 1 s at 100 Hz
        t = 0.01 * k
        faults = [{"code": "pose_loss", "message": "no pose", "t": 0.3}] if 30 <= k < 60 else []
        evs = [claim_ev, mode_ev] if k >= 50 else []
        te.feed(frame(k, t, faults=faults, events=evs, active=20 <= k < 40, kp=2e-5 if k < 80 else 3e-5),
                wall0 + t)
    kinds = [(e.kind, e.source) for e in log]
    assert kinds == [("constraint_start", "telemetry"), ("fault", "telemetry"), ("mode", "loop"),
                     ("constraint_end", "telemetry"), ("fault_cleared", "telemetry"), ("gains", "telemetry")]
    by = {e.kind: e for e in log}
    assert by["fault"].data == {"code": "pose_loss"} and by["fault"].t_unix_s == pytest.approx(wall0 + 0.3)
    assert by["mode"].t_unix_s == pytest.approx(wall0 + 0.5) and by["mode"].message == "idle -> manual"
    assert by["constraint_end"].duration_s == pytest.approx(0.19)
    assert by["constraint_end"].data["start_id"] == by["constraint_start"].id
    assert by["gains"].data == {"kp_nm_per_rad": 3e-5, "previous_kp_nm_per_rad": 2e-5}
    # a new loop process (seq restarts): an open episode is closed, its events are new
    n = log.newest_id
    te.feed(frame(100, 1.0, active=True, kp=3e-5), wall0 + 1.0)
    te.feed(frame(110, 1.1, active=True, kp=3e-5), wall0 + 1.1)
    te.feed(frame(0, 0.0, events=[mode_ev], kp=2e-5), wall0 + 2.0)     # the new loop has other gains
    new = [(e.kind, e.t_unix_s) for e in log.page(n).events]
    assert new == [("constraint_start", pytest.approx(wall0 + 1.0)), ("constraint_end", pytest.approx(wall0 + 1.1)),
                   ("mode", pytest.approx(wall0 + 2.5)), ("gains", pytest.approx(wall0 + 2.0))]
