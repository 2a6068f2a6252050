"""The command inbox of the loop and the owner of the currents (docs/architecture.md §7.1).

Commands (``control.messages``) are validated and permission-checked when offered (any thread)
and applied by the runtime at the start of its next period.  Only the owner of the currents
(``operator`` or ``trial``) may drive them; the owner changes only through :meth:`claim`.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from pydantic import BaseModel

from control.messages import ClaimCommand, EstopCommand, ModeCommand

CLAIM_SOURCES = ("server", "trial", "cli")


@dataclass(frozen=True, slots=True)
class Queued:
    """A command waiting for the next period, with its source and receive time (s, backend clock)."""

    msg: BaseModel
    source: str
    t_rx_s: float


class CommandInbox:
    """Thread-safe queue of validated commands and the owner of the currents."""

    def __init__(self) -> None:
        self._owner: str | None = None
        self._queue: deque[Queued] = deque()
        self._lock = threading.Lock()
        self._claim_changed = False

    @property
    def owner(self) -> str | None:
        """``operator``, ``trial`` or None."""
        return self._owner

    def claim(self, owner: str | None) -> None:
        """The one place the owner changes.  A change is noted for :meth:`take_claim_change`
        (the runtime clears operator state and goes idle at its next period)."""
        with self._lock:
            self._claim_changed = self._claim_changed or owner != self._owner
            self._owner = owner

    def take_claim_change(self) -> bool:
        """Whether the owner changed since the last call (and forget it)."""
        with self._lock:
            changed, self._claim_changed = self._claim_changed, False
        return changed

    def refusal(self, msg: BaseModel, source: str, latched: bool, state: Callable[[], str]) -> str | None:
        """Why ``source`` may not send ``msg`` now, or None if it may."""
        if isinstance(msg, EstopCommand):
            return None  # stopping is always allowed
        if isinstance(msg, ClaimCommand):
            return None if source in CLAIM_SOURCES else "only the server assigns the owner"
        owner = self._owner
        if owner is None:
            return "no command source owns the currents: claim the operator role first"
        if source != owner:
            return f"the currents are owned by {owner!r}, not {source!r}"
        if isinstance(msg, ModeCommand) and latched and msg.mode != "idle":
            return f"cannot change mode while in {state()}: reset first"
        return None

    def offer(self, msg: BaseModel, source: str, t_rx_s: float) -> None:
        """Queue an accepted command; a claim takes effect at once (so the new owner's next
        command is accepted), its side effects at the next period."""
        if isinstance(msg, ClaimCommand):
            self.claim(msg.owner)
        with self._lock:
            self._queue.append(Queued(msg, source, t_rx_s))

    def drain(self) -> list[Queued]:
        """Every queued command, oldest first (the queue is left empty)."""
        with self._lock:
            if not self._queue:
                return []
            out = list(self._queue)
            self._queue.clear()
        return out
