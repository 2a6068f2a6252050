"""Repetitive control on an estimated disturbance period (control.controllers.adaptive_repetitive,
control.controllers.period_estimator), against oracles: signals of known period (the period
estimate), a phase learner's per-cycle learning weight, and a known plant — the identified
second-order tip model integrated here — whose vessel turns and moves with a period the
controller is not told (attenuation at each harmonic against feedback alone, the period it
locks to against the true one, with and without drift)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.controllers.adaptive_repetitive import AdaptiveRepetitiveController, PhaseLearner
from control.controllers.attitude import ReducedAttitudeController
from control.controllers.base import ControlState
from control.controllers.period_estimator import PeriodEstimateConfig, PeriodEstimator, estimate_period
from control.frames import n_from_angles

DT = 0.01


def _wave(phase: np.ndarray) -> np.ndarray:
    return np.sin(2 * np.pi * phase) + 0.5 * np.sin(4 * np.pi * phase - 0.7) + 0.25 * np.sin(6 * np.pi * phase - 1.4)


@pytest.mark.parametrize("period_s", [0.45, 0.62, 0.8333, 1.05, 1.3])
def test_estimate_period_of_known_signals(period_s: float) -> None:
    t = np.arange(600) * DT
    rng = np.random.default_rng(1)
    x = np.vstack([_wave(t / period_s), 0.3 * _wave(t / period_s + 0.2)]) + 0.2 * rng.standard_normal((2, t.size))
    p, score = estimate_period(x, DT, 0.4, 1.5, (0.35, 8.0))
    assert p == pytest.approx(period_s, rel=4e-3)
    assert score > 0.8


def test_estimate_prefers_the_fundamental_and_rejects_noise() -> None:
    t = np.arange(600) * DT
    strong2 = np.sin(2 * np.pi * t / 0.7) + 1.3 * np.sin(4 * np.pi * t / 0.7)   # 2nd harmonic above the 1st
    assert estimate_period(strong2, DT, 0.3, 1.5, (0.7, 8.0))[0] == pytest.approx(0.7, rel=4e-3)
    scores = [estimate_period(np.random.default_rng(s).standard_normal((2, 600)), DT, 0.4, 1.5, (0.7, 8.0))[1]
              for s in range(40)]
    assert max(scores) < PeriodEstimateConfig().hold_correlation


def test_estimator_locks_follows_a_drift_and_releases() -> None:
    cfg = PeriodEstimateConfig()
    est = PeriodEstimator(cfg, DT, 1)
    t = np.arange(round(60.0 / DT)) * DT
    # period 0.8 s → 0.64 s over 40 s (heart rate 75 → 94 bpm), then 20 s of noise only
    f = np.where(t < 40.0, 1.25 + (1.5625 - 1.25) * t / 40.0, 1.5625)
    ph = np.cumsum(f) * DT
    x = np.where(t < 40.0, _wave(ph), 0.0) + 0.02 * np.random.default_rng(3).standard_normal(t.size)
    lock_t, err = None, []
    for k, tk in enumerate(t):
        est.push(np.array([x[k]]))
        if est.locked and lock_t is None:
            lock_t = tk
        if est.locked and 10.0 <= tk < 40.0 and k % 25 == 0:
            # the window's centre lags the present by window/2
            err.append(est.period_s * f[max(0, k - round(0.5 * cfg.window_s / DT))] - 1.0)
    assert lock_t is not None and lock_t <= cfg.window_s + 1.5
    assert len(err) > 100 and np.max(np.abs(err)) < 0.015
    assert not est.locked and est.period_s is None              # released on noise


def test_phase_learner_learns_each_bin_once_per_cycle() -> None:
    for ratio in (0.93, 1.0, 1.08):                              # T̂ against the bins' M dt
        ln = PhaseLearner(1, 80, 1)
        period = 80 * DT * ratio
        ln.u[:] = 0.0
        steps = 0
        while ln.cycle_index == 0:
            ln.step(DT, period, np.array([1.0]), 1.0, 0.0)
            steps += 1
        # the wrap removed the mean; before it every bin had been credited its full width once
        ln2 = PhaseLearner(1, 80, 1)
        total = np.zeros(80)
        for _ in range(steps - 1):
            before = ln2.u.copy()
            ln2.step(DT, period, np.array([1.0]), 1.0, 0.0)
            total += (ln2.u - before)[0]
        covered = (steps - 1) * DT / period * 80
        assert total.sum() == pytest.approx(covered, rel=1e-9)
        assert np.max(total[: int(covered) - 1]) == pytest.approx(1.0, abs=1e-9)
        assert np.min(total[1: int(covered) - 1]) == pytest.approx(1.0, abs=1e-9)


# --- closed loop on a known plant ------------------------------------------------------------------


def _wave1(phase: float) -> float:
    return math.sin(2 * math.pi * phase) + 0.5 * math.sin(4 * math.pi * phase - 0.7) + 0.25 * math.sin(
        6 * math.pi * phase - 1.4)

K_RAD_PER_NM, F0_HZ, DAMPING = 4.4e4, 13.0, 0.5      # the vessel preset's tip model
LEVER_M = 0.01


def _run(rc: bool, period_fn, duration_s: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, list]:
    """α of the tip ``J ÿ = τ − k (y − θ(t)) − c ẏ`` (2 ms steps, implicit damping, torque held per 10 ms period and
    applied one period late), the vessel turning by θ = 0.25° s(φ) and its pivot moving by
    0.2 mm s(φ) along z, φ the integral of 1 / period_fn(t); controller: P (k_p = k) ± the
    adaptive repetitive law.  Returns (t, α error rad, [(t, period estimate, engaged, true phase,
    learner phase)])."""
    k = 1.0 / K_RAD_PER_NM
    w0 = 2 * np.pi * F0_HZ
    j, c = k / w0**2, 2 * DAMPING * w0 * k / w0**2
    inner = ReducedAttitudeController(k, 0.0)
    ctl = AdaptiveRepetitiveController(inner, DT, 1.0, 0.02, 9, (K_RAD_PER_NM, F0_HZ, DAMPING, DT)) if rc else inner
    rng = np.random.default_rng(seed)
    y = v = 0.0
    tau_next = tau = 0.0
    phase = 0.0
    n = round(duration_s / DT)
    ts, es, status = np.empty(n), np.empty(n), []
    for i in range(n):
        t = i * DT
        s = _wave1(phase)
        y_meas = y + 2e-5 * rng.standard_normal()
        pivot = np.array([0.0, 0.0, 2e-4 * s]) + 3e-5 * rng.standard_normal(3)
        n_w = n_from_angles(y_meas, 0.0, np.eye(3))
        st = ControlState(t, y_meas, 0.0, v, 0.0, n_w, np.zeros(3), np.eye(3), pivot + LEVER_M * n_w, 0.0, 0.0, True)
        out = ctl.step(st, DT)
        tau, tau_next = tau_next, float(out.tau_body_nm[1])       # α is driven by τ_By
        ts[i], es[i] = t, -y
        if rc:
            status.append((t, ctl.period_s, ctl.engaged, phase, math.nan if ctl.learner is None else ctl.learner.phase))
        for _ in range(5):
            theta = math.radians(0.25) * _wave1(phase)
            a = (tau - k * (y - theta) - c * v) / j
            v = (v + 2e-3 * (a + c * v / j)) / (1.0 + 2e-3 * c / j)   # implicit damping
            y += v * 2e-3
            phase += 2e-3 / period_fn(t)
    return ts, es, status


def _lines(t: np.ndarray, e: np.ndarray, period_s: float) -> np.ndarray:
    keep = t >= t[-1] - 10.0
    return np.array([abs(2 * np.mean(e[keep] * np.exp(-2j * np.pi * h * t[keep] / period_s))) for h in (1, 2, 3)])


def test_rejects_a_periodic_disturbance_of_unknown_period() -> None:
    period = 0.77
    t, e_fb, _ = _run(False, lambda t: period, 40.0)
    _, e_rc, status = _run(True, lambda t: period, 40.0)
    fb, rc = _lines(t, e_fb, period), _lines(t, e_rc, period)
    assert np.all(fb > 1e-4)                                      # feedback alone leaves each harmonic
    assert np.all(rc < fb / 2.5), (fb, rc)                       # each harmonic: 23x, 6.4x, 3.3x when written
    late = [(p, eng) for tt, p, eng, *_ in status if tt >= 20.0]
    assert all(eng for _, eng in late)
    assert max(abs(p / period - 1.0) for p, _ in late) < 5e-3


def test_relocks_while_the_period_drifts() -> None:
    """Heart rate rising 78 → 94 bpm over 60 s: the lock follows, the attenuation holds."""
    def period_fn(t: float) -> float:
        return 60.0 / (78.0 + 16.0 * t / 60.0)
    t, e_fb, _ = _run(False, period_fn, 60.0)
    _, e_rc, status = _run(True, period_fn, 60.0)
    late = [(tt, p) for tt, p, eng, *_ in status if tt >= 20.0 and eng]
    assert len(late) > 0.95 * len([s for s in status if s[0] >= 20.0])
    lag = PeriodEstimateConfig().window_s / 2
    assert max(abs(p / period_fn(tt - lag) - 1.0) for tt, p in late) < 0.01
    keep = t >= 50.0
    assert np.std(e_rc[keep]) < np.std(e_fb[keep]) / 2.0


def test_learner_phase_stays_on_the_beat_while_the_heart_rate_swings() -> None:
    """Heart rate 75 ± 6 bpm over 12 s: the period estimate lags it by half its window (error up
    to 4 % and more); the phase-locked loop keeps the learner's phase within 0.4 cycle peak to
    peak of the true beat's (0.30 when written; integrating 1 / T̂ alone: 0.56)."""
    def period_fn(t: float) -> float:
        return 60.0 / (75.0 + 6.0 * math.sin(2 * math.pi * t / 12.0))
    t, e_fb, _ = _run(False, period_fn, 40.0)
    _, e_rc, status = _run(True, period_fn, 40.0)
    rel = np.array([(ph_true - ph_ln) for tt, _, eng, ph_true, ph_ln in status if tt >= 12.0 and eng])
    rel = np.unwrap(2 * np.pi * rel) / (2 * np.pi)
    assert rel.size > 2500 and np.ptp(rel) < 0.4, np.ptp(rel)
    slip = [abs(p / period_fn(tt) - 1.0) for tt, p, eng, *_ in status if tt >= 12.0 and eng]
    assert max(slip) > 0.04                                     # the estimate alone would slip
    keep = t >= 25.0        # the error's std: 1.9x below feedback alone when written (1.1x without the loop)
    assert np.std(e_rc[keep]) < np.std(e_fb[keep]) / 1.5


@pytest.mark.parametrize(("gain", "lead_s"), [(-0.1, 0.02), (float("nan"), 0.02), (1.0, -0.01), (1.0, float("inf"))])
def test_bad_gain_or_lead_rejected_like_the_papers_law(gain: float, lead_s: float) -> None:
    """One check serves both laws: the same inputs fail both, with the same message."""
    from control.controllers.repetitive import RepetitiveController

    inner = ReducedAttitudeController(1e-6)
    with pytest.raises(ValueError) as paper:
        RepetitiveController(inner, 1.0, DT, gain, lead_s)
    with pytest.raises(ValueError) as adaptive:
        AdaptiveRepetitiveController(inner, DT, gain, lead_s, 9, (K_RAD_PER_NM, F0_HZ, DAMPING, DT))
    assert str(paper.value) == str(adaptive.value)
