"""Wire messages into the control loop, defined once (docs/architecture.md §7.3–§7.4).

The same pydantic models validate REST bodies, ``/ws/operator`` messages and trial scripts
before anything reaches the loop: unknown fields, non-finite or out-of-range numbers are
rejected with a message naming the field.  Units are in the field names.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field, Strict, StrictBool, TypeAdapter

from control.schema import StrictModel

Mode = Literal["idle", "manual", "attitude", "field_alignment"]
State = Literal["idle", "running", "hold", "fault", "estop"]
Owner = Literal["operator", "trial"]

# Hard sanity bounds on inputs; the configured limits (smaller) are applied by the controllers.
MAX_TORQUE_NM = 1e-4
MAX_ADVANCER_MM_S = 50.0
MAX_ANGLE_DEG = 90.0


# Strict scalars: JSON numbers only for numbers (ints accepted for floats), true/false only for
# booleans — "yes", "1" or "0.5" are errors, not silently converted.
SFloat = Annotated[float, Strict()]
SInt = Annotated[int, Strict()]


_Unit = Annotated[SFloat, Field(ge=-1.0, le=1.0)]


class Message(StrictModel):
    """Base of every command message (strict: unknown fields and non-finite numbers are errors)."""


class ModeCommand(Message):
    """Switch the active control mode."""

    type: Literal["mode"] = "mode"
    mode: Mode


class SetpointCommand(Message):
    """Attitude setpoint (tip angles in the holder frame, degrees)."""

    type: Literal["setpoint"] = "setpoint"
    alpha_deg: SFloat = Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)
    beta_deg: SFloat = Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)


class OperatorCommand(Message):
    """Teleoperation command (deadman semantics, docs/architecture.md §6).

    ``enable`` is the deadman button; torque either in N m (body x, y) or normalised to the
    configured maximum (``torque_norm`` in [−1, 1]², radially limited); ``seq`` is echoed in the ack.
    """

    type: Literal["command"] = "command"
    seq: SInt = Field(default=0, ge=0)
    enable: StrictBool = False
    torque_body_nm: tuple[
        Annotated[SFloat, Field(ge=-MAX_TORQUE_NM, le=MAX_TORQUE_NM)],
        Annotated[SFloat, Field(ge=-MAX_TORQUE_NM, le=MAX_TORQUE_NM)],
    ] | None = None
    torque_norm: tuple[_Unit, _Unit] | None = None
    advancer_mm_s: SFloat = Field(default=0.0, ge=-MAX_ADVANCER_MM_S, le=MAX_ADVANCER_MM_S)
    field_mt: SFloat | None = Field(default=None, ge=0.0, le=20.0)


class RepetitiveCommand(Message):
    """Switch the repetitive controller on or off (resets its memory)."""

    type: Literal["repetitive"] = "repetitive"
    enabled: StrictBool


class EstopCommand(Message):
    type: Literal["estop"] = "estop"
    reason: str = Field(default="operator e-stop", max_length=200)


class ResetCommand(Message):
    type: Literal["reset"] = "reset"


class ClaimCommand(Message):
    """Give the coil currents to one command source (operator or trial), or take them back."""

    type: Literal["claim"] = "claim"
    owner: Owner | None


LoopCommand = Annotated[
    ModeCommand | SetpointCommand | OperatorCommand | RepetitiveCommand | EstopCommand | ResetCommand | ClaimCommand,
    Field(discriminator="type"),
]
LOOP_COMMAND = TypeAdapter(LoopCommand)


def parse_command(data: object) -> BaseModel:
    """Validate a raw mapping into one of the loop commands (raises pydantic.ValidationError)."""
    return LOOP_COMMAND.validate_python(data)
