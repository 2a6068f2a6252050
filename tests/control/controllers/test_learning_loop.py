"""Two learners on one loop (control.controllers.learning_loop, the respiratory channel of
control.controllers.adaptive_repetitive) against independent oracles:

- a synthetic two-period signal: the cardiac and the respiratory estimators each find their own
  period;
- a known plant (the vessel preset's tip model discretised exactly, one sample of delay, P
  feedback) with a two-period disturbance of known harmonics: the error line at each harmonic
  after the learners converged matches the closed form ``|S / ((1 + T R_c)(1 + T_c R_r))|`` (with
  both learners), ``|S / (1 + T R_c)|`` (cardiac alone) and ``|S| = |1 / (1 + L)|`` (feedback
  alone), with ``S``, ``T`` from the plant's own transfer function;
- the combined loop's stability, from the eigenvalues of the lifted linear model (plant, P and
  both learners as linear recursions over their memories) against the frequency-domain rule.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.controllers.adaptive_repetitive import AdaptiveRepetitiveController, RhythmLearning
from control.controllers.attitude import ReducedAttitudeController
from control.controllers.base import ControlState
from control.controllers.config import RespiratoryConfig
from control.controllers.learning_loop import Learner, closed_by, contraction, learner_frf
from control.controllers.period_estimator import PeriodEstimateConfig, PeriodEstimator
from control.frames import n_from_angles
from tests.control.controllers.plant import AxisPlant

DT = 0.01
K_RAD_PER_NM, F0_HZ, DAMPING = 4.03e4, 12.27, 0.517     # the vessel preset's identified tip model
KP = 1.44e-5                                             # the designed k_p (loop gain k_p K = 0.58)
CARDIAC = Learner(1.35, 0.01, 9, 0.4, 1.5)               # the designed cardiac learner
RESP_EST = RespiratoryConfig().estimate
T_CARDIAC, T_RESP = 0.8, 4.0                             # whole samples: the harmonics are exact lines
C_HARM = ((1, 0.2, 0.0), (2, 0.1, -0.7), (3, 0.05, -1.4))   # (k, amplitude deg, phase rad)
R_HARM = ((1, 0.3, 0.0), (2, 0.06, 1.57))


def _disturbance_deg(t: np.ndarray | float) -> tuple:
    c = sum(a * np.sin(2 * np.pi * k * np.asarray(t) / T_CARDIAC + p) for k, a, p in C_HARM)
    r = sum(a * np.sin(2 * np.pi * k * np.asarray(t) / T_RESP + p) for k, a, p in R_HARM)
    return c, r


def test_estimators_find_both_periods_of_a_two_period_signal() -> None:
    """Cardiac 0.83 s (three harmonics) on respiration 4.2 s (two harmonics, five times the
    amplitude) plus noise: each estimator locks to its own period within 0.5 %."""
    t = np.arange(round(30.0 / DT)) * DT
    c = sum(a * np.sin(2 * np.pi * k * t / 0.83 + p) for k, a, p in C_HARM)
    r = sum(5 * a * np.sin(2 * np.pi * k * t / 4.2 + p) for k, a, p in R_HARM)
    x = np.vstack([c + r, 0.5 * (c + r)]) + 0.05 * np.random.default_rng(4).standard_normal((2, t.size))
    cardiac, resp = PeriodEstimator(PeriodEstimateConfig(), DT, 2), PeriodEstimator(RESP_EST, DT, 2)
    for k in range(t.size):
        cardiac.push(x[:, k])
        resp.push(x[:, k])
    assert cardiac.locked and cardiac.period_s == pytest.approx(0.83, rel=5e-3)
    assert resp.locked and resp.period_s == pytest.approx(4.2, rel=5e-3)


def _simulate(cardiac: bool, resp: RhythmLearning | None, duration_s: float) -> tuple[np.ndarray, np.ndarray, object]:
    """α of the plant with output disturbance d (the vessel turning), measured y + d; the
    learners' estimators see d as the pivot's motion.  Returns (t, error rad, controller)."""
    plant = AxisPlant(K_RAD_PER_NM, F0_HZ, DAMPING, DT, DT)
    inner = ReducedAttitudeController(KP, 0.0)
    ctl = (AdaptiveRepetitiveController(inner, DT, CARDIAC.gain if cardiac else 0.0, CARDIAC.lead_s, CARDIAC.window,
                                        (K_RAD_PER_NM, F0_HZ, DAMPING, DT), respiratory=resp)
           if cardiac or resp is not None else inner)
    n = round(duration_s / DT)
    ts, es = np.arange(n) * DT, np.empty(n)
    dc, dr = _disturbance_deg(ts)
    d = np.radians(dc + dr)
    for i in range(n):
        y = plant.y + d[i]
        n_w = n_from_angles(y, 0.0, np.eye(3))
        pivot = np.array([0.0, 0.0, 1e-3 * d[i]])
        st = ControlState(ts[i], y, 0.0, 0.0, 0.0, n_w, np.zeros(3), np.eye(3), pivot + 0.01 * n_w, 0.0, 0.0, True)
        plant.step(float(ctl.step(st, DT).tau_body_nm[1]))   # α is driven by τ_By
        es[i] = -y
    return ts, es, ctl


def _lines(t: np.ndarray, e: np.ndarray, analysis_s: float = 20.0) -> dict[tuple[str, int], complex]:
    keep = t >= t[-1] + DT - analysis_s - 1e-9       # whole cycles of both periods
    out = {}
    for name, period, harm in (("c", T_CARDIAC, C_HARM), ("r", T_RESP, R_HARM)):
        for k, _, _ in harm:
            out[(name, k)] = 2 * np.mean(e[keep] * np.exp(-2j * np.pi * k * t[keep] / period))
    return out


def _disturbance_lines() -> dict[tuple[str, int], complex]:
    t = np.arange(round(20.0 / DT)) * DT
    dc, dr = _disturbance_deg(t)
    return _lines(t, -np.radians(dc + dr))


def _freq(key: tuple[str, int]) -> float:
    return key[1] / (T_CARDIAC if key[0] == "c" else T_RESP)


@pytest.mark.parametrize("case", ["feedback", "cardiac", "both", "both_tracked"])
def test_attenuation_at_each_harmonic_matches_the_closed_form(case: str) -> None:
    """``both``: the respiratory learner's phase from its window estimate (and the phase-locked
    loop); ``both_tracked``: from the phase tracker (control.controllers.phase_tracker)."""
    resp = (RhythmLearning(0.74, CARDIAC.lead_s, 21, RESP_EST, 2, tracked=case == "both_tracked")
            if case.startswith("both") else None)
    # lock (cardiac 6.5 s, respiratory 21 s) and converge: every line within 0.1 dB of the model at 150 s
    duration = {"feedback": 30.0, "cardiac": 50.0}.get(case, 140.0)
    t, e, ctl = _simulate(case != "feedback", resp, duration)
    got, d0 = _lines(t, e), _disturbance_lines()
    plant = AxisPlant(K_RAD_PER_NM, F0_HZ, DAMPING, DT, DT)
    for key, line in got.items():
        f = np.array([_freq(key)])
        g = plant.frf(f)
        s, t_frf = 1.0 / (1.0 + KP * g), g / (1.0 + KP * g)
        model = s
        if case != "feedback":
            assert ctl.engaged and ctl.period_s == pytest.approx(T_CARDIAC, rel=2e-3)
            r_c = learner_frf(f, CARDIAC.gain * KP, CARDIAC.lead_s, CARDIAC.window, ctl.period_s, DT)
            model = s / (1.0 + t_frf * r_c)
            if case.startswith("both"):
                assert ctl.respiratory_engaged and ctl.respiratory_period_s == pytest.approx(T_RESP, rel=5e-3)
                first = Learner(CARDIAC.gain, CARDIAC.lead_s, CARDIAC.window, ctl.period_s, ctl.period_s)
                t_c = closed_by(f, t_frf, KP, first, DT)[0]
                r_r = learner_frf(f, resp.gain * KP, resp.lead_s, resp.window, ctl.respiratory_period_s, DT, 2)
                model = model / (1.0 + t_c * r_r)
        want = abs(model[0]) * abs(d0[key])
        # the model is linear time-invariant, the learners filter once a cycle: on a learner's own
        # harmonics within 0.1 dB when written, off them (respiration, cardiac learner alone) 0.9 dB.
        # The tracked phase carries a ripple once a breath (the waveform's second harmonic through
        # the tracker's band), so its bins are not evenly spaced in time: the learner is
        # periodically time-varying, its respiratory lines within 1 dB of the model when written
        # (+0.4 dB at ×1, +0.9 dB at ×2)
        tol = 1.5 if key[0] == "r" and case in ("cardiac", "both_tracked") else 0.5
        assert 20 * math.log10(abs(line) / want) == pytest.approx(0.0, abs=tol), (key, abs(line), want)
    if case != "feedback":   # and the learners do reject: ≥ 10 dB below feedback alone at every line they learn
        learned = [k for k in got if k[0] == "c" or case.startswith("both")]
        fb = {k: abs(1.0 / (1.0 + KP * plant.frf(_freq(k))[0])) * abs(d0[k]) for k in learned}
        assert all(abs(got[k]) < fb[k] / math.sqrt(10.0) for k in learned), {k: (abs(got[k]), fb[k]) for k in learned}


def test_designed_respiratory_learner_contracts_on_a_finer_grid() -> None:
    """The design (vessel preset at 437 mm, the designed feedback and cardiac learner) checked on
    a grid 4× finer in frequency and 8× in heart period than the rule's: both learners contract
    at every frequency ≥ 0.05 Hz, heart period 0.4–1.5 s and plant gain ×0.5–1.5; eight times the
    respiratory gain does not, and the combined figures say so."""
    from control.controllers.design import GAIN_SCALES, learning_frf
    from control.controllers.learning_loop import SECOND_PASSES, combined_contraction, design_second_learner
    from control.controllers.resolve import design_for, loop_of, plant_of
    from control.trials import load_spec, spec_config

    spec = load_spec("config/trials/physio_cerebral.yaml")
    cfg = spec_config(spec)
    d = design_for(cfg, spec.environment)
    plant, loop, a, rc = plant_of(cfg, spec.environment), loop_of(cfg), d.attitude, d.repetitive
    est = cfg.controllers.repetitive.estimate
    cardiac = Learner(rc.gain, rc.lead_ms * 1e-3, rc.window, est.period_min_s, est.period_max_s)
    resp = design_second_learner(plant, loop, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model, cardiac,
                                 RESP_EST.period_min_s, RESP_EST.period_max_s)
    second = Learner(resp.gain, resp.lead_ms * 1e-3, resp.window, RESP_EST.period_min_s, RESP_EST.period_max_s,
                     SECOND_PASSES)
    f = np.geomspace(0.05, 49.9, 2000)
    t = learning_frf(f, plant, loop, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model)
    periods = np.linspace(est.period_min_s, est.period_max_s, 256)
    for scale in GAIN_SCALES:
        rho_c = contraction(f, scale * t, cardiac.gain * a.kp_nm_per_rad, cardiac.lead_s, cardiac.window,
                            cardiac.period_s, loop.t_s)
        assert rho_c.max() < 1.0
        for chunk in np.array_split(periods, 8):
            one = Learner(cardiac.gain, cardiac.lead_s, cardiac.window, float(chunk[0]), float(chunk[-1]))
            t_c = closed_by(f, scale * t, a.kp_nm_per_rad, one, loop.t_s)
            rho_r = contraction(f, t_c, second.gain * a.kp_nm_per_rad, second.lead_s, second.window,
                                second.period_s, loop.t_s, SECOND_PASSES)
            assert rho_r.max() < 1.0, (scale, chunk[0], rho_r.max())
    ok = combined_contraction(plant, loop, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model, cardiac, second)
    assert ok.rho_first < 1.0 and ok.rho_second < 1.0 and ok.learning_gain_margin_db >= 20 * math.log10(1.5)
    over = Learner(8 * second.gain, second.lead_s, second.window, second.period_min_s, second.period_max_s,
                   SECOND_PASSES)
    bad = combined_contraction(plant, loop, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model, cardiac, over)
    assert bad.rho_second > 1.0 and bad.learning_gain_margin_db == 0.0
