"""Pose-age limits of control.pose_source against an event simulation of frames arriving."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import pose_loss_floor_ms as floor_for_config
from control.pose_source import max_pose_age_ms, pose_loss_floor_ms


def _worst_age_ms(rate_hz: float, latency_s: float, missed: int) -> float:
    """Largest age (ms) of the newest delivered pose, sampled finely, when ``missed`` consecutive
    frames in the middle of a run are lost: frame k is captured at k/rate and delivered latency later."""
    captures = np.arange(40) / rate_hz
    keep = np.ones(captures.size, bool)
    keep[20:20 + missed] = False
    cap, arrive = captures[keep], captures[keep] + latency_s
    t = np.linspace(arrive[0], arrive[-1] - 1e-9, 200_001)
    newest = np.searchsorted(arrive, t, side="right") - 1
    return float(np.max(t - cap[newest]) * 1e3)


@pytest.mark.parametrize(("rate_hz", "latency_s"), [(100.0, 0.004), (15.0, 0.004), (15.0, 0.06), (7.5, 0.06)])
def test_limits_match_the_simulated_frame_stream(rate_hz: float, latency_s: float) -> None:
    assert max_pose_age_ms(rate_hz, latency_s) == pytest.approx(_worst_age_ms(rate_hz, latency_s, 0), abs=0.05)
    floor = pose_loss_floor_ms(rate_hz, latency_s)
    assert _worst_age_ms(rate_hz, latency_s, 1) <= floor < _worst_age_ms(rate_hz, latency_s, 2)


def test_config_floor_follows_the_pose_source() -> None:
    assert floor_for_config({"loop": {"pose_source": "twin_pose"}}) == 0.0
    assert floor_for_config({"loop": {"pose_source": "images"}, "cameras": {"rate_hz": 15.0, "latency_s": 0.004}}) \
        == pose_loss_floor_ms(15.0, 0.004)
    fl = {"frame_rate_hz": 7.5, "latency_s": 0.06}
    data = {"loop": {"pose_source": "fluoroscopy"}, "fluoroscopy": fl}
    assert floor_for_config(data) == pose_loss_floor_ms(7.5, 0.06)
