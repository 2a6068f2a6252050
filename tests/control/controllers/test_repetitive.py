import dataclasses

import numpy as np
import pytest

from control.controllers.attitude import ReducedAttitudeController
from control.controllers.repetitive import PeriodicLearner, RepetitiveController, q_filter
from tests.control.controllers.plant import WATER, AxisPlant, make_state

DT = 0.01


def test_q_filter_centred_impulse_and_wraparound():
    m, nq = 133, 17
    u = np.zeros(m)
    u[60] = 1.0
    y = q_filter(u, nq)
    assert np.flatnonzero(y).tolist() == list(range(52, 69))
    assert y[52:69] == pytest.approx(np.full(17, 1 / 17))
    assert np.sum(np.arange(m) * y) == pytest.approx(60.0)        # stays centred: zero phase
    u = np.zeros(m)
    u[3] = 1.0
    y = q_filter(u, nq)
    assert np.flatnonzero(y).tolist() == [*range(0, 12), *range(128, 133)]
    assert y.sum() == pytest.approx(1.0)
    assert q_filter(np.full((2, m), 0.7), nq) == pytest.approx(np.full((2, m), 0.7))
    with pytest.raises(ValueError):
        q_filter(u, 16)


def test_q_filter_zero_phase_on_periodic_sinusoid():
    """A cycle-periodic sinusoid keeps its phase; its gain is the Dirichlet kernel."""
    m, nq, k = 120, 17, 3
    i = np.arange(m)
    u = np.sin(2 * np.pi * k * i / m + 0.4)
    gain = np.sin(np.pi * k * nq / m) / (nq * np.sin(np.pi * k / m))
    assert q_filter(u, nq) == pytest.approx(gain * u, abs=1e-12)


def test_update_index_convention_phase_lead():
    """e at sample i updates u[(i − d) mod M]; the applied correction at i is u[i] (before learning)."""
    lrn = PeriodicLearner(1, period_s=1.0, dt_s=DT, lead_s=0.05, window=1)
    assert (lrn.m, lrn.lead_samples) == (100, 5)
    lrn.step(0.0, np.array([0.0]), 1.0)                           # phase origin t0 = 0
    out = lrn.step(0.03, np.array([1.0]), 2.0)
    assert out == pytest.approx([0.0])
    assert np.flatnonzero(lrn.u[0]).tolist() == [98] and lrn.u[0, 98] == pytest.approx(2.0)
    lrn.step(0.50, np.array([1.0]), 1.0)
    assert lrn.u[0, 45] == pytest.approx(1.0)
    assert lrn.step(0.45, np.array([0.0]), 1.0) == pytest.approx([1.0])   # applied at its own sample
    assert lrn.cycle_index == 0
    assert lrn.step(1.98, np.array([0.0]), 1.0) == pytest.approx([2.0])   # next cycle, sample 98
    assert lrn.cycle_index == 1


def test_q_filter_runs_after_each_cycle():
    lrn = PeriodicLearner(1, period_s=1.0, dt_s=DT, lead_s=0.0, window=3)
    lrn.step(0.0, np.array([0.0]), 1.0)
    lrn.step(0.40, np.array([3.0]), 1.0)
    assert lrn.u[0, 39:42] == pytest.approx([0.0, 3.0, 0.0])     # not yet filtered
    lrn.step(1.00, np.array([0.0]), 1.0)                          # cycle 1 starts
    assert lrn.u[0, 39:42] == pytest.approx([1.0, 1.0, 1.0])


def _run(gain: float, cycles: int, f_hz: float = 0.75, amp_rad: float = np.radians(5.0), kp: float = 1.65e-6):
    """Water plant (15 ms delay, f0 = 2.9 Hz: lagging), per-cycle RMS errors (cycles, 2)."""
    pa = AxisPlant(WATER["K"], WATER["f0_hz"], WATER["D"], WATER["Td_s"], DT)
    pb = AxisPlant(WATER["K"], WATER["f0_hz"], WATER["D"], WATER["Td_s"], DT)
    period = 1.0 / f_hz
    rc = RepetitiveController(ReducedAttitudeController(kp), period, DT, gain, lead_s=0.065, window=17)
    n = round(cycles * period / DT)
    err = np.zeros((n, 2))
    for k in range(n):
        t = k * DT
        ar = amp_rad * np.sin(2 * np.pi * f_hz * t)
        br = 0.5 * amp_rad * np.cos(2 * np.pi * f_hz * t)
        a, b = pa.y, pb.y
        out = rc.step(make_state(t, a, b, ar, br), DT)
        pb.step(out.tau_body_nm[0])              # τx drives β
        pa.step(out.tau_body_nm[1])              # τy drives α
        err[k] = ar - a, br - b
    edges = [round(j * period / DT) for j in range(cycles + 1)]
    rms = np.array([np.sqrt(np.mean(err[edges[j]:edges[j + 1]] ** 2, axis=0)) for j in range(cycles)])
    return rms, rc


def test_learning_reduces_tracking_error_5x_in_10_cycles():
    """0.75 Hz (M = 133.3 samples: not an integer), 5° α / 2.5° β on the lagging water plant."""
    rms, rc = _run(gain=0.5, cycles=11)
    rms_pd, _ = _run(gain=0.0, cycles=11)          # the PD loop alone, same reference
    assert np.all(rms_pd[10] > 0.9 * rms_pd[2])     # ... does not improve with cycles
    reduction = rms_pd[10] / rms[10]
    print(f"RMS (α, β) PD only {np.degrees(rms_pd[10])} deg, RC cycle 10 {np.degrees(rms[10])} deg, "
          f"reduction {reduction}, vs RC cycle 0 {rms[0] / rms[10]}")
    assert np.all(reduction >= 5.0)
    assert np.all(rms[0] / rms[10] >= 5.0)
    assert rc.cycle_index == 10
    assert rc.u_rc_nm.shape == (2, 133)


def test_reset_and_reference_change_forget():
    rc = RepetitiveController(ReducedAttitudeController(1e-6), 1.0, DT, 0.5)
    for k in range(150):
        rc.step(make_state(k * DT, 0.0, 0.0, 0.01, -0.01), DT)
    assert rc.cycle_index == 1 and np.any(rc.u_rc_nm != 0)
    out = rc.step(make_state(1.5, 0.0, 0.0, 0.0, 0.0), DT)
    assert out.info["tau_rc_nm"][1] > 0 > out.info["tau_rc_nm"][0]   # α → τ_By, β → τ_Bx
    rc.set_reference(period_s=2.0)
    assert rc.cycle_index == 0 and rc.u_rc_nm.shape == (2, 200) and not np.any(rc.u_rc_nm)
    rc.step(make_state(5.0, 0.0, 0.0, 0.01, 0.0), DT)
    rc.reset()
    assert not np.any(rc.u_rc_nm)


def test_no_learning_without_valid_pose():
    rc = RepetitiveController(ReducedAttitudeController(1e-6), 1.0, DT, 0.5)
    for k in range(50):
        rc.step(make_state(k * DT, 0.0, 0.0, 0.01, 0.01, pose_valid=False), DT)
    assert not np.any(rc.u_rc_nm)


def test_bad_parameters():
    inner = ReducedAttitudeController(1e-6)
    with pytest.raises(ValueError):
        RepetitiveController(inner, 1.0, DT, -0.1)
    with pytest.raises(ValueError):
        RepetitiveController(inner, 0.01, DT, 0.5)          # one sample per period
    with pytest.raises(ValueError):
        RepetitiveController(inner, 1.0, DT, 0.5, window=16)
    rc = RepetitiveController(inner, 1.0, DT, 0.5)
    rc.step(make_state(1.0, 0.0, 0.0, 0.0, 0.0), DT)
    with pytest.raises(ValueError):
        rc.step(make_state(0.5, 0.0, 0.0, 0.0, 0.0), DT)    # before the phase origin


LAG_K, LAG_F0, LAG_D, LAG_TD = 4.03e4, 12.27, 0.517, 0.03    # the vessel tip model, 30 ms actuation delay
LAG_KP = 0.5 / 4.03e4                                          # P feedback, loop gain k_p K = 0.5
LAG_T, LAG_HARM = 0.8, ((1, 2.0), (2, 1.0), (3, 0.5))          # reference period (s), (k, amplitude deg)


def _run_lagged(lag_s: float, gain: float, lead_s: float, window: int, cycles: int) -> tuple[np.ndarray, object]:
    """α on the vessel plant, P feedback on the angle now; the learner sees the angle ``lag_s``
    ago (an exact smoother).  Returns the complex error line per cycle and harmonic (cycles, 3)."""
    plant = AxisPlant(LAG_K, LAG_F0, LAG_D, LAG_TD, DT)
    rc = RepetitiveController(ReducedAttitudeController(LAG_KP), LAG_T, DT, gain, lead_s, window, lag_s)
    m, n_lag = round(LAG_T / DT), round(lag_s / DT)
    hist = [0.0] * (n_lag + 1)
    n = cycles * m
    err = np.zeros(n)
    for k in range(n):
        t = k * DT
        ref = sum(np.radians(a) * np.sin(2 * np.pi * h * t / LAG_T) for h, a in LAG_HARM)
        y = plant.y
        hist = [*hist[1:], y]
        st = dataclasses.replace(make_state(t, y, 0.0, ref, 0.0), lagged_rad=(hist[0], 0.0) if lag_s > 0 else None)
        out = rc.step(st, DT)
        plant.step(out.tau_body_nm[1])
        err[k] = ref - y
    ph = np.exp(-2j * np.pi * np.arange(m) / m)
    lines = np.array([[2.0 * np.mean(err[j * m:(j + 1) * m] * ph ** h) for h, _ in LAG_HARM] for j in range(cycles)])
    return lines, rc


def test_lagged_learner_matches_the_closed_form_per_harmonic() -> None:
    """The learner fed the angle 130 ms old (the fluoroscopy lag), its lead counted from the
    error's time: per harmonic, the per-cycle contraction and the error it converges to match
    ``Q (1 − g k_p T e^{jωd})`` and ``S r (1 − Q) / (1 − Q (1 − g k_p T e^{jωd}))`` with ``S``,
    ``T`` from the plant's own transfer function (the lag does not appear: it is undone by the
    store index).  Stored at the tick's bin without the lag, the same gains do not converge."""
    plant = AxisPlant(LAG_K, LAG_F0, LAG_D, LAG_TD, DT)
    lag, gain, lead, window = 0.13, 1.0, 0.04, 5
    f = np.array([h / LAG_T for h, _ in LAG_HARM])
    g = plant.frf(f)
    t_frf, s_frf = g / (1 + LAG_KP * g), 1 / (1 + LAG_KP * g)
    q = np.sin(np.pi * f * window * DT) / (window * np.sin(np.pi * f * DT))
    one = 1.0 - gain * LAG_KP * t_frf * np.exp(2j * np.pi * f * round(lead / DT) * DT)
    rho = q * one
    r = np.array([np.radians(a) / 1j for _, a in LAG_HARM])       # sin line: amplitude / j
    e_inf = s_frf * r * (1 - q) / (1 - rho)
    assert np.all(np.abs(rho) < 0.9)                                # the precondition: it converges
    lines, rc = _run_lagged(lag, gain, lead, window, 40)
    assert rc.lag_s == pytest.approx(lag)
    measured = (lines[6] - e_inf) / (lines[5] - e_inf)
    print(f"contraction per cycle: predicted {np.round(rho, 4)}, measured {np.round(measured, 4)}; "
          f"left |e| deg predicted {np.round(np.degrees(np.abs(e_inf)), 5)}, "
          f"measured {np.round(np.degrees(np.abs(lines[-1])), 5)}")
    # the errors of a cycle's last lag are learned after its Q-filter ran (one cycle's filtering
    # later): a small departure from the LTI model that grows with the harmonic (|1 − Q|)
    assert np.abs(measured - rho) == pytest.approx(np.zeros(3), abs=0.08)
    assert abs(measured[0] - rho[0]) < 0.01
    assert np.abs(lines[-1]) == pytest.approx(np.abs(e_inf), rel=0.05, abs=np.radians(2e-4))
    # feedback alone leaves |S r|; learning removes most of it
    assert np.all(np.abs(lines[-1]) < 0.2 * np.abs(s_frf * r))
    # the lag ignored in the store index (the lead then short by the lag): no convergence
    wrong, _ = _run_lagged(lag, gain, max(lead - lag, 0.0), window, 40)
    print(f"lag not undone: |e| deg after 40 cycles {np.round(np.degrees(np.abs(wrong[-1])), 4)}")
    assert np.abs(wrong[-1, 0]) > 2.0 * np.abs(lines[-1, 0])
