"""Identification at the present pose as a trial in the loop (``control.sysid.live``) on the batch
twin: it holds the pose, recovers the twin preset's plant and hands the loop back idle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import Config, config_from_dict, deep_merge, load_config_dict
from control.runtime import build_runtime
from control.sysid.estimate import FrfEstimate
from control.sysid.experiment import excitation
from control.sysid.fit import fit_model, model_frf
from control.sysid.live import analyse, start_identification
from control.sysid.multisine import SysidConfig
from control.sysid.results import fit_problems
from tests.control.test_runtime import _steps
from tests.harness import ROOT

# The oracle: the ideal twin's linear chain -- its vessel preset (K, f0, D), its first-order current
# loop (24.5 Hz) and the rest of the preset's delay budget as a pure delay -- fitted with the same
# second-order-plus-delay model on the same lines (a second-order fit folds part of the amplifier's
# lag into f0, D and T_d).  What the run adds, the tolerances allow: tracking and estimation noise,
# the closed loop, the field's gain saturation and the sampled data.
IDEAL = ROOT / "config" / "overlays" / "ideal_twin.yaml"
REL_TOL = {"K_rad_per_nm": 0.10, "f0_hz": 0.05, "damping": 0.15}
DELAY_TOL_S = 0.0015


def chain_oracle(cfg: Config, freq_hz: np.ndarray, preset: str = "vessel") -> dict[str, float]:
    """K, f0, D, T_d of the model fitted to the twin's noise-free linear chain at ``freq_hz``."""
    p, a = cfg.twin.guidewire.presets[preset], cfg.twin.amplifier
    assert a.order == 1, "the oracle models the first-order current loop"
    w, wa = 2 * np.pi * freq_hz, 2 * np.pi * a.bandwidth_hz
    g = model_frf(freq_hz, p.K_rad_per_nm, p.f0_hz, p.damping, p.delay_s - 1 / wa) / (1 + 1j * w / wa)
    one = np.ones(freq_hz.size)
    est = FrfEstimate(freq_hz, np.arange(1, freq_hz.size + 1), g, 0.01 * np.abs(g), 0.01 * np.abs(g), 0 * one,
                      g[None], g[None, None], one[None], 1, 1)
    return {k: v for k, v in fit_model(est).as_dict().items() if k in ("K_rad_per_nm", "f0_hz", "damping", "delay_s")}


def assert_recovers(params: dict, oracle: dict, extra_delay_s: float = 0.0) -> None:
    for key, tol in REL_TOL.items():
        assert abs(params[key] - oracle[key]) <= tol * oracle[key], (key, params[key], params[f"{key}_se"], oracle)
    assert abs(params["delay_s"] - (oracle["delay_s"] + extra_delay_s)) <= DELAY_TOL_S, (params["delay_s"], oracle)


def _sysid(**kw) -> SysidConfig:
    base = {"dt_s": 0.01, "period_s": 1.0, "f_max_hz": 25.0, "amplitude_nm": math.radians(0.5) / 4.4e4,
            "realisations": 3, "periods": 3, "transient_periods": 1, "axis": "alpha", "seed": 1}
    return SysidConfig(**{**base, **kw})


def test_identification_at_the_present_pose_recovers_the_twin() -> None:
    cfg = config_from_dict(deep_merge(load_config_dict([IDEAL]), {"loop": {"pose_source": "twin_pose"}}))
    rt = build_runtime(cfg, seed=3, realtime=False, preset="vessel")
    assert rt.submit({"type": "claim", "owner": "operator"}, source="server")["ok"]
    _steps(rt, 1)
    for cmd in ({"type": "mode", "mode": "attitude"}, {"type": "setpoint", "alpha_deg": 3.0, "beta_deg": 2.0}):
        assert rt.submit(cmd, source="operator")["ok"]
    for _ in range(100):
        rt.submit({"type": "command", "enable": True}, source="operator")
        _steps(rt, 1)
    assert rt.state() == "running"
    s = _sysid()
    d = start_identification(rt, s)
    held = rt.last_frame.tip
    assert rt.owner == "trial" and d.hold_rad == pytest.approx((math.radians(held.alpha_deg),
                                                                math.radians(held.beta_deg)))
    assert np.any(d.bias_body_nm != 0.0)
    alphas = []
    while d.state in ("queued", "running"):
        alphas.append(_steps(rt, 1)[0].tip.alpha_deg)
    assert d.state == "done" and d.n_recorded == d.n_samples == 900
    # the pose was held: the tip stayed about the setpoint it was at
    assert abs(np.mean(alphas) - held.alpha_deg) < 0.2
    assert rt.owner is None and rt.controllers.mode == "idle"
    res = analyse(d.u_nm, d.y_rad, s)
    p = res["params"]
    assert fit_problems(p) == []
    assert_recovers(p, chain_oracle(cfg, np.array(res["frf"]["freq_hz"])))
    assert len(res["frf"]["freq_hz"]) == 25 and len(res["frf"]["sigma_nl"]) == 25


def test_analyse_refuses_incomplete_runs() -> None:
    s = _sysid()
    with pytest.raises(ValueError, match="expected 900 samples"):
        analyse(np.zeros(10), np.zeros(10), s)
    y = np.zeros(900)
    y[5:60] = np.nan
    with pytest.raises(ValueError, match="55 of 900 periods have no sample"):
        analyse(np.ones(900), y, s)


def test_skipped_periods_are_held_and_interpolated() -> None:
    """A gap is filled as the loop lived it (torque held, angle in between) and counted: on a plant
    that saw the held torque (first order, 4e4 rad/(N m), 20 ms) the BLA moves by a few per cent:
    one interpolated angle in a period of N = 100 samples shifts each line's DFT by ~2/N of its error,
    against a line amplitude of √(2/25) of the RMS (2 kept periods averaged)."""
    from scipy.signal import lfilter

    s = _sysid()
    gaps = [400, 401, 700]
    u = excitation(s).reshape(-1)
    u[gaps] = u[[399, 399, 699]]                      # what the coils held through the skipped periods
    a = math.exp(-s.dt_s / 0.02)
    y = lfilter([4e4 * (1 - a)], [1.0, -a], u)
    uu, yy = u.copy(), y.copy()
    uu[gaps] = np.nan
    yy[gaps] = np.nan
    full, filled = analyse(u, y, s), analyse(uu, yy, s)
    assert filled["params"]["n_filled"] == 3 and full["params"]["n_filled"] == 0
    g_full = np.array(full["frf"]["g_re"]) + 1j * np.array(full["frf"]["g_im"])
    g_fill = np.array(filled["frf"]["g_re"]) + 1j * np.array(filled["frf"]["g_im"])
    assert np.median(np.abs(g_fill - g_full) / np.abs(g_full)) < 0.05


def test_identification_needs_a_pose_and_no_running_trial() -> None:
    cfg = config_from_dict(deep_merge(load_config_dict(), {"loop": {"pose_source": "twin_pose"}}))
    rt = build_runtime(cfg, seed=0, realtime=False, preset="vessel")
    with pytest.raises(ValueError, match="no valid pose"):
        start_identification(rt, _sysid())
    _steps(rt, 5)
    start_identification(rt, _sysid())
    with pytest.raises(ValueError, match="a trial is running"):
        start_identification(rt, _sysid())
