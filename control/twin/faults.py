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
