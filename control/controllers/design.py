"""Controller gains designed from the identified plant (paper Eqs. guidewire_identified_model,
reduced_attitude_feedback; Sec. Repetitive Control).

Plant, per axis (α ← τ_By, β ← τ_Bx), as identified by the multisine experiment at the loop's
tick (``control/sysid``)::

    G(s) = e^{−s T_d} K ω0² / (s² + 2 D ω0 s + ω0²)

``T_d`` is the effective commanded-torque → *measured*-angle delay; it includes the command
hold's half sample ``T_s/2`` and the pose latency ``T_lat`` (capture → arrival), which the
delay-aware Kalman filter predicts across.  The actuation delay left in the loop is therefore
``T_act = T_d − T_s/2 − T_lat``.

Loop model: ``control.controllers.multirate`` -- the 100 Hz ticks, the pose frames at their own
rate (15 Hz: a frame every 6⅔ ticks, held and predicted by the filter in between), the
estimator model's steady-state Kalman filter fused at capture time, the actuation delay and the
hold, lifted over the hyperperiod.  Margins are exact for that sampled-data loop (aliasing
included): gain margin from the smallest destabilising real loop-gain factor, phase margin from
the smallest destabilising phase factor ``e^{−jφ}``, both from the spectral radius of the
monodromy matrix.  Frequency responses (crossover, bandwidth, the learning loop) are the
fundamental of the harmonic transfer function.

The rule (``design_attitude``): over the estimator models (``constant_velocity``,
``constant_acceleration``, ``second_order`` -- the last with the filter's plant model, by default
the identified plant itself) and a grid of ``k_d`` (the damping ratio it adds, 0 to 0.6, through
the filter's rate estimate), the largest ``k_p`` whose loop is stable for every loop-gain factor
up to ``gm_db`` and every phase factor up to ``pm_deg`` (defaults 6 dB, 45°); the pair with the
largest low-frequency loop gain ``k_p K`` wins (ties: the larger closed-loop bandwidth).  When
no gain meets the targets, the largest k_p (first k_d) that meets the margins but not the
estimate bias, else the one that maximises ``min(PM/pm_deg, GM/gm_db)``, is returned with
``targets_met = False`` and the margins it has.  At a slow pose the targets are the same; what
they allow is lower (stated in the design: ``loop_gain``, bandwidth).

Repetitive control (``design_repetitive``): the learned torque ``u_rc`` reaches the estimate
the learner sees through ``T_rc(jω)`` (fundamental of the closed loop, torque added at the tick
→ the estimate the tick uses).  Per cycle a harmonic's error shrinks by
``ρ(ω) = |Q(ω)| · |1 − g k_p T_rc(jω) e^{jωdT_s}|`` (update ``u[(i − d) mod M] += g k_p e[i]``,
zero-phase moving-average Q of odd length N_q).  The lead ``d`` is the group delay of ``T_rc``
over 0.1–2 Hz; ``(N_q, g)`` (N_q odd, |Q| ≥ 0.9 up to 1 Hz, ``max ρ ≤ 0.95`` at every
frequency) minimise the worst error left after 10 cycles over the learning band 0.25–2 Hz,
``ρ¹⁰ + |1 − Q| / |1 − Q (1 − g k_p T_rc e^{jωdT_s})|`` (the second term is the fixed point the
Q-filter leaves), all for the plant gain scaled by 0.5, 1 and 1.5 (robustness to torque lost at
an active current limit and to model mismatch), with monotone learning at low frequency
(``1.5 g k_p T_rc(0) ≤ 1``: no per-cycle overshoot to wind up).

What the learner learns from (``learning_lag_s``): driving the filter's *prediction* across the
pose latency to the reference leaves the prediction's closed-loop error on the true angle
(``estimate_bias``: 8.8 % at 15 frames/s and 60 ms).  The reference-period learner therefore
learns the error ``lag`` = latency + one pose period before the tick on the filter's *smoothed*
estimate (frames on both sides: its error is the pose noise's), and stores it ``d`` = lag + lead
before that tick's bin; for a periodic reference that is exact.  Its ``T_rc`` is then
``e^{−jω lag}`` times the closed loop torque → true angle, and the same rule designs the lead
(now counted from the error's time), N_q and g on it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from control.controllers import multirate as mr
from control.controllers.margins import Margins

if TYPE_CHECKING:
    from control.controllers.integral import IntegralDesign

KinematicModel = Literal["constant_velocity", "constant_acceleration"]
EstimatorModel = Literal["constant_velocity", "constant_acceleration", "second_order"]
KINEMATIC_MODELS: tuple[KinematicModel, ...] = ("constant_velocity", "constant_acceleration")
ESTIMATOR_MODELS: tuple[EstimatorModel, ...] = ("constant_velocity", "constant_acceleration", "second_order")
ADDED_DAMPING = (0.0, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6)
# The learner must contract for a plant gain anywhere in 0.5–1.5× the identified one (torque lost
# to an active current constraint, field-model and lever-arm mismatch).
GAIN_SCALES = (0.5, 1.0, 1.5)
# The model-based filter must also predict the true angle: |φ̂/φ − 1| ≤ 2 % over the references'
# band (0.1–0.75 Hz) on every scaled plant (a 5° reference: ≤ 0.07° RMS left on the true angle).
REFERENCE_BAND_HZ = np.array([0.1, 0.25, 0.5, 0.75])
SECOND_ORDER_MAX_BIAS = 0.02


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
    """Loop timing and the estimator's noise model (units in the names).

    ``second_order_plant``: (K rad/(N m), f0 Hz, D) the ``second_order`` filter model runs with;
    ``None``: the identified plant's own (what the design then writes into ``estimator.plant_*``).
    """

    pose_rate_hz: float = 100.0
    loop_rate_hz: float = 100.0
    accel_noise_psd_rad2_per_s3: float = 20.0
    jerk_noise_psd_rad2_per_s5: float = 3.0
    measurement_noise_rad: float = 0.002
    second_order_plant: tuple[float, float, float] | None = None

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

    def process_noise(self, model: EstimatorModel) -> float:
        return self.jerk_noise_psd_rad2_per_s5 if model == "constant_acceleration" else self.accel_noise_psd_rad2_per_s3


@functools.lru_cache(maxsize=256)
def lifted(plant: Plant, loop: Loop, model: EstimatorModel, integral: bool = False) -> mr.LiftedLoop:
    """The multirate loop of ``plant`` at ``loop``'s rates with the filter ``model`` (and the
    integrated error as a state when ``integral``)."""
    if integral:
        return mr.with_integrator(lifted(plant, loop, model))
    so = loop.second_order_plant or (plant.K_rad_per_nm, plant.f0_hz, plant.damping)
    return mr.lifted_loop(plant.K_rad_per_nm, plant.f0_hz, plant.damping, plant.actuation_delay_s(loop.t_s),
                          plant.pose_latency_s, loop.t_s, loop.t_pose_s, model, loop.process_noise(model),
                          loop.measurement_noise_rad, so)


def default_grid(loop: Loop, n: int = 2000) -> np.ndarray:
    """Log frequency grid 0.01 Hz … just below the loop's Nyquist frequency."""
    return np.geomspace(0.01, 0.499 * loop.loop_rate_hz, n)


def loop_frf(freq_hz: np.ndarray, plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
             model: EstimatorModel, ki_nm_per_rad_s: float = 0.0) -> np.ndarray:
    """Open-loop L(j2πf) (negative feedback): fundamental of the loop broken at the tick torque
    (with integral action when ``ki_nm_per_rad_s`` > 0)."""
    ll = lifted(plant, loop, model, ki_nm_per_rad_s > 0.0)
    return -mr.harmonic_response(ll, freq_hz, kp_nm_per_rad, kd_nms_per_rad, 0.0, "torque", "feedback",
                                 ki_nm_per_rad_s)


def tracking_frf(freq_hz: np.ndarray, plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                 model: EstimatorModel, ki_nm_per_rad_s: float = 0.0) -> np.ndarray:
    """Closed loop, reference → true angle (rad/rad): fundamental at the ticks."""
    return mr.harmonic_response(lifted(plant, loop, model, ki_nm_per_rad_s > 0.0), freq_hz, kp_nm_per_rad,
                                kd_nms_per_rad, ki=ki_nm_per_rad_s)


# ------------------------------------------------------------------------------- the rule


@dataclass(frozen=True)
class AttitudeDesign:
    """Designed reduced-attitude gains and what they give on the modelled loop."""

    kp_nm_per_rad: float
    kd_nms_per_rad: float
    estimator_model: EstimatorModel
    loop_gain: float                 # k_p K
    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float | None
    closed_loop_bandwidth_hz: float
    targets_met: bool
    pm_target_deg: float
    gm_target_db: float


def loop_margins(plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float, model: EstimatorModel,
                 ki_nm_per_rad_s: float = 0.0) -> Margins:
    """Exact margins of the lifted loop; crossover: where |L| of the fundamental falls through 1."""
    ki = ki_nm_per_rad_s
    ll = lifted(plant, loop, model, ki > 0.0)
    gm = mr.gain_margin_db(ll, kp_nm_per_rad, kd_nms_per_rad, ki=ki)
    pm = mr.phase_margin_deg(ll, kp_nm_per_rad, kd_nms_per_rad, ki)
    f = default_grid(loop, 600)
    mag = np.abs(loop_frf(f, plant, loop, kp_nm_per_rad, kd_nms_per_rad, model, ki))
    idx = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    fc = None if idx.size == 0 else float(f[idx[-1]])
    return Margins(gm, pm, fc, None)


def closed_loop_bandwidth_hz(plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                             model: EstimatorModel, ki_nm_per_rad_s: float = 0.0) -> float:
    """−3 dB bandwidth of reference → true angle relative to its low-frequency value."""
    f = default_grid(loop, 600)
    t = np.abs(tracking_frf(f, plant, loop, kp_nm_per_rad, kd_nms_per_rad, model, ki_nm_per_rad_s))
    below = np.nonzero(t < t[0] / math.sqrt(2.0))[0]
    return float(f[-1]) if below.size == 0 else float(f[below[0]])


def _score(m: Margins, pm_deg: float, gm_db: float) -> float:
    return min(m.phase_margin_deg / pm_deg, m.gain_margin_db / gm_db)


def estimate_bias(ll: mr.LiftedLoop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                  freq_hz: np.ndarray = REFERENCE_BAND_HZ) -> float:
    """max |φ̂/φ − 1| over ``freq_hz`` in closed loop: the share of the true angle the estimate
    the learner drives to the reference gets wrong (the true error repetitive control leaves)."""
    est = mr.harmonic_response(ll, freq_hz, kp_nm_per_rad, kd_nms_per_rad, output="estimate")
    true = mr.harmonic_response(ll, freq_hz, kp_nm_per_rad, kd_nms_per_rad, output="true")
    return float(np.max(np.abs(est / true - 1.0)))


def _max_kp(lls: tuple[mr.LiftedLoop, ...], kd: float, k_static: float, pm_deg: float, gm_db: float,
            max_bias: float | None = None) -> float | None:
    """Largest k_p (same k_d) meeting the targets on every loop of ``lls`` (and, if given, an
    estimate bias ≤ ``max_bias``): log bisection of k_p K."""

    def meets(kp: float) -> bool:
        return (all(mr.meets_margins(ll, kp, kd, pm_deg, gm_db) for ll in lls)
                and (max_bias is None or all(estimate_bias(ll, kp, kd) <= max_bias for ll in lls)))

    # k_p K from 1e-3 (always admissible for a stable plant, else no design) up to 100: log
    # bisection to 0.5 % on the boundary between admissible and not
    lo, hi = 1e-3 / k_static, 1e2 / k_static
    if not meets(lo):
        return None
    if meets(hi):
        return hi
    while hi / lo > 1.005:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if meets(mid) else (lo, mid)
    return lo


def robustness_loops(plant: Plant, loop: Loop, model: EstimatorModel) -> tuple[mr.LiftedLoop, ...]:
    """The loops a candidate must hold its targets on: the plant as identified; with the
    ``second_order`` filter (whose model stays the identified plant) also the plant gain scaled
    by ``GAIN_SCALES`` -- the model-based filter, unlike a kinematic one, is not covered by the
    gain margin when the real gain differs from its model (torque lost at a current limit,
    field-model and lever-arm error), and it must keep its estimate unbiased there
    (``SECOND_ORDER_MAX_BIAS``: it does not model the actuation delay, which a kinematic filter
    never needs to know)."""
    if model != "second_order":
        return (lifted(plant, loop, model),)
    so = loop.second_order_plant or (plant.K_rad_per_nm, plant.f0_hz, plant.damping)
    fixed = dataclasses.replace(loop, second_order_plant=so)
    return tuple(lifted(dataclasses.replace(plant, K_rad_per_nm=plant.K_rad_per_nm * sc), fixed, model)
                 for sc in GAIN_SCALES)


def kd_for_added_damping(plant: Plant, added_damping: float) -> float:
    """k_d (N m s/rad) that adds ``added_damping`` to the plant's damping ratio:
    ``ΔD = k_d K ω0 / 2`` (the wire's ``c = 2 D ω0 J`` with ``J = 1 / (K ω0²)``)."""
    return 2.0 * added_damping / (plant.K_rad_per_nm * 2.0 * np.pi * plant.f0_hz)


def design_attitude(plant: Plant, loop: Loop, pm_deg: float = 45.0, gm_db: float = 6.0,
                    models: tuple[EstimatorModel, ...] = ESTIMATOR_MODELS,
                    added_damping: tuple[float, ...] = ADDED_DAMPING,
                    kd_nms_per_rad: float | None = None) -> AttitudeDesign:
    """The rule of the module docstring: the largest admissible ``k_p K`` over models × k_d (a
    given ``kd_nms_per_rad`` is kept and only k_p and the model designed)."""
    kds = (float(kd_nms_per_rad),) if kd_nms_per_rad is not None else tuple(
        kd_for_added_damping(plant, dd) for dd in added_damping)
    return _design_attitude_cached(plant, loop, float(pm_deg), float(gm_db), tuple(models), kds)


@functools.lru_cache(maxsize=64)
def _design_attitude_cached(plant: Plant, loop: Loop, pm_deg: float, gm_db: float,
                            models: tuple[EstimatorModel, ...], kds: tuple[float, ...]) -> AttitudeDesign:
    best = None            # (key, kp, kd, model, bandwidth or None)
    fallback = None        # ((score, kp), kp, kd, model)
    k_static = plant.K_rad_per_nm
    for model in models:
        lls = robustness_loops(plant, loop, model)
        ll = lifted(plant, loop, model)
        for kd in kds:
            kp = _max_kp(lls, kd, k_static, pm_deg, gm_db,
                         SECOND_ORDER_MAX_BIAS if model == "second_order" else None)
            if kp is None:
                if best is not None or kd != kds[0]:   # a compromise only matters if nothing meets; one k_d
                    continue
                for kp_try in np.geomspace(1e-3, 1.0, 8) / k_static:
                    m = Margins(mr.gain_margin_db(ll, float(kp_try), kd), mr.phase_margin_deg(ll, float(kp_try), kd),
                                None, None)
                    # margins met first (then the larger k_p: what failed was the bias), else the best score
                    sc = (min(_score(m, pm_deg, gm_db), 1.0), float(kp_try))
                    if fallback is None or sc > fallback[0]:
                        fallback = (sc, float(kp_try), kd, model)
                continue
            # the larger k_p K wins (to 1 %); ties: the larger closed-loop bandwidth
            key = round(kp * k_static, 2)
            if best is None or key > best[0]:
                best = (key, kp, kd, model, None)
            elif key == best[0]:
                bw_best = best[4] if best[4] is not None else closed_loop_bandwidth_hz(plant, loop, *best[1:4])
                bw = closed_loop_bandwidth_hz(plant, loop, kp, kd, model)
                best = (key, kp, kd, model, bw) if bw > bw_best else (*best[:4], bw_best)
    if best is not None:
        _key, kp, kd, model, bw = best
        bw = bw if bw is not None else closed_loop_bandwidth_hz(plant, loop, kp, kd, model)
        met = True
    else:
        # No gain meets the targets: the best compromise, stated as such.
        assert fallback is not None
        _s, kp, kd, model = fallback
        bw = closed_loop_bandwidth_hz(plant, loop, kp, kd, model)
        met = False
    m = loop_margins(plant, loop, kp, kd, model)
    return AttitudeDesign(kp, kd, model, kp * k_static, m.gain_margin_db, m.phase_margin_deg, m.crossover_hz, bw,
                          met, pm_deg, gm_db)


# ------------------------------------------------------------------------------- repetitive


@dataclass(frozen=True)
class RepetitiveDesign:
    """Designed repetitive gain (dimensionless, × k_p), lead and Q-filter window."""

    gain: float
    lead_ms: float
    window: int
    rho_max: float                  # worst per-cycle contraction over all frequencies
    rho_band: float                 # worst error left after 10 cycles over the learning band (0.25–2 Hz)
    lag_ms: float = 0.0             # the error learned this long before the tick, smoothed (0: predicted)


def q_response(freq_hz: np.ndarray, window: int, t_s: float) -> np.ndarray:
    """Zero-phase centred moving average of ``window`` samples: sin(πfNT)/(N sin(πfT))."""
    x = np.pi * np.asarray(freq_hz, dtype=float) * t_s
    out = np.ones_like(x)
    nz = np.abs(np.sin(x)) > 1e-12
    out[nz] = np.sin(window * x[nz]) / (window * np.sin(x[nz]))
    return out


def learning_lag_s(plant: Plant, loop: Loop) -> float:
    """The smoothed learner's lag (s): the oldest the newest pose is at a tick, latency plus one
    pose period, in whole ticks -- at ``t − lag`` the smoother has frames on both sides."""
    return math.ceil((plant.pose_latency_s + loop.t_pose_s) / loop.t_s - 1e-6) * loop.t_s


def learning_frf(freq_hz: np.ndarray, plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                 model: EstimatorModel, lag_s: float = 0.0) -> np.ndarray:
    """T_rc: torque added at the tick → the error sample the learner sees (rad/(N m)), closed loop
    (P(D): the learner never runs with the integral term).  ``lag_s`` 0: the estimate the tick
    uses (the filter's prediction across the latency); > 0: the smoothed estimate ``lag_s``
    before the tick, modelled as the true angle then (``e^{−jω lag} T_true``: with frames on both
    sides of it the smoother's error is the pose noise's, not the prediction's)."""
    ll = lifted(plant, loop, model)
    if lag_s <= 0.0:
        return mr.harmonic_response(ll, freq_hz, kp_nm_per_rad, kd_nms_per_rad, 1.0, "torque", "estimate")
    true = mr.harmonic_response(ll, freq_hz, kp_nm_per_rad, kd_nms_per_rad, 1.0, "torque", "true")
    return true * np.exp(-2j * np.pi * np.asarray(freq_hz, dtype=float) * lag_s)


def design_repetitive(plant: Plant, loop: Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                      model: EstimatorModel, rho_limit: float = 0.95, lead_ms: float | None = None,
                      window: int | None = None, lag_s: float = 0.0) -> RepetitiveDesign:
    """Lead, Q-filter window and learning gain of the module docstring for the learner that
    learns ``lag_s`` before the tick (``learning_frf``); a given ``lead_ms`` (counted from the
    error's time) or ``window`` is kept and the rest designed around it."""
    f = np.geomspace(0.05, 0.499 * loop.loop_rate_hz, 3000)
    t_rc = learning_frf(f, plant, loop, kp_nm_per_rad, kd_nms_per_rad, model, lag_s)
    w = 2.0 * np.pi * f
    band = (f >= 0.1) & (f <= 2.0)
    ph = np.unwrap(np.angle(t_rc))
    delay = float(-np.polyfit(w[band], ph[band] - ph[band][0], 1)[0])
    n_lag = round(lag_s / loop.t_s)
    # d: the whole shift from the error's tick, lag included (the lead is counted after it)
    d = max(round(delay / loop.t_s), n_lag) if lead_ms is None else round(lead_ms * 1e-3 / loop.t_s) + n_lag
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
            best = (float(gains[j]), 1e3 * (d - n_lag) * loop.t_s, n_q, float(worst[j]), float(band_worst[j]),
                    1e3 * n_lag * loop.t_s)
    if best is not None:
        return RepetitiveDesign(*best)
    # Nothing contracts everywhere (e.g. a fixed window that passes a resonance): the least-bad
    # gain, its worst ρ stated (> rho_limit).
    n_q = window if window is not None else 5
    q = np.abs(q_response(f, n_q, loop.t_s))
    rho = np.max([q[None, :] * np.abs(1.0 - sc * gains[:, None] * comp[None, :]) for sc in GAIN_SCALES], axis=0)
    j = int(np.argmin(rho.max(axis=1)))
    return RepetitiveDesign(float(gains[j]), 1e3 * (d - n_lag) * loop.t_s, n_q, float(rho[j].max()),
                            float(rho[j, learn].max()), 1e3 * n_lag * loop.t_s)


# ------------------------------------------------------------------------------- both


@dataclass(frozen=True)
class ControllerDesign:
    """The designed feedback and repetitive parameters for one plant and pose rate.

    ``attitude``: the feedback in force -- with integral action its k_p and margins are those of
    the loop *with* the integral term (``control.controllers.integral``); ``integral``: that
    term's design (None: off); ``p_only``: the P(D) rule's result before the integral lowered k_p.
    """

    plant: Plant
    loop: Loop
    attitude: AttitudeDesign
    repetitive: RepetitiveDesign
    integral: IntegralDesign | None = None
    p_only: AttitudeDesign | None = None

    @property
    def ki_nm_per_rad_s(self) -> float:
        return 0.0 if self.integral is None else self.integral.ki_nm_per_rad_s

    def as_dict(self) -> dict:
        from control.controllers.integral import integral_design_dict

        return {"plant": asdict(self.plant), "loop": asdict(self.loop), "attitude": asdict(self.attitude),
                "repetitive": asdict(self.repetitive),
                "integral": None if self.integral is None else integral_design_dict(self.integral)}

    def config_overlay(self) -> dict:
        """The ``controllers:`` / ``estimator:`` overlay that applies this design."""
        a, r, i = self.attitude, self.repetitive, self.integral
        return {
            "controllers": {
                "attitude": {"kp_nm_per_rad": float(f"{a.kp_nm_per_rad:.4g}"),
                             "kd_nms_per_rad": float(f"{a.kd_nms_per_rad:.4g}")},
                "integral": ({"enabled": False} if i is None else
                             {"enabled": True, "ki_nm_per_rad_s": float(f"{i.ki_nm_per_rad_s:.4g}")}),
                "repetitive": {"gain": round(r.gain, 3), "lead_ms": round(r.lead_ms, 1), "window": r.window,
                               "learn_lag_ms": round(r.lag_ms, 1)},
            },
            "estimator": {"model": a.estimator_model, **({
                "plant_static_gain_rad_per_nm": self.plant.K_rad_per_nm, "plant_natural_frequency_hz": self.plant.f0_hz,
                "plant_damping_ratio": self.plant.damping} if a.estimator_model == "second_order" else {})},
        }


def design_controller(plant: Plant, loop: Loop, pm_deg: float = 45.0, gm_db: float = 6.0,
                      integral_time_constant_s: float | None = 1.0) -> ControllerDesign:
    """``design_attitude``, then (unless ``integral_time_constant_s`` is None) the integral term
    with it (``control.controllers.integral.design_integral``), then ``design_repetitive`` on the
    P(D) loop with the k_p in force (the loop applies either the learner or the integral), for
    the learner at ``learning_lag_s``."""
    from control.controllers.integral import with_integral

    p_only = design_attitude(plant, loop, pm_deg, gm_db)
    att, integ = p_only, None
    if integral_time_constant_s is not None:
        att, integ = with_integral(p_only, plant, loop, integral_time_constant_s)
    # the loop never runs the learner with the integral on: it is designed on the P(D) loop
    rc = design_repetitive(plant, loop, att.kp_nm_per_rad, att.kd_nms_per_rad, att.estimator_model,
                           lag_s=learning_lag_s(plant, loop))
    return ControllerDesign(plant, loop, att, rc, integ, p_only)
