"""Multisine identification as a realtime trial at the present pose (docs/architecture.md §7.3).

The loop keeps holding the pose it is at: the attitude controller in effect holds the present
estimated angles with the torque that holds them now as a constant bias (so the feedback answers
only deviations from the pose, and a P-only loop does not sag towards its steady-state error),
repetitive learning and integral action are off (they would learn, resp. integrate, the slow lines
of the excitation away; the bias already holds the pose), and the multisine of
``SysidConfig`` (every realisation for ``periods`` periods, ``control.sysid.experiment.excitation``)
is added to the feedback torque about the identified axis (α ← τ_By, β ← τ_Bx).

Recorded per period: ``u`` the commanded body torque about the axis (feedback + excitation, N m)
and ``y`` the newest *measured* angle (rad; not the Kalman estimate, so the identified delay
includes the measurement chain, as the design rule's T_d does).  Samples are placed by time,
``k = round((t − t0) / T_s)``: a period the real-time runner skipped after an overrun leaves a gap
that ``analyse`` fills (the torque held, as the coils held it; the angle interpolated) and counts;
more than ``MAX_FILLED`` of the samples missing is refused.  A period that starts late applies
its torque late: on a loaded machine that lateness (``timing.period_error_ms``, summarised in
``snapshot``) is part of the delay the run measures, as it is part of the loop the gains run on.
So is the age of the newest pose at the tick (``pose_age_ms``: a camera not synchronised with the
loop adds up to a period), which is the pose latency the delay-aware filter predicts across.  The estimate
``Ĝ = Y^[m,p] / mean_p U^[m]`` (``control.sysid.estimate``) is the plant's FRF in closed loop
too: the excitation is the only input periodic with the multisine, so averaging over periods
removes the fed-back noise from U before the division (Pintelon & Schoukens 2012, Sec. 2.6).

``analyse`` turns the samples into the BLA, σ_n, σ_nl and the fit of K, f0, D, T_d; it is
heavy (a nonlinear least-squares fit) and never runs in the loop thread.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from control.sysid.experiment import drop_transients, excitation, identify
from control.sysid.multisine import SysidConfig
from control.sysid.results import params_dict
from control.telemetry import TrialStatus
from control.trial_hooks import HookDefaults, TrialOverrides

if TYPE_CHECKING:
    from control.config import Config
    from control.runtime import Runtime
    from control.telemetry import TelemetryFrame

NAME = "identify"
MAX_FILLED = 0.05


class LiveIdentification(HookDefaults):
    """The trial hooks of one identification run (state: queued → running → done | cancelled | failed)."""

    def __init__(self, cfg: SysidConfig, hold_rad: tuple[float, float], bias_body_nm: tuple[float, float] = (0.0, 0.0)
                 ) -> None:
        self.cfg = cfg
        self.hold_rad = (float(hold_rad[0]), float(hold_rad[1]))
        self.bias_body_nm = np.array(bias_body_nm, dtype=float)
        self.k_axis = 1 if cfg.axis == "alpha" else 0          # (τx, τy): α ← τ_y, β ← τ_x
        self.excitation_nm = excitation(cfg).reshape(-1)         # realisations × periods × N, in order
        n = self.excitation_nm.size
        self.u_nm = np.full(n, np.nan)
        self.y_rad = np.full(n, np.nan)
        self.late_ms = np.full(n, np.nan)
        self.pose_age_ms = np.full(n, np.nan)
        self.k = 0                                               # sample index of the present period
        self.n_recorded = 0
        self.state = "queued"
        self.progress = 0.0
        self.error: str | None = None

    @property
    def n_samples(self) -> int:
        return int(self.excitation_nm.size)

    @property
    def duration_s(self) -> float:
        return self.n_samples * self.cfg.dt_s

    # --- TrialHooks ---------------------------------------------------------------------------
    def overrides(self, cfg: Config) -> TrialOverrides:
        if abs(1.0 / cfg.loop.rate_hz - self.cfg.dt_s) > 1e-9:
            raise ValueError(f"sysid dt_s {self.cfg.dt_s} s is not the loop period {1.0 / cfg.loop.rate_hz} s")
        self.state = "running"
        return TrialOverrides(mode="attitude", repetitive_enabled=False, integral_enabled=False)

    def reference_rad(self, elapsed_s: float) -> tuple[float, float]:
        return self.hold_rad

    def _index(self, elapsed_s: float) -> int:
        return round(elapsed_s / self.cfg.dt_s)

    def torque_body_nm(self, elapsed_s: float) -> np.ndarray:
        self.k = self._index(elapsed_s)
        out = self.bias_body_nm.copy()
        if self.k < self.n_samples:
            out[self.k_axis] += self.excitation_nm[self.k]
        return out

    def finished(self, elapsed_s: float) -> bool:
        return self.state == "running" and self._index(elapsed_s) >= self.n_samples

    def record(self, frame: TelemetryFrame) -> None:
        if self.state != "running" or self.k >= self.n_samples:
            return
        tip = frame.tip
        self.u_nm[self.k] = frame.torque.cmd_body_nm[self.k_axis]
        self.y_rad[self.k] = math.radians(tip.meas_alpha_deg if self.cfg.axis == "alpha" else tip.meas_beta_deg)
        late = frame.timing.period_error_ms
        self.late_ms[self.k] = np.nan if late is None else late
        self.pose_age_ms[self.k] = np.nan if tip.meas_t_s is None else 1e3 * (frame.t_s - tip.meas_t_s)
        self.n_recorded += 1
        self.progress = (self.k + 1) / self.n_samples

    def finish(self, overruns: int) -> None:
        self.state = "done"
        self.progress = 1.0

    def cancel(self) -> None:
        self.state = "cancelled"

    def fail(self, error: str) -> None:
        self.error = error
        self.state = "failed"

    def status(self) -> TrialStatus:
        return TrialStatus(NAME, round(self.progress, 4), self.state)

    def snapshot(self) -> dict[str, Any]:
        """State, progress and (when done) the samples, JSON-able."""
        out: dict[str, Any] = {"state": self.state, "progress": self.progress, "error": self.error,
                               "hold_deg": [math.degrees(a) for a in self.hold_rad],
                               "bias_body_nm": self.bias_body_nm.tolist(), "config": self.cfg.model_dump()}
        out["period_error_ms"] = _summary(self.late_ms)
        out["pose_age_ms"] = _summary(self.pose_age_ms)
        if self.state == "done":
            out["u_nm"] = self.u_nm.tolist()
            out["y_rad"] = self.y_rad.tolist()
        return out


def _summary(x: np.ndarray) -> dict[str, float] | None:
    v = x[np.isfinite(x)]
    return {"mean": float(v.mean()), "p95": float(np.percentile(v, 95)), "max": float(v.max())} if v.size else None


def present_pose(rt: Runtime) -> tuple[tuple[float, float], tuple[float, float]]:
    """The pose to identify at: the present estimated angles (rad) and the body torque (N m) that
    holds them (the last period's command while driven, else none).  ValueError without a pose."""
    f = rt.last_frame
    if f is None or f.tip.alpha_deg is None or f.tip.beta_deg is None or not f.tip.valid:
        raise ValueError("no valid pose to identify at (the tip is not tracked)")
    bias = tuple(float(v) for v in rt.loop.tau_body_prev_nm) if f.state == "running" else (0.0, 0.0)
    return (math.radians(f.tip.alpha_deg), math.radians(f.tip.beta_deg)), (bias[0], bias[1])


def start_identification(rt: Runtime, cfg: SysidConfig) -> LiveIdentification:
    """Start a run on ``rt`` at its present pose (between two periods: the loop thread).  An
    operator's ownership passes to the run (the server checked the operator's seat token); when
    it ends the loop is idle and owned by nobody, like after any trial."""
    if rt.trial is not None:
        raise ValueError("a trial is running: wait for it to end")
    driver = LiveIdentification(cfg, *present_pose(rt))
    if rt.owner == "operator":
        rt.claim(None)
    rt.start_trial(driver)
    return driver


def analyse(u_nm: np.ndarray, y_rad: np.ndarray, cfg: SysidConfig) -> dict[str, Any]:
    """BLA, σ_n, σ_nl and the model fit of a run's samples (in the order recorded), JSON-able:
    ``params`` (``control.sysid.results.params_dict``) and ``frf`` (freq_hz, BLA re/im, σ_n, σ_nl,
    fitted model re/im at the same lines)."""
    u = np.array(u_nm, dtype=float)
    y = np.array(y_rad, dtype=float)
    shape = (cfg.realisations, cfg.periods, cfg.samples_per_period)
    if u.size != math.prod(shape) or y.size != u.size:
        raise ValueError(f"expected {math.prod(shape)} samples, got {u.size} and {y.size}")
    gap = ~(np.isfinite(u) & np.isfinite(y))
    n_filled = int(gap.sum())
    if n_filled > MAX_FILLED * u.size or gap[0]:
        raise ValueError(f"{n_filled} of {u.size} periods have no sample (more than {100 * MAX_FILLED:g} % or "
                         "the first): the loop skipped too many periods; try again on a less loaded machine")
    if n_filled:
        idx = np.arange(u.size)
        held = np.maximum.accumulate(np.where(gap, 0, idx))           # last recorded index
        u = u[held]
        y = np.interp(idx, idx[~gap], y[~gap])
    u_all, y_all = u.reshape(shape), y.reshape(shape)
    est, fit = identify(drop_transients(u_all, cfg), drop_transients(y_all, cfg), cfg)
    params = params_dict(est, fit, cfg, u_all[:, -1, :], {"source": "live loop", "axis": cfg.axis,
                                                            "n_filled": n_filled})
    g_fit = fit.frf(est.freq_hz)
    frf = {"freq_hz": est.freq_hz.tolist(), "g_re": est.g_bla.real.tolist(), "g_im": est.g_bla.imag.tolist(),
           "sigma_n": est.sigma_n.tolist(), "sigma_nl": est.sigma_nl.tolist(),
           "fit_re": g_fit.real.tolist(), "fit_im": g_fit.imag.tolist()}
    return {"params": params, "frf": frf}


__all__ = ["NAME", "LiveIdentification", "analyse", "present_pose", "start_identification"]
