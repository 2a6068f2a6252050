"""Loop commands: strict types, bounds, unknown fields — validated once for REST, WS and trials."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from control.messages import OperatorCommand, parse_command


def test_valid_command_with_int_numbers_and_lists() -> None:
    msg = parse_command({"type": "command", "seq": 3, "enable": True, "torque_body_nm": [1e-6, 0], "advancer_mm_s": 2})
    assert isinstance(msg, OperatorCommand) and msg.torque_body_nm == (1e-6, 0.0) and msg.advancer_mm_s == 2.0


@pytest.mark.parametrize("bad", [
    {"type": "command", "enable": "yes"},
    {"type": "command", "enable": 1},
    {"type": "command", "seq": "3"},
    {"type": "command", "torque_body_nm": ["1e-6", 0]},
    {"type": "command", "torque_body_nm": [float("nan"), 0]},
    {"type": "command", "torque_body_nm": [1.0, 0]},
    {"type": "command", "torque_norm": [1.5, 0]},
    {"type": "command", "advancer_mm_s": "2"},
    {"type": "command", "extra": 1},
    {"type": "setpoint", "alpha_deg": "1", "beta_deg": 0},
    {"type": "repetitive", "enabled": "true"},
    {"type": "mode", "mode": "turbo"},
    {"type": "teleport"},
])
def test_bad_commands_rejected(bad: dict) -> None:
    with pytest.raises(ValidationError):
        parse_command(bad)
