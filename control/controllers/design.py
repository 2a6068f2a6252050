"""Controller gains designed from the identified plant (paper Eqs. guidewire_identified_model,
reduced_attitude_feedback; Sec. Repetitive Control).

Plant, per axis (α ← τ_By, β ← τ_Bx), as identified by the multisine experiment at the loop's
tick (``control/sysid``)::

    G(s) = e^{−s T_d} K ω0² / (s² + 2 D ω0 s + ω0²)

``T_d`` is the effective commanded-torque → *measured*-angle delay; it includes the command
hold's half sample ``T_s/2`` and the pose latency ``T_lat`` (capture → arrival), which the
delay-aware Kalman filter predicts across.  The actuation delay left in the loop is therefore
``T_act = T_d − T_s/2 − T_lat``.

Loop (one axis, negative feedback, small angles), evaluated in frequency as the fundamental
harmonic of the sampled-data loop (aliasing neglected: |G| at ``f_s − f`` is ≤ 2 % of |G(f)|
for the presets at 100 Hz)::

    L(jω) = k(ω) · G(jω) e^{−jω T_act}
    k(ω)  = c ᵀ Π(ω) X(e^{jω T_p}),   c = [k_p, k_d, 0]

- ``X`` the steady-state Kalman filter at the pose period ``T_p`` (kinematic model
  ``constant_velocity`` or ``constant_acceleration``, process noise q, measurement noise r):
  posterior state per unit measured angle, ``X = (I − A_f e^{−jωT_p})⁻¹ K``, ``A_f = (I − K H) F``;
- ``Π`` the predictive hold: each control tick uses ``F(t − t_capture) x̂`` and holds the torque
  for ``T_s``.  Synchronous pose (``T_p = T_s``): ``Π = e^{−jωT_lat} F(T_lat) · ZOH_Ts``.  Slower
  pose: the prediction ramps across the frame interval, ``Π = e^{−jωT_lat} (1/T_p) ∫_0^{T_p}
  F(T_lat + s) e^{−jωs} ds · ZOH_Ts`` (the ticks' own hold as the ZOH factor);
- ``ZOH_Ts = (1 − e^{−jωT_s}) / (jωT_s)``.

The rule (``design_attitude``): over the estimator models and a grid of ``k_d / k_p`` (0 to 40 ms,
i.e. derivative action through the filter's rate estimate), the largest ``k_p`` whose loop has
phase margin ≥ ``pm_deg`` and gain margin ≥ ``gm_db`` (defaults 45°, 6 dB); the pair with the
largest low-frequency loop gain ``k_p K`` wins (ties: the larger closed-loop bandwidth).  When
no gain meets the targets (e.g. a slow pose on a stiff, delayed plant) the gain that maximises
``min(PM/pm_deg, GM/gm_db)`` is returned with ``targets_met = False`` and the margins it has.

Repetitive control (``design_repetitive``): the learned torque ``u_rc`` reaches the error through
``T_rc(jω) = G e^{−jωT_act} ZOH_Ts · M(ω) / (1 + L)`` (``M``: the filter's estimate per unit true
angle).  Per cycle a harmonic's error shrinks by ``ρ(ω) = |Q(ω)| · |1 − g k_p T_rc(jω) e^{jωdT_s}|``
(update ``u[(i − d) mod M] += g k_p e[i]``, zero-phase moving-average Q of odd length N_q).  The lead
``d`` is the group delay of ``T_rc`` over 0.1–2 Hz; ``(N_q, g)`` (N_q odd, |Q| ≥ 0.9 up to 1 Hz,
``max ρ ≤ 0.95`` at every frequency) minimise the worst error left after 10 cycles over the
learning band 0.25–2 Hz, ``ρ¹⁰ + |1 − Q| / |1 − Q (1 − g k_p T_rc e^{jωdT_s})|`` (the second
term is the fixed point the Q-filter leaves), all for the plant gain scaled by 0.5, 1 and 1.5
(robustness to torque lost at an active current limit and to model mismatch), with monotone
learning at low frequency (``1.5 g k_p T_rc(0) ≤ 1``: no per-cycle overshoot to wind up).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from scipy.linalg import solve_discrete_are

from control.controllers.margins import Margins, closed_loop_bandwidth_hz, stability_margins

KinematicModel = Literal["constant_velocity", "constant_acceleration"]
KINEMATIC_MODELS: tuple[KinematicModel, ...] = ("constant_velocity", "constant_acceleration")
ADDED_DAMPING = (0.0, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6)
# The learner must contract for a plant gain anywhere in 0.5–1.5× the identified one (torque lost
# to an active current constraint, field-model and lever-arm mismatch).
GAIN_SCALES = (0.5, 1.0, 1.5)
_GAUSS_NODES = 24


@dataclass(frozen=True)
class Plant:
    """The identified torque → angle plant (units in the names).

    ``delay_s`` total effective delay T_d at the loop tick (incl. the command hold's T_s/2 and
    ``pose_latency_s``); ``pose_rate_hz`` the pose rate the identification ran at.
    """

    K_rad_per_nm: float
    f0_hz: float
    damping: float
    delay_s: float
    pose_latency_s: float = 0.0
    pose_rate_hz: float = 100.0

    def __post_init__(self) -> None:
        for name in ("K_rad_per_nm", "f0_hz", "damping", "pose_rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"plant {name} must be finite and > 0, got {v}")
        for name in ("delay_s", "pose_latency_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"plant {name} must be finite and >= 0, got {v}")

    def actuation_delay_s(self, loop_period_s: float) -> float:
        """T_act = T_d − T_s/2 − T_lat (floored at 0): the delay the filter cannot predict across."""
        return max(self.delay_s - 0.5 * loop_period_s - self.pose_latency_s, 0.0)

    def frf(self, freq_hz: np.ndarray) -> np.ndarray:
        """G(j2πf) without the delay, rad/(N m)."""
        s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
        w0 = 2.0 * np.pi * self.f0_hz
        return self.K_rad_per_nm * w0**2 / (s**2 + 2.0 * self.damping * w0 * s + w0**2)


@dataclass(frozen=True)
class Loop:
    """Loop timing and the estimator's noise model (units in the names)."""

    pose_rate_hz: float = 100.0
    loop_rate_hz: float = 100.0
    accel_noise_psd_rad2_per_s3: float = 20.0
    jerk_noise_psd_rad2_per_s5: float = 3.0
    measurement_noise_rad: float = 0.002

    def __post_init__(self) -> None:
        if not (self.loop_rate_hz > 0 and 0 < self.pose_rate_hz <= self.loop_rate_hz * (1 + 1e-9)):
            raise ValueError(f"need 0 < pose_rate_hz <= loop_rate_hz, got {self.pose_rate_hz}, {self.loop_rate_hz}")

    @property
    def t_s(self) -> float:
        return 1.0 / self.loop_rate_hz

    @property
    def t_pose_s(self) -> float:
        return 1.0 / self.pose_rate_hz

    @property
    def synchronous(self) -> bool:
        return abs(self.t_pose_s - self.t_s) < 1e-9

    def process_noise(self, model: KinematicModel) -> float:
        return self.accel_noise_psd_rad2_per_s3 if model == "constant_velocity" else self.jerk_noise_psd_rad2_per_s5


# ------------------------------------------------------------------------------- estimator


def kinematic_transition(model: KinematicModel, tau_s: float) -> np.ndarray:
    """F(τ) of the integrator chain (φ, φ̇[, φ̈])."""
    n = 2 if model == "constant_velocity" else 3
    f = np.eye(n)
    for k in range(1, n):
        f += np.diag(np.full(n - k, tau_s**k / math.factorial(k)), k)
    return f


def steady_state_kalman(model: KinematicModel, q: float, r_rad: float, t_pose_s: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(F, K): transition over one pose period and the steady-state Kalman gain (posterior form).

    Process noise as ``control.estimation`` discretises it (white noise of PSD q on the highest
    derivative), measurement noise variance ``r_rad²``.
    """
    from control.estimation import discretise_kinematic

    n = 2 if model == "constant_velocity" else 3
    f, _g, qd = discretise_kinematic(n, q, t_pose_s)
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    r = np.array([[r_rad**2]])
    p_prior = solve_discrete_are(f.T, h.T, qd, r)
    k = p_prior @ h.T / float((h @ p_prior @ h.T + r)[0, 0])
    return f, k[:, 0]


def _zoh(w: np.ndarray, t_s: float) -> np.ndarray:
    wt = w * t_s
    out = np.ones_like(wt, dtype=complex)
    nz = np.abs(wt) > 1e-12
    out[nz] = (1.0 - np.exp(-1j * wt[nz])) / (1j * wt[nz])
    return out


def estimator_frf(freq_hz: np.ndarray, model: KinematicModel, loop: Loop, pose_latency_s: float
                  ) -> np.ndarray:
    """(F, n) response of the *applied* state estimate (incl. the predictive hold and the ticks'
    ZOH) per unit true angle: row f holds (φ̂, φ̂'[, φ̂'']) / φ at frequency f."""
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    tp = loop.t_pose_s
    f, k = steady_state_kalman(model, loop.process_noise(model), loop.measurement_noise_rad, tp)
    n = f.shape[0]
    h = np.zeros(n)
    h[0] = 1.0
    a_f = (np.eye(n) - np.outer(k, h)) @ f
    zinv = np.exp(-1j * w * tp)
    x = np.empty((w.size, n), dtype=complex)
    for i, zi in enumerate(zinv):
        x[i] = np.linalg.solve(np.eye(n) - a_f * zi, k)
    if loop.synchronous:
        hold = np.einsum("ij,fj->fi", kinematic_transition(model, pose_latency_s), x)
    else:
        nodes, weights = np.polynomial.legendre.leggauss(_GAUSS_NODES)
        s = 0.5 * tp * (nodes + 1.0)
        wts = 0.5 * weights                                            # (1/T_p) ∫_0^{T_p} ds
        fs = np.stack([kinematic_transition(model, pose_latency_s + si) for si in s])   # (G, n, n)
        ph = np.exp(-1j * np.outer(w, s)) * wts                       # (F, G)
        hold = np.einsum("fg,gij,fj->fi", ph, fs, x)
    return hold * (np.exp(-1j * w * pose_latency_s) * _zoh(w, loop.t_s))[:, None]


def _loop_parts(freq_hz: np.ndarray, plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                model: KinematicModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(estimate rows, actuation G e^{−jωT_act}, L) on ``freq_hz``."""
    f = np.asarray(freq_hz, dtype=float)
    est = estimator_frf(f, model, loop, plant.pose_latency_s)
    c = np.zeros(est.shape[1])
    c[0], c[1] = kp_nm_per_rad, kd_nms_per_rad
    act = actuation_frf(f, plant, loop)
    return est, act, (est @ c) * act


def loop_frf(freq_hz: np.ndarray, plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
             model: KinematicModel) -> np.ndarray:
    """Open-loop L(j2πf) (dimensionless, negative feedback) of the module docstring."""
    return _loop_parts(freq_hz, plant, loop, kp_nm_per_rad, kd_nms_per_rad, model)[2]


def actuation_frf(freq_hz: np.ndarray, plant: Plant, loop: Loop) -> np.ndarray:
    """Held torque → true angle: G(jω) e^{−jωT_act} (the hold sits in ``estimator_frf``)."""
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    return plant.frf(freq_hz) * np.exp(-1j * w * plant.actuation_delay_s(loop.t_s))


# ------------------------------------------------------------------------------- margins


def default_grid(loop: Loop, n: int = 2000) -> np.ndarray:
    """Log frequency grid 0.01 Hz … just below the loop's Nyquist frequency."""
    return np.geomspace(0.01, 0.499 * loop.loop_rate_hz, n)


# ------------------------------------------------------------------------------- the rule


@dataclass(frozen=True)
class AttitudeDesign:
    """Designed reduced-attitude gains and what they give on the modelled loop."""

    kp_nm_per_rad: float
    kd_nms_per_rad: float
    estimator_model: KinematicModel
    loop_gain: float                 # k_p K
    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float | None
    closed_loop_bandwidth_hz: float
    targets_met: bool
    pm_target_deg: float
    gm_target_db: float


def _meets(m: Margins, pm_deg: float, gm_db: float) -> bool:
    return m.phase_margin_deg >= pm_deg and m.gain_margin_db >= gm_db


def _score(m: Margins, pm_deg: float, gm_db: float) -> float:
    return min(m.phase_margin_deg / pm_deg, m.gain_margin_db / gm_db)


def _max_kp(a_frf: np.ndarray, b_frf: np.ndarray, kd: float, k_static: float, f: np.ndarray,
            pm_deg: float, gm_db: float) -> tuple[float, Margins] | None:
    """Largest k_p with ``L = k_p A + k_d B`` meeting the targets: log scan of k_p K, then bisection."""

    def margins(kp: float) -> Margins:
        return stability_margins(f, kp * a_frf + kd * b_frf)

    grid = np.geomspace(1e-3, 1e2, 51) / k_static
    ok = [_meets(margins(kp), pm_deg, gm_db) for kp in grid]
    if not any(ok):
        return None
    i = int(np.nonzero(ok)[0][-1])
    lo = grid[i]
    if i + 1 < len(grid):
        hi = grid[i + 1]
        for _ in range(20):
            mid = math.sqrt(lo * hi)
            if _meets(margins(mid), pm_deg, gm_db):
                lo = mid
            else:
                hi = mid
    return float(lo), margins(lo)


def kd_for_added_damping(plant: Plant, added_damping: float) -> float:
    """k_d (N m s/rad) that adds ``added_damping`` to the plant's damping ratio:
    ``ΔD = k_d K ω0 / 2`` (the wire's ``c = 2 D ω0 J`` with ``J = 1 / (K ω0²)``)."""
    return 2.0 * added_damping / (plant.K_rad_per_nm * 2.0 * np.pi * plant.f0_hz)


def design_attitude(plant: Plant, loop: Loop, pm_deg: float = 45.0, gm_db: float = 6.0,
                    models: tuple[KinematicModel, ...] = KINEMATIC_MODELS,
                    added_damping: tuple[float, ...] = ADDED_DAMPING,
                    kd_nms_per_rad: float | None = None) -> AttitudeDesign:
    """The rule of the module docstring: the largest admissible ``k_p K`` over models × k_d (a
    given ``kd_nms_per_rad`` is kept and only k_p and the model designed)."""
    kds = (float(kd_nms_per_rad),) if kd_nms_per_rad is not None else tuple(
        kd_for_added_damping(plant, dd) for dd in added_damping)
    return _design_attitude_cached(plant, loop, float(pm_deg), float(gm_db), tuple(models), kds)


@functools.lru_cache(maxsize=64)
def _design_attitude_cached(plant: Plant, loop: Loop, pm_deg: float, gm_db: float,
                            models: tuple[KinematicModel, ...], kds: tuple[float, ...]) -> AttitudeDesign:
    f = default_grid(loop)
    act = actuation_frf(f, plant, loop)
    best = None            # (key, kp, kd, model, margins, bw)
    fallback = None        # (score, kp, kd, model, margins)
    for model in models:
        est = estimator_frf(f, model, loop, plant.pose_latency_s)
        a_frf, b_frf = est[:, 0] * act, est[:, 1] * act
        for kd in kds:
            res = _max_kp(a_frf, b_frf, kd, plant.K_rad_per_nm, f, pm_deg, gm_db)
            if res is None:
                for kp in np.geomspace(1e-3, 1.0, 16) / plant.K_rad_per_nm:
                    m = stability_margins(f, kp * a_frf + kd * b_frf)
                    sc = _score(m, pm_deg, gm_db)
                    if fallback is None or sc > fallback[0]:
                        fallback = (sc, float(kp), kd, model, m)
                continue
            kp, m = res
            bw = closed_loop_bandwidth_hz(f, kp * a_frf + kd * b_frf)
            key = (round(kp * plant.K_rad_per_nm, 2), bw)
            if best is None or key > best[0]:
                best = (key, kp, kd, model, m, bw)
    if best is not None:
        _key, kp, kd, model, m, bw = best
        return AttitudeDesign(kp, kd, model, kp * plant.K_rad_per_nm, m.gain_margin_db, m.phase_margin_deg,
                              m.crossover_hz, bw, True, pm_deg, gm_db)
    # No gain meets the targets: the best compromise, stated as such.
    assert fallback is not None
    _s, kp, kd, model, m = fallback
    bw = closed_loop_bandwidth_hz(f, loop_frf(f, plant, loop, kp, kd, model))
    return AttitudeDesign(kp, kd, model, kp * plant.K_rad_per_nm, m.gain_margin_db, m.phase_margin_deg,
                          m.crossover_hz, bw, False, pm_deg, gm_db)


# ------------------------------------------------------------------------------- repetitive


@dataclass(frozen=True)
class RepetitiveDesign:
    """Designed repetitive gain (dimensionless, × k_p), lead and Q-filter window."""

    gain: float
    lead_ms: float
    window: int
    rho_max: float                  # worst per-cycle contraction over all frequencies
    rho_band: float                 # worst error left after 10 cycles over the learning band (0.25–2 Hz)


def q_response(freq_hz: np.ndarray, window: int, t_s: float) -> np.ndarray:
    """Zero-phase centred moving average of ``window`` samples: sin(πfNT)/(N sin(πfT))."""
    x = np.pi * np.asarray(freq_hz, dtype=float) * t_s
    out = np.ones_like(x)
    nz = np.abs(np.sin(x)) > 1e-12
    out[nz] = np.sin(window * x[nz]) / (window * np.sin(x[nz]))
    return out


def learning_frf(freq_hz: np.ndarray, plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                 model: KinematicModel) -> np.ndarray:
    """T_rc: added torque → estimated angle (rad/(N m)) of the closed loop."""
    est, act, lf = _loop_parts(freq_hz, plant, loop, kp_nm_per_rad, kd_nms_per_rad, model)
    # the learned torque is held like the feedback torque (the ZOH inside est[:, 0]); the error
    # is formed from the estimate φ̂
    return act * est[:, 0] / (1.0 + lf)


def design_repetitive(plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                      model: KinematicModel, rho_limit: float = 0.95, lead_ms: float | None = None,
                      window: int | None = None) -> RepetitiveDesign:
    """Lead, Q-filter window and learning gain of the module docstring; a given ``lead_ms`` or
    ``window`` is kept and the rest designed around it."""
    f = np.geomspace(0.05, 0.499 * loop.loop_rate_hz, 3000)
    t_rc = learning_frf(f, plant, loop, kp_nm_per_rad, kd_nms_per_rad, model)
    w = 2.0 * np.pi * f
    band = (f >= 0.1) & (f <= 2.0)
    ph = np.unwrap(np.angle(t_rc))
    delay = float(-np.polyfit(w[band], ph[band] - ph[band][0], 1)[0])
    d = max(round(delay / loop.t_s), 0) if lead_ms is None else round(lead_ms * 1e-3 / loop.t_s)
    comp = kp_nm_per_rad * t_rc * np.exp(1j * w * d * loop.t_s)
    learn = (f >= 0.25) & (f <= 2.0)
    gains = np.geomspace(0.05, 100.0, 91)
    best = None
    for n_q in (range(5, 102, 2) if window is None else (window,)):
        q = np.abs(q_response(f, n_q, loop.t_s))
        if window is None and q[f <= 1.0].min() < 0.9:     # keep the reference band (fundamental, harmonics)
            break
        worst = np.zeros(gains.size)
        left_worst = np.zeros(gains.size)
        for scale in GAIN_SCALES:
            one = 1.0 - scale * gains[:, None] * comp[None, :]
            rho = q[None, :] * np.abs(one)
            worst = np.maximum(worst, rho.max(axis=1))
            # error left after 10 cycles, relative to feedback alone: transient ρ¹⁰ plus the fixed
            # point |1 − Q| / |1 − Q (1 − g k_p T_rc e^{jωd})| the Q-filter leaves
            resid = np.abs(1.0 - q[None, :]) / np.abs(1.0 - q[None, :] * one)
            left_worst = np.maximum(left_worst, (rho[:, learn] ** 10 + resid[:, learn]).max(axis=1))
        # monotone learning at low frequency for every scale (no per-cycle overshoot, which an
        # active current limit turns into windup): 1.5 g k_p T_rc(0) ≤ 1
        monotone = max(GAIN_SCALES) * gains * float(np.real(comp[0])) <= 1.0
        band_worst = np.where((worst <= rho_limit) & monotone, left_worst, np.inf)
        j = int(np.argmin(band_worst))
        if np.isfinite(band_worst[j]) and (best is None or band_worst[j] < best[4] - 1e-3):
            best = (float(gains[j]), 1e3 * d * loop.t_s, n_q, float(worst[j]), float(band_worst[j]))
    if best is not None:
        return RepetitiveDesign(*best)
    # Nothing contracts everywhere (e.g. a fixed window that passes a resonance): the least-bad
    # gain, its worst ρ stated (> rho_limit).
    n_q = window if window is not None else 5
    q = np.abs(q_response(f, n_q, loop.t_s))
    rho = np.max([q[None, :] * np.abs(1.0 - sc * gains[:, None] * comp[None, :]) for sc in GAIN_SCALES], axis=0)
    j = int(np.argmin(rho.max(axis=1)))
    return RepetitiveDesign(float(gains[j]), 1e3 * d * loop.t_s, n_q, float(rho[j].max()), float(rho[j, learn].max()))


# ------------------------------------------------------------------------------- both


@dataclass(frozen=True)
class ControllerDesign:
    """The designed feedback and repetitive parameters for one plant and pose rate."""

    plant: Plant
    loop: Loop
    attitude: AttitudeDesign
    repetitive: RepetitiveDesign

    def as_dict(self) -> dict:
        return {"plant": asdict(self.plant), "loop": asdict(self.loop), "attitude": asdict(self.attitude),
                "repetitive": asdict(self.repetitive)}

    def config_overlay(self) -> dict:
        """The ``controllers:`` / ``estimator:`` overlay that applies this design."""
        a, r = self.attitude, self.repetitive
        return {
            "controllers": {
                "attitude": {"kp_nm_per_rad": float(f"{a.kp_nm_per_rad:.4g}"),
                             "kd_nms_per_rad": float(f"{a.kd_nms_per_rad:.4g}")},
                "repetitive": {"gain": round(r.gain, 3), "lead_ms": round(r.lead_ms, 1), "window": r.window},
            },
            "estimator": {"model": a.estimator_model},
        }


def design_controller(plant: Plant, loop: Loop, pm_deg: float = 45.0, gm_db: float = 6.0) -> ControllerDesign:
    """``design_attitude`` then ``design_repetitive`` on its gains."""
    att = design_attitude(plant, loop, pm_deg, gm_db)
    rc = design_repetitive(plant, loop, att.kp_nm_per_rad, att.kd_nms_per_rad, att.estimator_model)
    return ControllerDesign(plant, loop, att, rc)
