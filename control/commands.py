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
from typing import Literal

from pydantic import BaseModel, Field, field_validator

from control.messages import ClaimCommand, EstopCommand, Message, ModeCommand, SFloat

CLAIM_SOURCES = ("server", "trial", "cli")
# Who may change the gains in effect: the server, after the operator confirmed a proposal
# (``POST /api/tune/proposals/{id}/apply``).  These commands are not in ``messages.LoopCommand``,
# so neither ``/ws/operator`` nor ``PUT /api/command`` can send them.
GAIN_SOURCES = ("server",)


class GainsCommand(Message):
    """Swap the controller gains in effect at the start of the next period (atomically: every
    value of one proposal, or none).  ``proposal_id`` names the confirmed proposal they come from."""

    type: Literal["gains"] = "gains"
    proposal_id: str = Field(min_length=1, max_length=80)
    kp_nm_per_rad: SFloat = Field(gt=0.0, le=1.0)
    kd_nms_per_rad: SFloat = Field(ge=0.0, le=1.0)
    repetitive_gain: SFloat = Field(ge=0.0, le=100.0)
    repetitive_lead_ms: SFloat = Field(ge=0.0, le=1000.0)
    repetitive_window: int = Field(ge=1, le=101)
    estimator_model: Literal["constant_velocity", "constant_acceleration", "second_order"]
    ki_nm_per_rad_s: SFloat = Field(0.0, ge=0.0, le=10.0)     # integral action (0: off)

    @field_validator("repetitive_window")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("the Q-filter window must be odd (a centred moving average)")
        return v


class RevertGainsCommand(Message):
    """Put back the gains that were in effect before the last :class:`GainsCommand`."""

    type: Literal["revert_gains"] = "revert_gains"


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
        if isinstance(msg, GainsCommand | RevertGainsCommand):
            if source not in GAIN_SOURCES:
                return "only the server changes the gains (a confirmed proposal)"
            if owner == "trial":
                return "a trial is running (it sets its own gains): wait for it to end"
            if latched:
                return f"cannot change the gains while in {state()}: reset first"
            return None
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
