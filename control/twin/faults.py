"""Fault knobs of the digital twin (after ros2_control's fake components): every safety path of
the runtime can be injected here, in the configuration (``twin.faults``) or at run time.

The knobs are plain mutable state read by the twin's devices on every call; setting one takes
effect at the next device call.  All durations in seconds on the backend clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from control.schema import StrictModel


@dataclass
class FaultKnobs:
    """Run-time fault switches of the twin (all off by default)."""

    camera_dropout: bool = False          # no frames are delivered
    camera_freeze: bool = False           # the same image pair is delivered again and again
    pose_outlier_prob: float = 0.0        # per frame: the magnet is rendered at a wrong pose
    pose_outlier_offset_m: float = 0.01   # displacement of an outlier rendering
    amplifier_fault_coil: int | None = None   # this coil's amplifier reports an error, outputs 0 A
    stuck_coil: int | None = None         # this coil's current stays at its value when stuck
    command_loss: bool = False            # coil commands are dropped before the amplifiers
    loop_stall_s: float = 0.0             # the next coil write blocks this long (one shot)
    extra: dict = field(default_factory=dict)

    def coil_indices(self, n_coils: int) -> tuple[int | None, int | None]:
        """(amplifier_fault_coil, stuck_coil) as coil indices; ValueError if not in 0..n_coils − 1."""
        f, s = self.amplifier_fault_coil, self.stuck_coil
        for name, v in (("amplifier_fault_coil", f), ("stuck_coil", s)):
            if v is not None and not (0 <= int(v) < n_coils):
                raise ValueError(f"fault knob {name} = {v} is not a coil index (0..{n_coils - 1})")
        return (None if f is None else int(f)), (None if s is None else int(s))

    def set(self, **kwargs: object) -> None:
        names = {f.name for f in fields(self)}
        for k, v in kwargs.items():
            if k not in names:
                raise ValueError(f"unknown fault knob {k!r}; known: {sorted(names - {'extra'})}")
            setattr(self, k, v)

    def clear(self) -> None:
        fresh = FaultKnobs()
        for f in fields(self):
            setattr(self, f.name, getattr(fresh, f.name))


class FaultsConfig(StrictModel):
    """Faults active from the start (``twin.faults`` in the configuration)."""

    camera_dropout: bool = False
    camera_freeze: bool = False
    pose_outlier_prob: float = 0.0
    pose_outlier_offset_m: float = 0.01
    amplifier_fault_coil: int | None = None
    stuck_coil: int | None = None
    command_loss: bool = False
    loop_stall_s: float = 0.0

    def knobs(self) -> FaultKnobs:
        return FaultKnobs(**self.model_dump())
