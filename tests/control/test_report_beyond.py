"""The "Beyond the paper" figures from hand-made rows with known content: harmonic lines by the
true cardiac phase under a drifting heart rate (synchronous demodulation against the amplitudes
put in) and the lock figures."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from control.report_beyond import harmonic_lines, lock_figures


def _rows(t: np.ndarray, phase: np.ndarray, a_deg: dict[int, float], resp_deg: float, period: np.ndarray,
          est: np.ndarray, engaged: np.ndarray, resp2_deg: float = 0.0, resp_est: np.ndarray | None = None
          ) -> list[dict]:
    alpha = 2.0 + sum(a * np.sin(2 * np.pi * k * phase + 0.3 * k) for k, a in a_deg.items())
    alpha = alpha + resp_deg * np.sin(2 * np.pi * 0.25 * t) + resp2_deg * np.sin(2 * np.pi * 0.5 * t + 1.0)
    beta = 0.5 * (alpha - 2.0)                                     # β carries half of it
    resp_est = np.full(t.size, np.nan) if resp_est is None else resp_est
    return [{"t_s": float(t[i]), "alpha_true_deg": float(alpha[i]), "alpha_ref_deg": 2.0,
             "beta_true_deg": float(beta[i]), "beta_ref_deg": 0.0, "cardiac_phase_true": float(phase[i]),
             "heart_period_true_s": float(period[i]), "disturbance_period_s": float(est[i]),
             "compensation_engaged": int(engaged[i]), "respiratory_period_s": float(resp_est[i]),
             "respiratory_engaged": int(np.isfinite(resp_est[i]))} for i in range(t.size)]


def test_harmonic_lines_follow_a_drifting_heart_rate() -> None:
    t = np.arange(0, 40.0, 0.01)
    hr = 70.0 + 20.0 * t / 40.0                                    # 70 → 90 bpm
    phase = np.cumsum(hr / 60.0) * 0.01
    amps = {1: 0.1, 2: 0.04, 3: 0.02}
    rows = _rows(t, phase, amps, 0.15, 60.0 / hr, np.full(t.size, np.nan), np.zeros(t.size), resp2_deg=0.03)
    lines = harmonic_lines(rows, 20.0, 0.25)
    scale = math.hypot(1.0, 0.5)                                   # α and β combined
    for k, a in amps.items():
        assert lines[f"h{k}"] == pytest.approx(a * scale, rel=5e-3)
    assert lines["r1"] == pytest.approx(0.15 * scale, rel=5e-3)
    assert lines["r2"] == pytest.approx(0.03 * scale, rel=5e-3)
    rms = math.sqrt(sum(a * a / 2 for a in amps.values()) + 0.15**2 / 2 + 0.03**2 / 2) * scale
    assert lines["rms"] == pytest.approx(rms, rel=0.02)


def test_lock_figures() -> None:
    t = np.arange(0, 20.0, 0.01)
    period = np.full(t.size, 0.8)
    engaged = t >= 6.5
    est = np.where(engaged, 0.8 * (1 + 0.01 * np.sin(t)), np.nan)
    rows = _rows(t, t / 0.8, {1: 0.1}, 0.0, period, est, engaged)
    lk = lock_figures(rows)
    assert lk["lock_s"] == pytest.approx(6.5, abs=0.011)
    assert lk["engaged_frac"] == 1.0
    assert lk["period_err_max"] == pytest.approx(0.01, rel=0.01)
    none = lock_figures(_rows(t, t / 0.8, {1: 0.1}, 0.0, period, est, np.zeros(t.size)))
    assert none["lock_s"] is None and none["engaged_frac"] == 0.0
    # the respiratory learner against the twin's constant breathing period (4 s at 15 /min)
    resp_est = np.where(t >= 12.0, 4.0 * (1 - 0.02 * np.cos(t)), np.nan)
    lk = lock_figures(_rows(t, t / 0.8, {1: 0.1}, 0.0, period, est, engaged, resp_est=resp_est), 0.25)
    assert lk["resp_lock_s"] == pytest.approx(12.0, abs=0.011) and lk["resp_engaged_frac"] == 1.0
    assert lk["resp_period_err_max"] == pytest.approx(0.02, rel=0.01)
    assert lk["lock_s"] == pytest.approx(6.5, abs=0.011)


def test_fluoroscopy_closed_loop_is_graded_against_the_stereo_run() -> None:
    """The fluoroscopy row's verdict: α RMSE within 1.5× the 15 Hz stereo run holds, beyond it
    differs with the reason, and without the stereo run nothing is claimed."""
    from pathlib import Path

    from control.report import ReportRun
    from control.report_beyond import fluoro_vs_stereo

    run = ReportRun(out_dir=Path("."), quick=True)
    assert "not available" in fluoro_vs_stereo(run, {"rmse_true_deg": {"alpha": 0.3}})
    run.trials["alpha_437mm_15hz"] = {"metrics": {"rmse_true_deg": {"alpha": 0.2}}}
    assert "1.50× the 15 Hz stereo run (0.200°): *holds*" in fluoro_vs_stereo(run, {"rmse_true_deg": {"alpha": 0.3}})
    text = fluoro_vs_stereo(run, {"rmse_true_deg": {"alpha": 0.64}})
    # the designed lags (latency + one frame: 130 / 80 ms) and the prediction the learners avoid
    assert "3.20×" in text and "*differs*" in text and "error 130 / 80 ms before the tick" in text
    assert "prediction across 60 / 4 ms" in text
    bias = [float(x) for x in re.findall(r"which is ([0-9.]+) / ([0-9.]+) % off the true angle", text)[0]]
    assert bias[0] > bias[1] > 0.0          # the longer prediction leaves the larger estimate bias


@pytest.mark.parametrize("first_row_nan", [False, True])
def test_respiratory_lines_follow_the_true_respiratory_phase(first_row_nan: bool) -> None:
    """Breathing 15 ± 3 /min: the lines by the rows' true respiratory phase are the amplitudes
    put in; the lock figures compare against the period that phase gives.  Also when the first
    row has no true phase (a trial's first row comes before the twin's first sample): the
    former code then fell back to the constant 15 /min for every row."""
    t = np.arange(0, 60.0, 0.01)
    ph_r = (15.0 * t + 3.0 * 30.0 * (1 - np.cos(2 * np.pi * t / 30.0)) / (2 * np.pi)) / 60.0
    rows = _rows(t, t / 0.8, {}, 0.0, np.full(t.size, 0.8), np.full(t.size, np.nan), np.zeros(t.size),
                 resp_est=np.full(t.size, 4.0))
    for i, r in enumerate(rows):
        r["alpha_true_deg"] = 2.0 + 0.2 * math.sin(2 * math.pi * ph_r[i]) + 0.05 * math.sin(4 * math.pi * ph_r[i])
        r["beta_true_deg"] = 0.0
        r["respiratory_phase_true"] = float(ph_r[i])
    if first_row_nan:
        rows[0]["respiratory_phase_true"] = float("nan")
    lines = harmonic_lines(rows, 30.0, 0.25)
    assert lines["r1"] == pytest.approx(0.2, rel=5e-3) and lines["r2"] == pytest.approx(0.05, rel=5e-3)
    lk = lock_figures(rows, 0.25)
    assert lk["resp_period_err_max"] == pytest.approx(3.0 / 15.0, rel=0.01)   # 4 s against 60 / (15 ± 3)
