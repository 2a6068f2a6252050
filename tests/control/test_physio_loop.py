"""The loop on the twin with physiological motion: the telemetry shows the disturbance periods the
repetitive law estimated (against the twin's configured heart and breathing rates) and whether
each compensation is engaged; with repetitive control off nothing is engaged."""

from __future__ import annotations

import pytest

from control.runners import BatchRunner
from control.runtime import build_runtime
from control.trials import TrialDriver, load_spec, spec_config


def _frames(enabled: bool, seconds: float) -> list:
    spec = load_spec("config/trials/physio_cerebral.yaml")
    spec = spec.model_copy(update={"duration_s": seconds + 1.0,
                                   "repetitive": spec.repetitive.model_copy(update={"enabled": enabled})})
    rt = build_runtime(spec_config(spec), seed=spec.seed, realtime=False, preset=spec.environment)
    try:
        rt.backend.twin.place_tip(spec.tip_position_w())
        frames: list = []
        drv = TrialDriver(spec)
        drv.record = frames.append   # keep the typed frames
        rt.start_trial(drv)
        BatchRunner(rt).run(round(seconds / rt.period_s))
        return frames
    finally:
        rt.close()


def test_telemetry_shows_the_estimated_periods_and_engagement() -> None:
    """Cardiac (72 bpm) and respiratory (15 /min) periods, each from its own estimator."""
    frames = _frames(True, 23.0)
    late = [f.controller for f in frames if f.t_s >= 8.5]
    assert late and all(c.compensation_engaged for c in late)
    assert all(c.disturbance_period_s == pytest.approx(60.0 / 72.0, rel=0.01) for c in late)
    early = [f.controller for f in frames if f.t_s < 5.0]        # the 6 s window is not full yet
    assert all(c.disturbance_period_s is None and not c.compensation_engaged for c in early)
    # the respiratory estimator's 20 s window fills, then 3 agreeing estimates 0.5 s apart
    resp_late = [f.controller for f in frames if f.t_s >= 22.0]
    assert resp_late and all(c.respiratory_engaged for c in resp_late)
    # the respiratory period shown is the phase tracker's (the last cycle's, extrapolated), which
    # is still ringing down from the start at 22 s: within 4 % (−2.8 % at worst when written;
    # docs/physiology.md, "A phase reference per breath")
    assert all(c.respiratory_period_s == pytest.approx(60.0 / 15.0, rel=0.04) for c in resp_late)
    resp_early = [f.controller for f in frames if f.t_s < 19.0]
    assert all(c.respiratory_period_s is None and not c.respiratory_engaged for c in resp_early)


def test_nothing_engaged_with_repetitive_off() -> None:
    frames = _frames(False, 3.0)
    assert all(not f.controller.compensation_engaged and not f.controller.respiratory_engaged for f in frames)
