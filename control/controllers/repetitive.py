"""Repetitive control with phase lead and a zero-phase Q-filter (paper Sec. Repetitive Control).

Per angle φ ∈ {α, β} a vector ``u_rc,φ ∈ R^M`` stores a periodic correction over one reference
period T = M T_s.  At sample i of cycle j the applied correction is ``u_rc,φ[i]`` and, with the
tracking error ``e_φ[i] = φ_SP[i] − φ[i]``, the learning update is

    u_rc,φ[(i − d) mod M] ← u_rc,φ[(i − d) mod M] + k_rc e_φ[i],      d = round(lead / T_s),

i.e. the correction is stored at a phase that *precedes* the observed error by d T_s ≈ 65 ms
(phase lead; at 100 Hz ``round(0.065 / 0.01)`` = 6 samples, 60 ms).  After each full cycle u is
smoothed by a centred moving average of odd length N_q
with wraparound (zero phase).

Sample index: i is the phase bin of ``t − t0`` (t0 = first step after a reset), bin width
``T / M`` with ``M = round(T / T_s)``.  When T is not an integer multiple of T_s (0.75 Hz at
100 Hz: T/T_s = 133.3) the bins are slightly wider than T_s, so the learned correction stays
locked to the reference phase over many cycles; a bin may then be visited twice in a cycle.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from control.controllers.attitude import ReducedAttitudeController
from control.controllers.base import Controller, ControlOutput, ControlState


def learning_gain(gain: float) -> float:
    """The repetitive learning gain (dimensionless, × k_p) checked: finite and >= 0 (ValueError)."""
    if not (np.isfinite(gain) and gain >= 0.0):
        raise ValueError(f"repetitive gain must be finite and >= 0, got {gain}")
    return float(gain)


def lead_seconds(lead_s: float) -> float:
    """The phase lead (s) checked: finite and >= 0 (ValueError)."""
    if not (np.isfinite(lead_s) and lead_s >= 0.0):
        raise ValueError(f"lead_s must be finite and >= 0, got {lead_s}")
    return float(lead_s)


def q_filter(u: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of odd length ``window`` along the last axis, with wraparound."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"Q-filter window must be an odd integer >= 1, got {window}")
    u = np.asarray(u, dtype=float)
    h = window // 2
    acc = np.zeros_like(u)
    for k in range(-h, h + 1):
        acc += np.roll(u, k, axis=-1)
    return acc / window


class PeriodicLearner:
    """The per-channel periodic correction store of the repetitive law (no units of its own).

    ``step(t_s, error, gain, learn)`` returns the correction u[:, i] to apply at this sample
    and then adds ``gain · error`` at index (i − d) mod M; the caller chooses units via ``gain``.
    """

    def __init__(self, n_channels: int, period_s: float, dt_s: float, lead_s: float = 0.065,
                 window: int = 17) -> None:
        if not (np.isfinite(period_s) and np.isfinite(dt_s) and dt_s > 0.0 and period_s > 0.0):
            raise ValueError(f"period_s and dt_s must be finite and > 0, got {period_s}, {dt_s}")
        m = round(period_s / dt_s)
        if m < 2:
            raise ValueError(f"reference period {period_s} s holds fewer than 2 samples of {dt_s} s")
        lead_s = lead_seconds(lead_s)
        if window < 1 or window % 2 == 0:
            raise ValueError(f"Q-filter window must be an odd integer >= 1, got {window}")
        self.n_channels = int(n_channels)
        self.period_s = float(period_s)
        self.dt_s = float(dt_s)
        self.m = int(m)
        self.bin_s = self.period_s / self.m
        self.lead_samples = round(lead_s / self.dt_s)
        self.window = int(window)
        self.u = np.zeros((self.n_channels, self.m))
        self.cycle_index = 0
        self.sample_index = 0
        self.t0_s: float | None = None

    def reset(self, t0_s: float | None = None) -> None:
        """Forget the correction; the phase origin becomes ``t0_s`` (or the next step's time)."""
        self.u[:] = 0.0
        self.cycle_index = 0
        self.sample_index = 0
        self.t0_s = t0_s

    def step(self, t_s: float, error: np.ndarray, gain: float, learn: bool = True) -> np.ndarray:
        """Correction (n_channels,) to apply at ``t_s``; then learn from ``error`` (n_channels,)."""
        if self.t0_s is None:
            self.t0_s = float(t_s)
        tau = float(t_s) - self.t0_s
        if tau < -1e-9:
            raise ValueError(f"repetitive control: t_s = {t_s} precedes the phase origin {self.t0_s}")
        k = int(np.floor(max(tau, 0.0) / self.bin_s + 1e-6))
        cycle, i = divmod(k, self.m)
        if cycle > self.cycle_index:
            self.u = q_filter(self.u, self.window)
            self.cycle_index = cycle
        self.sample_index = i
        out = self.u[:, i].copy()
        if learn:
            e = np.asarray(error, dtype=float)
            if e.shape != (self.n_channels,) or not np.all(np.isfinite(e)):
                raise ValueError(f"repetitive control: error must be finite with shape ({self.n_channels},)")
            self.u[:, (i - self.lead_samples) % self.m] += gain * e
        return out


class RepetitiveController(Controller):
    """Reduced-attitude PD plus a learned periodic torque correction (paper Sec. Repetitive Control).

    Channels (α, β); the α correction is applied as τ_By and the β correction as τ_Bx (a positive
    τ_By increases α, a positive τ_Bx increases β).  Units: ``gain`` is dimensionless relative to
    the inner k_p, i.e. ``u_rc[(i−d) mod M] += gain · k_p · e[i]`` with e in rad and u in N m.
    Learning pauses while ``pose_valid`` is false (the stored correction is still applied).

    ``lag_s`` > 0: the error is learned at ``t − lag`` from the filter's smoothed estimate there
    (``ControlState.lagged_rad``) against the reference then, and stored ``lead + lag`` before
    that tick's bin: for a periodic reference the error one lag ago is the error one period
    minus the lag ahead, so the lead keeps its meaning (counted from the error's time).
    """

    name = "repetitive"

    def __init__(self, inner: ReducedAttitudeController, period_s: float, dt_s: float, gain: float,
                 lead_s: float = 0.065, window: int = 17, lag_s: float = 0.0) -> None:
        self.inner = inner
        self.gain = learning_gain(gain)
        self._dt_s = float(dt_s)
        self.lag_samples = round(lead_seconds(lag_s) / self._dt_s)
        self._lead_s = float(lead_s) + self.lag_samples * self._dt_s
        self._window = int(window)
        self._refs: deque[tuple[float, float]] = deque(maxlen=self.lag_samples + 1)
        self.learner = PeriodicLearner(2, period_s, dt_s, self._lead_s, window)

    @property
    def lag_s(self) -> float:
        """The error's lag behind the tick (s): 0 the prediction to the tick."""
        return self.lag_samples * self._dt_s

    @property
    def cycle_index(self) -> int:
        return self.learner.cycle_index

    @property
    def period_s(self) -> float:
        return self.learner.period_s

    @property
    def u_rc_nm(self) -> np.ndarray:
        """The learned corrections (2, M) in N m, rows (α → τ_By, β → τ_Bx)."""
        return self.learner.u.copy()

    def set_reference(self, period_s: float | None = None, t0_s: float | None = None) -> None:
        """A new periodic reference: forget the correction (optionally a new period / phase origin)."""
        if period_s is not None and period_s != self.learner.period_s:
            self.learner = PeriodicLearner(2, period_s, self._dt_s, self._lead_s, self._window)
        self.learner.reset(t0_s)
        self._refs.clear()
        self.inner.reset()

    def reset(self) -> None:
        self.learner.reset()
        self._refs.clear()
        self.inner.reset()

    def _error(self, state: ControlState) -> np.ndarray | None:
        """The error to learn from (rad): now on the prediction, or ``lag`` ago on the smoothed
        estimate against the reference then (None until a lag of references is held)."""
        if self.lag_samples == 0:
            return np.array([state.alpha_ref_rad - state.alpha_rad, state.beta_ref_rad - state.beta_rad])
        self._refs.append((state.alpha_ref_rad, state.beta_ref_rad))
        if state.lagged_rad is None or len(self._refs) <= self.lag_samples:
            return None
        ref = self._refs[0]
        return np.array([ref[0] - state.lagged_rad[0], ref[1] - state.lagged_rad[1]])

    def step(self, state: ControlState, dt_s: float) -> ControlOutput:
        tau_fb = self.inner.torque(state)
        e = self._error(state)
        learn = state.pose_valid and e is not None
        u = self.learner.step(state.t_s, e if e is not None else np.zeros(2), self.gain * self.inner.kp_nm_per_rad,
                              learn=learn)
        tau_rc = np.array([u[1], u[0]])  # (τx, τy) = (β correction, α correction)
        return ControlOutput(
            tau_body_nm=tau_fb + tau_rc,
            b_sp_w_t=None,
            info={"tau_fb_nm": tau_fb, "tau_rc_nm": tau_rc, "u_rc_nm": u,
                  "rc_cycle": self.learner.cycle_index, "rc_sample": self.learner.sample_index},
        )
