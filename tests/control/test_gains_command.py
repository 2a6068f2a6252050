"""Swapping the gains in effect between two periods (``control.commands.GainsCommand``): only the
server may send it (after a confirmed proposal), never an operator or a trial; it applies at the
next period, atomically; revert puts the earlier gains back; trials restore the gains in effect."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from control.commands import GainsCommand, RevertGainsCommand
from control.controller_bank import Gains
from control.messages import parse_command
from control.trial_hooks import HookDefaults, TrialOverrides
from tests.control.test_runtime import _operator, _runtime, _steps

NEW = {"proposal_id": "p1", "kp_nm_per_rad": 3.0e-5, "kd_nms_per_rad": 1.0e-8, "repetitive_gain": 0.5,
       "repetitive_lead_ms": 20.0, "repetitive_window": 11, "estimator_model": "constant_acceleration"}


def test_operator_channels_cannot_carry_gains() -> None:
    """The wire's command union has no gains message: /ws/operator and PUT /api/command cannot send one."""
    with pytest.raises(ValidationError):
        parse_command({"type": "gains", **NEW})
    with pytest.raises(ValidationError):
        parse_command({"type": "revert_gains"})
    with pytest.raises(ValidationError):
        GainsCommand(**{**NEW, "repetitive_window": 10})


def test_gains_apply_at_the_next_period_and_revert() -> None:
    rt = _runtime()
    _operator(rt, "attitude")
    before = rt.controllers.gains
    assert before.source == "config"
    assert not rt.submit(GainsCommand(**NEW), source="operator")["ok"]
    assert rt.controllers.gains == before
    assert rt.submit(GainsCommand(**NEW), source="server")["ok"]
    assert rt.controllers.gains == before                     # queued, not yet applied
    frame = _steps(rt, 1)[0]
    g = rt.controllers.gains
    assert g == Gains(3.0e-5, 1.0e-8, 0.5, 20.0, 11, "constant_acceleration", "p1")
    assert before.ki_nm_per_rad_s > 0.0 and not rt.controllers.integral.active   # NEW carries no integral gain
    assert frame.controller.kp_nm_per_rad == pytest.approx(3.0e-5)
    assert rt.controllers.repetitive.gain == 0.5 and rt.controllers.repetitive.learner.window == 11
    # the lead counts from the learned error's time, which the learner's lag puts before the tick
    lag_samples = rt.controllers.repetitive.lag_samples
    assert lag_samples == round(rt.cfg.controllers.repetitive.learn_lag_ms / 10.0) > 0
    assert rt.controllers.repetitive.learner.lead_samples == 2 + lag_samples
    assert any(e["code"] == "gains" and "p1" in e["message"] for e in rt.events)
    assert rt.submit(RevertGainsCommand(), source="server")["ok"]
    _steps(rt, 1)
    assert rt.controllers.gains == before
    assert rt.controllers.integral.ki_nm_per_rad_s == before.ki_nm_per_rad_s
    assert rt.controllers.previous_gains.source == "p1"


def test_refusals_leave_the_gains_alone() -> None:
    rt = _runtime()
    assert "no earlier gains" in rt.submit(RevertGainsCommand(), source="server")["error"]
    _operator(rt, "attitude")
    rt.submit({"type": "command", "enable": True}, source="operator")
    _steps(rt, 1)
    assert rt.state() == "running"
    other = "constant_velocity" if rt.estimator.model != "constant_velocity" else "constant_acceleration"
    ack = rt.submit(GainsCommand(**{**NEW, "estimator_model": other}), source="server")
    assert not ack["ok"] and "go idle first" in ack["error"]
    _steps(rt, 1)
    assert rt.controllers.gains.source == "config"


def test_an_estimator_model_changes_while_idle() -> None:
    rt = _runtime()
    _steps(rt, 2)
    other = "constant_velocity" if rt.estimator.model != "constant_velocity" else "constant_acceleration"
    assert rt.submit(GainsCommand(**{**NEW, "estimator_model": other}), source="server")["ok"]
    _steps(rt, 3)
    assert rt.estimator.model == other and rt.estimator.initialized


class _Hold(HookDefaults):
    def __init__(self) -> None:
        self.n = 0

    def overrides(self, cfg):
        return TrialOverrides(mode="attitude", kp_nm_per_rad=1.0e-5)

    def finished(self, elapsed_s: float) -> bool:
        self.n += 1
        return self.n > 3

    def finish(self, overruns: int) -> None:
        return None

    def status(self):
        from control.telemetry import TrialStatus

        return TrialStatus("hold", 0.0, "running")


def test_a_trial_keeps_its_gains_and_restores_the_ones_in_effect() -> None:
    rt = _runtime()
    assert rt.submit(GainsCommand(**NEW), source="server")["ok"]
    _steps(rt, 1)
    rt.start_trial(_Hold())
    _steps(rt, 1)
    assert rt.controllers.attitude.kp_nm_per_rad == pytest.approx(1.0e-5)
    ack = rt.submit(GainsCommand(**{**NEW, "proposal_id": "p2"}), source="server")
    assert not ack["ok"] and "trial" in ack["error"]
    _steps(rt, 5)
    assert rt.trial is None
    assert rt.controllers.attitude.kp_nm_per_rad == pytest.approx(3.0e-5)
    assert rt.controllers.gains.source == "p1"
