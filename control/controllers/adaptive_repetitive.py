"""Repetitive control on an estimated disturbance period (docs/architecture.md §2,
"Physiological disturbance rejection"; the paper's outlook: repetitive control as a basis for
the automatic rejection of physiological disturbances).

The paper's law (``control.controllers.repetitive``) learns over the period of a reference it
was given.  A heartbeat's period is not given and not constant, so here:

- the period T̂ comes from ``PeriodEstimator`` fed with the measured motion of the vessel: the
  centre of rotation ``C = p − ℓ n`` (m, W; ``estimate.signal: pivot``, the default) from the
  tip pose, which the controller does not move (it turns the tip about C), so the estimate
  neither fades as the correction takes over nor follows the correction's own period.  Or
  (``estimate.signal: disturbance``, for a disturbance that turns the tip without moving the
  vessel) with the equivalent input disturbance
  ``d̂ = G⁻¹ y − u`` (N m, per channel; α with τ_By, β with τ_Bx): the identified plant
  ``G = K ω0² / (s² + 2Dω0 s + ω0²) e^{−sT_d}`` (paper Eq. guidewire_identified_model) inverted
  on the estimated angle, ``G⁻¹ y = (y + 2D ẏ/ω0 + ÿ/ω0²) / K``, minus the command ``T_d``
  earlier: the disturbance torque whichever law cancels it, but a plant-gain error leaks part of
  the correction into it (on the twin, whose true field and lever differ from the controller's,
  the estimate then settles ≈ 3 % short of the heart period; the commanded torque alone, worse,
  would let a wrong T̂ confirm itself);
- the memory is indexed by a phase φ ∈ [0, 1) that advances by ``dt / T̂`` each period
  (``PhaseLearner``), so a drifting T̂ stretches the learned waveform instead of shifting it;
  ``M = round(T̂ / dt)`` bins at lock, resampled when T̂ moves more than 10 % from M dt;
- T̂ is the mean period over the estimator's window, so it lags a drifting heart rate by half
  the window (3 s).  A phase-locked loop keeps φ on the measured rhythm between estimates: the
  high-passed signal demodulated at φ, low-passed over a period, is compared with its value two
  periods after the learner was made, and φ advances at ``(1 + κ Δ / 2π) / T̂``, Δ the angle
  between them (rad), κ = ``PLL_GAIN`` (damping 0.5 with the detector's low-pass);
- the learning update is the paper's: ``u[(i − d) mod M] += k_rc k_p e[i]``, d the phase lead
  in bins (``lead / T̂ · M``), the zero-phase Q-filter once per cycle, on the error less its
  running mean over about a period; the memory is kept zero-mean (it rejects the periodic part,
  the static error is the feedback's: a static error learned through bins that a drifting T̂
  visits unevenly would come back as a comb of spikes);
- compensation is engaged only while the estimator is locked; losing lock stops applying and
  learning, and the memory is kept for a re-lock within 10 % of its period (else forgotten);
- a second rhythm, respiration (``respiratory``: 2.5–7.5 s, a 20 s window), has its own
  estimator on the same signal and its own learner (``RhythmChannel``), its Q-filter applied
  twice; both learn from the same error and their corrections add.  Its gain and window are
  designed on the loop the cardiac learner closes, which keeps the combined loop stable
  (``control.controllers.learning_loop``);
- a breathing rate drifts by up to ≈ 10 % a breath, faster than the 20 s window and the
  phase-locked loop (bandwidth about a breath) follow.  With ``phase: tracked`` (the
  respiratory default) the learner's phase follows instead the rhythm's phase tracked sample
  by sample from the same measured motion (``control.controllers.phase_tracker``; the window
  estimator still decides lock), and the period shown is the last cycle's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.controllers.attitude import ReducedAttitudeController
from control.controllers.base import Controller, ControlOutput, ControlState
from control.controllers.period_estimator import PeriodEstimateConfig, PeriodEstimator
from control.controllers.phase_tracker import PhaseTracker
from control.controllers.repetitive import lead_seconds, learning_gain, q_filter

RESAMPLE_REL = 0.10
# phase-locked loop: rate correction per rad of phase error (per period); with the detector's
# low-pass over a period the phase error obeys T² s² + T s + PLL_GAIN = 0: damping 1/(2√PLL_GAIN) = 0.5
PLL_GAIN = 1.0
# the learner's phase follows a tracked phase (``phase: tracked``) through a second-order loop:
# natural frequency TRACK_BW_REL / period_max (half the slowest rate it may lock to, so the
# tracked phase's once-a-cycle ripple is attenuated, slower drift followed), damping TRACK_DAMPING;
# its advance a sample within [1 − TRACK_LIMIT, 1 + TRACK_LIMIT] × dt f̂
TRACK_BW_REL = 0.5
TRACK_DAMPING = 0.7
TRACK_LIMIT = 0.5


class PhaseLearner:
    """A periodic correction store indexed by phase (no units of its own; ``gain`` sets them)."""

    def __init__(self, n_channels: int, m_bins: int, window: int, passes: int = 1) -> None:
        if m_bins < 2:
            raise ValueError(f"a phase learner needs at least 2 bins, got {m_bins}")
        if window < 1 or window % 2 == 0:
            raise ValueError(f"Q-filter window must be an odd integer >= 1, got {window}")
        if passes < 1:
            raise ValueError(f"the Q-filter is applied at least once, got passes = {passes}")
        self.m = int(m_bins)
        self.window = int(window)
        self.passes = int(passes)
        self.u = np.zeros((int(n_channels), self.m))
        self.phase = 0.0
        self.cycle_index = 0
        self.sample_index = 0

    def resample(self, m_bins: int) -> None:
        """Keep the learned waveform over a new number of bins (linear, periodic)."""
        if m_bins == self.m:
            return
        old = np.arange(self.m + 1) / self.m
        new = np.arange(m_bins) / m_bins
        self.u = np.stack([np.interp(new, old, np.append(row, row[0])) for row in self.u])
        self.m = int(m_bins)

    def step(self, dt_s: float, period_s: float, error: np.ndarray, gain: float, lead_s: float,
             learn: bool = True) -> np.ndarray:
        """The correction to apply now (the bin at the phase); then learn ``gain · error`` over
        the bins this period's phase interval [φ, φ + dt/T) covers, each weighted by the part of
        it covered (so every bin learns once per cycle whatever T̂ is), ``lead_s`` earlier, and
        advance the phase (on every wrap: the Q-filter, and the memory's mean removed)."""
        b0 = self.phase * self.m
        i = min(int(b0), self.m - 1)
        self.sample_index = i
        out = self.u[:, i].copy()
        b1 = b0 + dt_s / period_s * self.m
        if learn:
            d = round(lead_s / period_s * self.m)
            e = gain * np.asarray(error, dtype=float)
            j = int(b0)
            while j < b1:
                w = min(b1, j + 1.0) - max(b0, float(j))
                if w > 0.0:
                    self.u[:, (j - d) % self.m] += w * e
                j += 1
        self.phase = b1 / self.m
        if self.phase >= 1.0:
            self.phase -= np.floor(self.phase)
            for _ in range(self.passes):
                self.u = q_filter(self.u, self.window)
            self.u -= self.u.mean(axis=1, keepdims=True)
            self.cycle_index += 1
        return out


@dataclass(frozen=True)
class RhythmLearning:
    """The second (respiratory) rhythm's learner: gain (× k_p), lead (s), Q window and passes
    (``control.controllers.learning_loop``), and its period estimator's settings."""

    gain: float
    lead_s: float
    window: int
    estimate: PeriodEstimateConfig
    passes: int = 2
    tracked: bool = True      # the learner's phase from ``PhaseTracker`` (else the window estimate + PLL)


class RhythmChannel:
    """One rhythm: its period estimator, its phase learner (made at lock) and the running mean
    of the error over about its period (module docstring)."""

    def __init__(self, estimate: PeriodEstimateConfig, dt_s: float, n_signal: int, lead_s: float, window: int,
                 passes: int = 1, tracked: bool = False) -> None:
        self.dt_s = float(dt_s)
        self.lead_s = lead_seconds(lead_s)
        self.window = int(window)
        self.passes = int(passes)
        self.estimator = PeriodEstimator(estimate, dt_s, n_signal)
        self.tracker = (PhaseTracker(dt_s, estimate.period_min_s, estimate.period_max_s, n_signal) if tracked
                        else None)
        self._phase_offset = 0.0
        self._nu = 0.0
        self.learner: PhaseLearner | None = None
        self._learner_period_s: float | None = None
        self._was_locked = False
        self._e_mean: np.ndarray | None = None
        self._demod: np.ndarray | None = None     # the signal's fundamental against the learner's phase
        self._demod_ref: np.ndarray | None = None
        self._demod_s = 0.0

    @property
    def period_s(self) -> float | None:
        """The estimated period (s) while locked, else None: the window estimate, or with a phase
        tracker the last cycle's period once it has tracked one."""
        if not self.estimator.locked:
            return None
        if self.tracker is not None and self.tracker.period_s is not None:
            return self.tracker.period_s
        return self.estimator.period_s

    def push(self, x: np.ndarray) -> None:
        """One sample of the measured signal (C,): to the estimator and to the tracker."""
        self.estimator.push(x)
        if self.tracker is not None:
            self.tracker.push(x)

    @property
    def engaged(self) -> bool:
        return self.estimator.locked and self.learner is not None

    @property
    def cycle_index(self) -> int:
        return 0 if self.learner is None else self.learner.cycle_index

    def forget(self) -> None:
        """Forget the learned correction (the period estimate stays)."""
        self.learner, self._learner_period_s = None, None
        self._demod = self._demod_ref = None

    def reset(self) -> None:
        self.forget()
        self.estimator.reset()
        if self.tracker is not None:
            self.tracker.reset()
        self._e_mean = None

    def _learner_for(self, period_s: float) -> PhaseLearner:
        """The learner for the locked period: made at lock (or at a re-lock more than 10 % from
        the kept memory's period), resampled as the period drifts more than 10 % while locked."""
        m = max(2, round(period_s / self.dt_s))
        rel = None if self._learner_period_s is None else abs(period_s / self._learner_period_s - 1.0)
        if self.learner is None or rel is None or (rel > RESAMPLE_REL and not self._was_locked):
            self.learner = PhaseLearner(2, m, self.window, self.passes)
            self._learner_period_s = period_s
            self._demod = self._demod_ref = None
            if self.tracker is not None:
                self._phase_offset = self.tracker.phase
                self._nu = 0.0
        elif rel > RESAMPLE_REL:
            self.learner.resample(m)
            self._learner_period_s = period_s
        return self.learner

    def correction(self, e: np.ndarray, gain_nm_per_rad: float, learn: bool) -> np.ndarray:
        """The (α, β) correction (N m) to apply now; learn from the error ``e`` (rad) less its
        running mean when ``learn`` (and locked: unlocked neither applies nor learns, the memory
        is kept)."""
        period = self.period_s
        tau_m = period if period is not None else self.estimator.cfg.period_max_s
        a = min(1.0, self.dt_s / tau_m)
        self._e_mean = e.copy() if self._e_mean is None else self._e_mean + a * (e - self._e_mean)
        u = np.zeros(2)
        if period is not None:
            ln = self._learner_for(period)
            u = ln.step(self.dt_s, self._phase_period(ln, period), e - self._e_mean, gain_nm_per_rad, self.lead_s,
                        learn=learn)
        self._was_locked = period is not None
        return u

    def _phase_period(self, ln: PhaseLearner, period_s: float) -> float:
        """The period the learner's phase advances by this sample (``dt`` over its advance)."""
        tr = self.tracker
        if tr is None:
            return self._pll_period(ln, period_s)
        # follow the tracked phase (less its value when the learner was made): a type-2 loop on
        # the phase error δ (cycles) with the tracked frequency as feedforward,
        # ψ̇ = f̂ + ν + 2ζω_n δ, ν̇ = ω_n² δ (zero lag for a constant rate error)
        f = 1.0 / tr.period_s if tr.period_s else tr.frequency_hz
        delta = (tr.phase - self._phase_offset - ln.phase + 0.5) % 1.0 - 0.5
        wn = 2.0 * np.pi * TRACK_BW_REL / tr.period_max_s
        self._nu = min(max(self._nu + wn * wn * delta * self.dt_s, -TRACK_LIMIT * f), TRACK_LIMIT * f)
        step = (f + self._nu + 2.0 * TRACK_DAMPING * wn * delta) * self.dt_s
        step = min(max(step, (1.0 - TRACK_LIMIT) * f * self.dt_s), (1.0 + TRACK_LIMIT) * f * self.dt_s)
        return self.dt_s / step

    def _pll_period(self, ln: PhaseLearner, period_s: float) -> float:
        """The period the learner's phase advances by this sample: the estimate, corrected by a
        phase-locked loop on the measured signal (module docstring).  The signal's high-passed
        sample demodulated at the learner's phase, low-passed over a period, is compared with
        its value two periods after the learner was made; the phase rate follows the angle
        between them, ``1/T̂ + PLL_GAIN Δ / (2π T̂)`` (limited to ±20 % of 1/T̂)."""
        x = self.estimator.last_filtered
        if x is None:
            return period_s
        z = x * np.exp(-2j * np.pi * ln.phase)
        a = min(1.0, self.dt_s / period_s)
        self._demod = z if self._demod is None else self._demod + a * (z - self._demod)
        if self._demod_ref is None:
            self._demod_s += self.dt_s
            if self._demod_s >= 2.0 * period_s:
                self._demod_ref, self._demod_s = self._demod.copy(), 0.0
            return period_s
        delta = float(np.angle(np.sum(self._demod * np.conj(self._demod_ref))))
        return period_s / (1.0 + max(-0.2, min(0.2, PLL_GAIN * delta / (2.0 * np.pi))))


class AdaptiveRepetitiveController(Controller):
    """Reduced-attitude PD plus corrections learned over the ESTIMATED disturbance periods
    (module docstring): the cardiac rhythm's and, with ``respiratory``, the respiratory one's,
    summed.  Channels and units as ``RepetitiveController``: α → τ_By, β → τ_Bx, gains relative
    to k_p."""

    name = "repetitive"

    def __init__(self, inner: ReducedAttitudeController, dt_s: float, gain: float, lead_s: float, window: int,
                 plant: tuple[float, float, float, float], estimate: PeriodEstimateConfig | None = None,
                 lever_m: float = 0.01, respiratory: RhythmLearning | None = None) -> None:
        """``plant`` = (K rad/(N m), f0 Hz, D, T_d s): the identified plant of the run, T_d from
        the command to the (latency-compensated) estimated angle."""
        self.inner = inner
        self.gain = learning_gain(gain)
        self.dt_s = float(dt_s)
        est = estimate or PeriodEstimateConfig()
        self.signal = est.signal
        self.lever_m = float(lever_m)
        n_sig = 3 if est.signal == "pivot" else 2
        self.cardiac = RhythmChannel(est, dt_s, n_sig, lead_s, window)
        self.respiratory: RhythmChannel | None = None
        self.respiratory_gain = 0.0
        if respiratory is not None:
            self.respiratory_gain = learning_gain(respiratory.gain)
            self.respiratory = RhythmChannel(respiratory.estimate.model_copy(update={"signal": est.signal}), dt_s,
                                             n_sig, respiratory.lead_s, respiratory.window, respiratory.passes,
                                             respiratory.tracked)
        k, f0, damping, delay = (float(x) for x in plant)
        if not (k > 0.0 and f0 > 0.0 and damping > 0.0 and delay >= 0.0):
            raise ValueError(f"plant (K, f0, D, T_d) must be positive, got {plant}")
        w0 = 2.0 * np.pi * f0
        self._inv = (1.0 / k, 2.0 * damping / (w0 * k), 1.0 / (w0 * w0 * k))
        self._u_hist = np.zeros((max(1, round(delay / self.dt_s)) + 1, 2))   # (τx, τy) ring
        self._rate_last: np.ndarray | None = None

    # --- what the telemetry shows -----------------------------------------------------------------
    @property
    def estimator(self) -> PeriodEstimator:
        """The cardiac period estimator."""
        return self.cardiac.estimator

    @property
    def learner(self) -> PhaseLearner | None:
        """The cardiac learner (None until locked)."""
        return self.cardiac.learner

    @property
    def period_s(self) -> float | None:
        """The estimated cardiac period (s) while locked, else None."""
        return self.cardiac.period_s

    @property
    def engaged(self) -> bool:
        """Cardiac compensation is applied (its estimator is locked and the learner runs)."""
        return self.cardiac.engaged

    @property
    def respiratory_period_s(self) -> float | None:
        """The estimated respiratory period (s) while locked, else None (also without that learner)."""
        return None if self.respiratory is None else self.respiratory.period_s

    @property
    def respiratory_engaged(self) -> bool:
        return self.respiratory is not None and self.respiratory.engaged

    @property
    def cycle_index(self) -> int:
        return self.cardiac.cycle_index

    def _channels(self) -> list[RhythmChannel]:
        return [self.cardiac] + ([self.respiratory] if self.respiratory is not None else [])

    def set_reference(self, period_s: float | None = None, t0_s: float | None = None) -> None:
        """A new setpoint: forget the learned corrections (the period estimates are the
        disturbance's, they stay); ``period_s`` is not used (the periods are estimated)."""
        for ch in self._channels():
            ch.forget()
        self.inner.reset()

    def reset(self) -> None:
        for ch in self._channels():
            ch.reset()
        self._u_hist[:] = 0.0
        self._rate_last = None
        self.inner.reset()

    def disturbance_nm(self, state: ControlState, tau_nm: np.ndarray) -> np.ndarray:
        """The equivalent input disturbance (τx, τy) N m of this period (module docstring);
        ``tau_nm`` is this period's command, which acts T_d later."""
        y = np.array([state.beta_rad, state.alpha_rad])
        rate = np.array([state.beta_rate_rad_s, state.alpha_rate_rad_s])
        acc = np.zeros(2) if self._rate_last is None else (rate - self._rate_last) / self.dt_s
        self._rate_last = rate
        a0, a1, a2 = self._inv
        u_then = self._u_hist[0].copy()
        self._u_hist = np.roll(self._u_hist, -1, axis=0)
        self._u_hist[-1] = tau_nm
        return a0 * y + a1 * rate + a2 * acc - u_then

    def step(self, state: ControlState, dt_s: float) -> ControlOutput:
        tau_fb = self.inner.torque(state)
        e = np.array([state.alpha_ref_rad - state.alpha_rad, state.beta_ref_rad - state.beta_rad])
        kp = self.inner.kp_nm_per_rad
        u = self.cardiac.correction(e, self.gain * kp, state.pose_valid)
        u_resp = np.zeros(2)
        if self.respiratory is not None:
            u_resp = self.respiratory.correction(e, self.respiratory_gain * kp, state.pose_valid)
        u = u + u_resp
        tau_rc = np.array([u[1], u[0]])  # (τx, τy) = (β correction, α correction)
        tau = tau_fb + tau_rc
        d = self.disturbance_nm(state, tau)
        x = state.p_w_m - self.lever_m * state.n_w if self.signal == "pivot" else d
        for ch in self._channels():
            ch.push(x)
        est = self.cardiac.estimator
        info = {"tau_fb_nm": tau_fb, "tau_rc_nm": tau_rc, "rc_cycle": self.cycle_index,
                "rc_period_est_s": est.last_estimate_s, "rc_period_score": est.score}
        if self.respiratory is not None:
            info |= {"tau_rc_resp_nm": np.array([u_resp[1], u_resp[0]]),
                     "rc_resp_period_est_s": self.respiratory.estimator.last_estimate_s,
                     "rc_resp_period_score": self.respiratory.estimator.score}
        return ControlOutput(tau_body_nm=tau, b_sp_w_t=None, info=info)


__all__ = ["AdaptiveRepetitiveController", "PhaseLearner", "RhythmChannel", "RhythmLearning"]
