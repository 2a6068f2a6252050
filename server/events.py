"""The session timeline: one typed, bounded event log per server (docs/architecture.md §7.3, §7.6).

What happens in a session, with its time: claims and releases, mode changes, faults latching and
clearing, e-stops, resets, trials (start, end, cancel), gains in effect changing, episodes of an
active current limit (start, and end with their duration), pose-source changes, and the loop
process's life.  Three sources feed it:

- the server itself (``source="server"``): claims, releases, e-stop requests, trials, loop starts
  and deaths, pose-source switches, through ``ServerState.event``;
- the loop's own events carried in the telemetry frames (``source="loop"``): mode, reset,
  repetitive on/off, pose re-acquired;
- what the server derives from the telemetry (``source="telemetry"``,
  :class:`TelemetryEvents`): faults latching and clearing, the gains in effect, and the
  constraint-activity episodes of ``allocation.active_constraint`` (debounced by
  :class:`ConstraintEpisodes`).

Every event gets an ``id`` (1, 2, … for the server's life); ``GET /api/events?since=id`` pages
through the log and ``/ws/events`` pushes new ones (``server/routes/events.py``).  The log keeps
the newest ``server.events_max``; listeners (the live recording) see every event.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, get_args

from pydantic import ConfigDict, Field, TypeAdapter, with_config

EventKind = Literal[
    "claim", "release", "mode", "fault", "fault_cleared", "estop", "reset",
    "trial_started", "trial_finished", "trial_cancel", "trial_interrupted",
    "gains", "constraint_start", "constraint_end", "pose_source", "repetitive", "pose_reacquired",
    "loop_started", "loop_died", "loop_restarted", "server_stopped", "fault_knobs", "view3d_paired",
]
EventSource = Literal["server", "loop", "telemetry"]
KINDS: frozenset[str] = frozenset(get_args(EventKind))
SOURCES: frozenset[str] = frozenset(get_args(EventSource))
LOOP_CODES: dict[str, EventKind] = {"mode": "mode", "reset": "reset", "repetitive": "repetitive",
                                    "pose_reacquired": "pose_reacquired"}
"""Loop event codes (``control.telemetry.EventTelemetry``) that join the timeline.  The loop's
``claim`` and ``estop`` do not: the server logs those when it sends them (with who and why)."""

_DOCS = ConfigDict(use_attribute_docstrings=True)


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class SessionEvent:
    """One entry of the session timeline."""

    id: int
    """Position in the server's log: 1, 2, … (``GET /api/events?since=id`` returns the later ones)."""
    t_unix_s: Annotated[float, Field(serialization_alias="t")]
    """Unix time the event happened (s); a ``constraint_end``'s is the episode's last active period
    (its start is ``data.t_start``)."""
    kind: EventKind
    """What happened (see ``EventKind``)."""
    message: str
    """Human-readable details."""
    source: EventSource
    """``server`` (a request or the server's own action), ``loop`` (an event the loop reported in its
    telemetry) or ``telemetry`` (derived by the server from the telemetry frames)."""
    t_loop_s: float | None = None
    """Backend-clock time of the event (s), for events from the loop and the telemetry; else null."""
    duration_s: float | None = None
    """Length of a constraint-activity episode (s; ``constraint_end`` only), else null."""
    data: dict[str, Any] = field(default_factory=dict)
    """Kind-specific values (units in the names): e.g. ``code`` of a fault, ``trial_id``,
    ``kp_nm_per_rad`` of the new gains, ``start_id`` of the episode a ``constraint_end`` closes."""


@with_config(_DOCS)
@dataclass(frozen=True, slots=True)
class EventPage:
    """A page of the timeline (``GET /api/events``)."""

    events: list[SessionEvent]
    """Events with ``id > since``, oldest first, at most ``limit``."""
    next_since: int
    """The ``since`` of the next page: the last id returned (or ``since`` when none was)."""
    newest_id: int
    """Id of the newest event in the log (0 before the first)."""
    oldest_id: int
    """Id of the oldest event the log still holds (0 when empty)."""
    truncated: bool
    """Events after ``since`` were dropped from the bounded log before this read."""


_EVENT = TypeAdapter(SessionEvent)
_PAGE = TypeAdapter(EventPage)


def event_to_wire(ev: SessionEvent) -> dict[str, Any]:
    """The event as JSON (wire keys; what the REST page, ``/ws/events`` and the recording carry)."""
    return _EVENT.dump_python(ev, mode="json", by_alias=True)


def page_to_wire(page: EventPage) -> dict[str, Any]:
    return _PAGE.dump_python(page, mode="json", by_alias=True)


def event_json_schema() -> dict[str, Any]:
    """JSON Schema of one event (the recording's ``/events`` channel)."""
    schema = _EVENT.json_schema(by_alias=True, mode="serialization")
    schema["title"] = "emns.SessionEvent"
    return schema


class EventLog:
    """The bounded, thread-safe timeline.  ``add`` from any thread; listeners run in the adder's
    thread (keep them short)."""

    def __init__(self, maxlen: int = 2000) -> None:
        self._events: deque[SessionEvent] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._next_id = 1
        self._listeners: list[Callable[[SessionEvent], None]] = []

    def add_listener(self, fn: Callable[[SessionEvent], None]) -> None:
        self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[SessionEvent], None]) -> None:
        if fn in self._listeners:
            self._listeners.remove(fn)

    def add(self, kind: EventKind, message: str, *, t_unix_s: float, source: EventSource = "server",
            t_loop_s: float | None = None, duration_s: float | None = None,
            data: dict[str, Any] | None = None) -> SessionEvent:
        """Append one event (ids in the order of arrival) and tell the listeners."""
        with self._lock:
            if kind not in KINDS or source not in SOURCES:
                raise ValueError(f"unknown event kind {kind!r} or source {source!r}")
            ev = SessionEvent(self._next_id, t_unix_s, kind, message, source, t_loop_s, duration_s,
                              _json_safe(data or {}))
            self._next_id += 1
            self._events.append(ev)
        for fn in list(self._listeners):
            fn(ev)
        return ev

    @property
    def newest_id(self) -> int:
        return self._next_id - 1

    def page(self, since: int = 0, limit: int = 200) -> EventPage:
        """Events with ``id > since``, oldest first, at most ``limit``."""
        with self._lock:
            evs = list(self._events)
            newest = self._next_id - 1
        oldest = evs[0].id if evs else 0
        later = [e for e in evs if e.id > since][:limit]
        return EventPage(later, later[-1].id if later else since, newest, oldest,
                         truncated=bool(evs) and since + 1 < oldest)

    def __len__(self) -> int:
        return len(self._events)

    def __iter__(self):
        with self._lock:
            return iter(list(self._events))


def _json_safe(obj: Any) -> Any:
    """A JSON-able copy (non-finite floats as null, tuples as lists)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


# --- derived from the telemetry -------------------------------------------------------------------


@dataclass
class ConstraintEpisodes:
    """Episodes of ``allocation.active_constraint`` from a stream of ``(t_s, active)`` samples.

    An episode starts at the first active sample and is reported once it has lasted ``min_on_s``
    (shorter blips are no episode); it ends at its last active sample once the constraint has been
    inactive for ``min_off_s`` (shorter gaps join the two sides into one episode).  Times on the
    backend clock (s)."""

    min_on_s: float
    min_off_s: float
    _first_s: float | None = None
    _last_s: float | None = None
    _reported: bool = False

    def step(self, t_s: float, active: bool) -> list[tuple[str, float, float]]:
        """Feed one sample; ``("start", t_start, t_start)`` or ``("end", t_start, t_end)`` items."""
        out: list[tuple[str, float, float]] = []
        if active:
            if self._first_s is None:
                self._first_s = t_s
            self._last_s = t_s
            if not self._reported and t_s - self._first_s >= self.min_on_s:
                self._reported = True
                out.append(("start", self._first_s, self._first_s))
        elif self._first_s is not None and self._last_s is not None and t_s - self._last_s >= self.min_off_s:
            if self._reported:
                out.append(("end", self._first_s, self._last_s))
            self._first_s = self._last_s = None
            self._reported = False
        return out

    def reset(self) -> list[tuple[str, float, float]]:
        """The stream ended (loop restart): close a reported episode at its last active sample."""
        out = [("end", self._first_s, self._last_s)] if self._reported and self._first_s is not None \
            and self._last_s is not None else []
        self._first_s = self._last_s = None
        self._reported = False
        return out


class TelemetryEvents:
    """Turns telemetry frames (wire dicts) into timeline events: the loop's own events, faults
    latching and clearing, the gains in effect changing, constraint-activity episodes.

    ``feed(frame, wall_t_s)`` for the newest frame of each poll (``wall_t_s``: when the loop
    published it); backend times map to Unix time through that frame."""

    def __init__(self, log: EventLog, constraint_min_on_s: float, constraint_min_off_s: float) -> None:
        self.log = log
        self.episodes = ConstraintEpisodes(constraint_min_on_s, constraint_min_off_s)
        self._seen: deque[tuple] = deque(maxlen=64)
        self._faults: dict[str, str] | None = None
        self._gains: tuple[float, bool] | None = None
        self._seq = -1
        self._episode_id = 0
        self._offset_s = 0.0              # Unix time − backend time

    def _wall(self, t_loop_s: float) -> float:
        return t_loop_s + self._offset_s

    def feed(self, frame: dict[str, Any], wall_t_s: float) -> None:
        seq, t = frame.get("seq"), frame.get("t")
        if not isinstance(seq, int) or not isinstance(t, int | float):
            return
        if seq < self._seq:                   # a new loop process: its clock and events start afresh
            self._restart()
        self._seq = seq
        self._offset_s = wall_t_s - float(t)
        self._loop_events(frame)
        self._fault_changes(frame, float(t))
        self._gain_changes(frame, float(t))
        alloc = frame.get("allocation") or {}
        for what, t0, t1 in self.episodes.step(float(t), bool(alloc.get("active_constraint"))):
            self._episode(what, t0, t1)

    def _restart(self) -> None:
        for what, t0, t1 in self.episodes.reset():
            self._episode(what, t0, t1)
        self._seen.clear()
        self._faults = None               # the gains are kept: a new loop's differing gains are news

    def _loop_events(self, frame: dict[str, Any]) -> None:
        for ev in frame.get("events") or ():
            key = (ev.get("t"), ev.get("code"), ev.get("message"))
            if key in self._seen:
                continue
            self._seen.append(key)
            kind = LOOP_CODES.get(str(ev.get("code")))
            t_ev = ev.get("t")
            if kind is not None and isinstance(t_ev, int | float):
                self.log.add(kind, str(ev.get("message", "")), t_unix_s=self._wall(float(t_ev)), source="loop",
                             t_loop_s=float(t_ev))

    def _fault_changes(self, frame: dict[str, Any], t_s: float) -> None:
        now = {str(f.get("code")): str(f.get("message", "")) for f in frame.get("faults") or ()
               if f.get("code") != "estop"}       # an e-stop is logged where it is requested
        before, self._faults = self._faults, now
        if before is None:
            before = {}
        for code in sorted(set(now) - set(before)):
            f = next(f for f in frame["faults"] if str(f.get("code")) == code)
            t_f = float(f["t"]) if isinstance(f.get("t"), int | float) else t_s
            self.log.add("fault", f"{code}: {now[code]}", t_unix_s=self._wall(t_f), source="telemetry",
                         t_loop_s=t_f, data={"code": code})
        for code in sorted(set(before) - set(now)):
            self.log.add("fault_cleared", f"{code} cleared", t_unix_s=self._wall(t_s), source="telemetry",
                         t_loop_s=t_s, data={"code": code})

    def _gain_changes(self, frame: dict[str, Any], t_s: float) -> None:
        ctl = frame.get("controller") or {}
        kp = ctl.get("kp_nm_per_rad")
        if not isinstance(kp, int | float):
            return
        now = (float(kp), bool(ctl.get("repetitive_enabled")))
        before, self._gains = self._gains, now
        if before is not None and before[0] != now[0]:
            self.log.add("gains", f"k_p {before[0]:.4g} -> {now[0]:.4g} N m/rad", t_unix_s=self._wall(t_s),
                         source="telemetry", t_loop_s=t_s,
                         data={"kp_nm_per_rad": now[0], "previous_kp_nm_per_rad": before[0]})

    def _episode(self, what: str, t0: float, t1: float) -> None:
        if what == "start":
            self._episode_id = self.log.add("constraint_start", "current limit active", t_unix_s=self._wall(t0),
                                            source="telemetry", t_loop_s=t0).id
        else:
            self.log.add("constraint_end", f"current limit active for {t1 - t0:.2f} s", t_unix_s=self._wall(t1),
                         source="telemetry", t_loop_s=t1, duration_s=t1 - t0,
                         data={"start_id": self._episode_id, "t_start": self._wall(t0)})


__all__ = ["LOOP_CODES", "ConstraintEpisodes", "EventKind", "EventLog", "EventPage", "SessionEvent",
           "TelemetryEvents", "event_json_schema", "event_to_wire", "page_to_wire"]
