"""The sampled-data attitude loop as it runs: 100 Hz ticks, pose frames at their own rate
(paper Sec. Reduced Attitude Feedback Control; docs/architecture.md §5).

One axis, small angles.  Time advances on a grid of ``δ = T_s / m`` substeps, ``m`` the
smallest integer that puts the frame period on the grid (100 Hz pose: m = 1; 15 Hz: m = 3,
δ = 3.33 ms, a frame every 20 substeps).  The loop is periodic over the hyperperiod
``lcm(T_s, T_p)`` (15 Hz: 200 ms, 20 ticks, 3 frames, the ticks meeting the frames 7, 7, 6
ticks apart); nothing in it is averaged or approximated in frequency:

- plant ``G(s) = K ω0² / (s² + 2Dω0 s + ω0²)`` exact over each substep, driven by the held
  torque delayed by ``T_act = T_d − T_s/2 − T_lat`` (the sub-substep remainder split over the
  substep as two held inputs);
- a frame is captured every ``T_p`` (the true angle at that instant) and delivered ``T_lat``
  later; the steady-state Kalman filter of the configured model (``constant_velocity``,
  ``constant_acceleration`` or ``second_order``, the last driven by the commanded torque as
  ``control.estimation`` drives it) fuses it at its capture time;
- each tick computes ``u = g·(−k_p φ̂ − k_d φ̂̇ + k_i z) + k_p r + u_add`` from the prediction of
  the newest *delivered* frame to the tick (chains ``c_i``: the filter's prediction from the i-th
  newest capture; a late frame is fused at its capture time and predicted across, as the
  delay-aware filter does) and holds it for ``T_s``;
- with integral action (``with_integrator``) the state carries ``z = T_s Σ_{j<k} (r_j − φ̂_j)``
  (rad s, forward Euler: the tick uses the sum up to the previous tick, then adds its own
  error), the law of ``control.controllers.integral``; without it ``k_i`` is 0 and there is no z.

``g`` is a scalar (complex allowed) in the loop broken at the tick torque.  The loop is stable
iff the monodromy matrix ``M(g)`` over one hyperperiod has spectral radius < 1.  Gain margin:
the smallest real ``g > 1`` that destabilises it; phase margin: the smallest ``φ`` such that
``g = e^{−jφ}`` does (for a time-invariant loop both are the classical margins of the sampled
loop, aliasing included).  Frequency responses are the fundamental of the harmonic transfer
function: the periodic steady state under an input ``e^{jωt}`` sampled at the ticks,
projected back onto ``e^{jωt}`` at the ticks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from control.estimation import discretise_kinematic

EstimatorModel = Literal["constant_velocity", "constant_acceleration", "second_order"]
_EPS = 1e-9
# Size of the lifted model the design evaluates (thousands of times): the presets need ≤ 20 ticks
# and ≤ 20 states; a 1 Hz pose or a 1 s delay would need hundreds.
MAX_TICKS = 60
MAX_STATES = 80


@dataclass(frozen=True)
class MultirateTiming:
    """Substeps per tick ``m``, per frame ``p``, ticks and frames per hyperperiod."""

    m: int
    p: int
    ticks: int
    frames: int
    delta_s: float


def multirate_timing(loop_period_s: float, pose_period_s: float, max_m: int = 12) -> MultirateTiming:
    """The coarsest substep that holds both periods (a frame period off every grid up to
    ``max_m`` substeps per tick is rounded to the finest one)."""
    ratio = pose_period_s / loop_period_s
    m = next((k for k in range(1, max_m + 1) if abs(ratio * k - round(ratio * k)) < 1e-6 * ratio * k), max_m)
    p = max(round(ratio * m), 1)
    n = m * p // math.gcd(m, p)
    return MultirateTiming(m, p, n // m, n // p, loop_period_s / m)


def filter_model(model: EstimatorModel, q: float, dt_s: float, second_order: tuple[float, float, float]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, G, Q) of the filter's model over ``dt_s``, as ``control.estimation`` discretises it;
    ``second_order`` = (K rad/(N m), f0 Hz, D) of the filter's plant model."""
    if model == "constant_velocity":
        return discretise_kinematic(2, q, dt_s)
    if model == "constant_acceleration":
        return discretise_kinematic(3, q, dt_s)
    from control.estimation import _discretise

    k, f0, d = second_order
    w0 = 2.0 * math.pi * f0
    a = np.array([[0.0, 1.0], [-(w0**2), -2.0 * d * w0]])
    return _discretise(a, np.array([0.0, k * w0**2]), q, dt_s)


def steady_state_gain(f: np.ndarray, qd: np.ndarray, r_rad: float) -> np.ndarray:
    """Posterior-form steady-state Kalman gain for an angle measurement of variance ``r_rad²``."""
    n = f.shape[0]
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    p_prior = solve_discrete_are(f.T, h.T, qd, np.array([[r_rad**2]]))
    return (p_prior @ h.T / float((h @ p_prior @ h.T)[0, 0] + r_rad**2))[:, 0]


def _plant_step(k: float, f0: float, d: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact (Φ, Γ) of the tip over ``dt`` with a held torque."""
    w0 = 2.0 * math.pi * f0
    ab = np.zeros((3, 3))
    ab[:2, :2] = [[0.0, 1.0], [-(w0**2), -2.0 * d * w0]]
    ab[1, 2] = k * w0**2
    e = expm(ab * dt)
    return e[:2, :2], e[:2, 2]


@dataclass
class LiftedLoop:
    """Per-tick factors of the hyperperiod: state before tick k's events ``X_k``,
    ``X_{k+1} = (A_k + g b_k (k_p hp_k + k_d hd_k + k_i hi_k)ᵀ) X_k + (k_p b_k + ri_k) r_k + b_k u_add,k``;
    ``est_k``, ``true_k`` read the estimate the tick uses and the true angle; ``hi``, ``ri`` are
    zero without integral action (``with_integrator`` adds the state z they read and feed)."""

    timing: MultirateTiming
    a: np.ndarray          # (ticks, n, n)
    b: np.ndarray          # (ticks, n)
    hp: np.ndarray         # (ticks, n): −φ̂ the tick uses
    hd: np.ndarray         # (ticks, n): −φ̂̇
    est: np.ndarray        # (ticks, n): φ̂ the tick uses
    true: np.ndarray       # (ticks, n): true φ at the tick
    t_s: float
    hi: np.ndarray | None = None   # (ticks, n): z, the integrated error (rad s)
    ri: np.ndarray | None = None   # (ticks, n): reference → z (T_s at z)

    def __post_init__(self) -> None:
        if self.hi is None:
            self.hi = np.zeros_like(self.hp)
        if self.ri is None:
            self.ri = np.zeros_like(self.hp)

    @property
    def n(self) -> int:
        return self.a.shape[1]

    @property
    def integral(self) -> bool:
        """The loop carries the integrated error z (``with_integrator``)."""
        return bool(np.any(self.hi))


def with_integrator(ll: LiftedLoop) -> LiftedLoop:
    """``ll`` with the integrated error z as one more (last) state: ``z_{k+1} = z_k + T_s (r_k −
    φ̂_k)``, read by the tick before its own error is added (``k_i z_k`` in the torque)."""
    if ll.integral:
        raise ValueError("the loop already has an integrator")
    t, n = ll.timing.ticks, ll.n
    a = np.zeros((t, n + 1, n + 1))
    a[:, :n, :n] = ll.a
    a[:, n, :n] = ll.t_s * ll.hp          # e_k = r_k − φ̂_k = r_k + hp_k · X_k
    a[:, n, n] = 1.0

    def pad(v: np.ndarray) -> np.ndarray:
        return np.concatenate([v, np.zeros((t, 1))], axis=1)

    hi, ri = np.zeros((t, n + 1)), np.zeros((t, n + 1))
    hi[:, n], ri[:, n] = 1.0, ll.t_s
    return LiftedLoop(ll.timing, a, pad(ll.b), pad(ll.hp), pad(ll.hd), pad(ll.est), pad(ll.true), ll.t_s, hi, ri)


def lifted_loop(k_rad_per_nm: float, f0_hz: float, damping: float, actuation_delay_s: float, pose_latency_s: float,
                loop_period_s: float, pose_period_s: float, model: EstimatorModel, process_noise: float,
                measurement_noise_rad: float, second_order: tuple[float, float, float]) -> LiftedLoop:
    """Build the hyperperiod factors of the module docstring (units in the names)."""
    tm = multirate_timing(loop_period_s, pose_period_s)
    dl = tm.delta_s
    n_a = math.floor(actuation_delay_s / dl + _EPS)
    frac = max(actuation_delay_s - n_a * dl, 0.0)
    phi, _ = _plant_step(k_rad_per_nm, f0_hz, damping, dl)
    if frac > 1e-12:
        phi_r, g_r = _plant_step(k_rad_per_nm, f0_hz, damping, dl - frac)
        g_now, g_prev = g_r, phi_r @ _plant_step(k_rad_per_nm, f0_hz, damping, frac)[1]
    else:
        g_now, g_prev = _plant_step(k_rad_per_nm, f0_hz, damping, dl)[1], np.zeros(2)
    f_d, g_d, _ = filter_model(model, process_noise, dl, second_order)
    f_p, _, q_p = filter_model(model, process_noise, tm.p * dl, second_order)
    kk = steady_state_gain(f_p, q_p, measurement_noise_rad)
    ne = f_d.shape[0]
    # chains needed: captures not yet delivered at any tick
    def undelivered(t: float) -> int:
        return math.floor(t / pose_period_s + _EPS) - math.floor((t - pose_latency_s) / pose_period_s + _EPS)
    q = max(undelivered(k * loop_period_s) for k in range(tm.ticks))
    nd = n_a + 1
    ip, idl, iu, ic = 0, 2, 2 + nd, 3 + nd
    n = ic + ne * (q + 1)
    if tm.ticks > MAX_TICKS or n > MAX_STATES:
        raise ValueError(f"the lifted loop would need {tm.ticks} ticks per hyperperiod and {n} states (at most "
                         f"{MAX_TICKS} and {MAX_STATES}): pose period {pose_period_s:g} s, actuation delay "
                         f"{actuation_delay_s:g} s, pose latency {pose_latency_s:g} s are outside the design")

    def chain(i: int) -> slice:
        return slice(ic + ne * i, ic + ne * (i + 1))

    # one substep's propagation
    prop = np.zeros((n, n))
    prop[ip:ip + 2, ip:ip + 2] = phi

    def u_col(lag: int) -> int:     # column holding u_{j−lag}
        return iu if lag == 0 else idl + lag - 1
    prop[ip:ip + 2, u_col(n_a)] += g_now
    prop[ip:ip + 2, u_col(n_a + 1)] += g_prev
    prop[idl, iu] = 1.0
    for j in range(1, nd):
        prop[idl + j, idl + j - 1] = 1.0
    prop[iu, iu] = 1.0
    for i in range(q + 1):
        prop[chain(i), chain(i)] = f_d
        prop[chain(i), iu] = g_d
    # a capture: shift the chains, fuse the true angle into the newest
    cap = np.eye(n)
    for i in range(q, 0, -1):
        cap[chain(i), :] = 0.0
        cap[chain(i), chain(i - 1)] = np.eye(ne)
    c0 = chain(0)
    cap[c0, c0] = np.eye(ne) - np.outer(kk, np.eye(ne)[0])
    cap[c0, ip] += kk
    hold = np.eye(n)
    hold[iu, iu] = 0.0
    eu = np.zeros(n)
    eu[iu] = 1.0
    a_l, b_l, hp_l, hd_l, est_l, true_l = [], [], [], [], [], []
    for k in range(tm.ticks):
        j0 = k * tm.m
        pre = cap if j0 % tm.p == 0 else np.eye(n)
        post = prop.copy()
        for j in range(j0 + 1, j0 + tm.m):
            post = prop @ (cap @ post if j % tm.p == 0 else post)
        i = undelivered(k * loop_period_s)
        read = np.zeros((2, n))
        read[0, chain(i).start], read[1, chain(i).start + 1] = 1.0, 1.0
        read = read @ pre
        a_l.append(post @ hold @ pre)
        b_l.append(post @ eu)
        hp_l.append(-read[0])
        hd_l.append(-read[1])
        est_l.append(read[0])
        true_l.append(np.eye(n)[ip])
    return LiftedLoop(tm, np.array(a_l), np.array(b_l), np.array(hp_l), np.array(hd_l), np.array(est_l),
                      np.array(true_l), loop_period_s)


def _feedback(ll: LiftedLoop, kp: float, kd: float, ki: float) -> np.ndarray:
    """(ticks, n): the tick's feedback torque ``−k_p φ̂ − k_d φ̂̇ + k_i z`` per unit state."""
    if ki != 0.0 and not ll.integral:
        raise ValueError("k_i != 0 needs the loop with its integrator (with_integrator)")
    return kp * ll.hp + kd * ll.hd + ki * ll.hi


def _factors(ll: LiftedLoop, g: np.ndarray, kp: float, kd: float, ki: float = 0.0) -> np.ndarray:
    """(G, ticks, n, n) closed-loop factors for loop-gain factors ``g`` (G,)."""
    fb = np.einsum("ti,tj->tij", ll.b, _feedback(ll, kp, kd, ki))          # (ticks, n, n)
    return ll.a[None] + np.asarray(g, dtype=complex)[:, None, None, None] * fb[None]


def spectral_radius(ll: LiftedLoop, g: np.ndarray, kp: float, kd: float, ki: float = 0.0) -> np.ndarray:
    """ρ(M(g)) for each loop-gain factor in ``g`` (complex allowed)."""
    fac = _factors(ll, np.atleast_1d(g), kp, kd, ki)
    m = fac[:, 0]
    for k in range(1, ll.timing.ticks):
        m = fac[:, k] @ m
    return np.abs(np.linalg.eigvals(m)).max(axis=-1)


def _first_unstable(ll: LiftedLoop, kp: float, kd: float, ki: float, x: np.ndarray, to_g, steps: int) -> float:
    """The smallest ``x`` on the ascending grid (refined by bisection) whose loop-gain factor
    ``to_g(x)`` destabilises the loop: −inf if it is unstable as designed, inf if no ``x`` does."""
    if spectral_radius(ll, np.array([1.0]), kp, kd, ki)[0] >= 1.0:
        return -math.inf
    bad = np.nonzero(spectral_radius(ll, to_g(x[1:]), kp, kd, ki) >= 1.0)[0]
    if bad.size == 0:
        return math.inf
    lo, hi = float(x[bad[0]]), float(x[bad[0] + 1])
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if spectral_radius(ll, to_g(np.array([mid])), kp, kd, ki)[0] < 1.0 else (lo, mid)
    return lo


def gain_margin_db(ll: LiftedLoop, kp: float, kd: float, gm_max_db: float = 60.0, ki: float = 0.0) -> float:
    """20 log10 of the smallest real g > 1 with ρ(M(g)) ≥ 1 (inf if none up to ``gm_max_db``;
    −inf if the loop is unstable as designed)."""
    return _first_unstable(ll, kp, kd, ki, np.linspace(0.0, gm_max_db, 121), lambda db: 10.0 ** (db / 20.0), 24)


def phase_margin_deg(ll: LiftedLoop, kp: float, kd: float, ki: float = 0.0) -> float:
    """The smallest phase φ (deg) with ρ(M(e^{−jφ})) ≥ 1 (inf if none: |L| < 1 throughout)."""
    return _first_unstable(ll, kp, kd, ki, np.linspace(0.0, 180.0, 181), lambda deg: np.exp(-1j * np.radians(deg)),
                           20)


def meets_margins(ll: LiftedLoop, kp: float, kd: float, pm_deg: float, gm_db: float, ki: float = 0.0) -> bool:
    """Stable for every real loop-gain factor in [1, 10^(gm/20)] and every phase in [0, pm]
    (each interval sampled at ≤ 1 dB / 5°)."""
    n_g = max(math.ceil(gm_db / 1.0), 1)
    n_p = max(math.ceil(pm_deg / 5.0), 1)
    ends = np.array([10.0 ** (gm_db / 20.0), np.exp(-1j * math.radians(pm_deg))])
    if not np.all(spectral_radius(ll, ends, kp, kd, ki) < 1.0):       # the usual failure, checked first
        return False
    g = np.concatenate([10.0 ** (np.linspace(0.0, gm_db, n_g + 1)[:-1] / 20.0),
                        np.exp(-1j * np.radians(np.linspace(0.0, pm_deg, n_p + 1)[1:-1]))])
    return bool(np.all(spectral_radius(ll, g, kp, kd, ki) < 1.0))


def harmonic_response(ll: LiftedLoop, freq_hz: np.ndarray, kp: float, kd: float, g: float = 1.0,
                      inject: Literal["reference", "torque"] = "reference",
                      output: Literal["true", "estimate", "feedback"] = "true", ki: float = 0.0) -> np.ndarray:
    """Fundamental of the periodic steady state, per unit input ``e^{jωt}`` at the ticks:
    input the reference (rad: enters as k_p r, and into z with integral action) or a torque
    added at the tick (N m); output the true angle, the filter's estimate the tick uses (rad), or
    the tick's feedback torque before the factor g, ``−k_p φ̂ − k_d φ̂̇ + k_i z`` (N m; with
    ``g = 0`` the open loop: ``L = −feedback / torque``)."""
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    fac = _factors(ll, np.array([g]), kp, kd, ki)[0]                   # (ticks, n, n)
    b = ll.b * kp + ll.ri if inject == "reference" else ll.b
    o = {"true": ll.true, "estimate": ll.est, "feedback": _feedback(ll, kp, kd, ki)}[output]
    rot = np.exp(-1j * w * ll.t_s)                                        # (F,)

    def sweep(y0: np.ndarray, collect: bool) -> tuple[np.ndarray, np.ndarray]:
        y, acc = y0, np.zeros(w.size, dtype=complex)
        for k in range(ll.timing.ticks):
            if collect:
                acc += y @ o[k]
            y = rot[:, None] * (y @ fac[k].T + b[k])
        return y, acc

    y_n, _ = sweep(np.zeros((w.size, ll.n), dtype=complex), False)     # Y_N = Φ_ω Y_0 + w_ω with Y_0 = 0
    m = fac[0]
    for k in range(1, ll.timing.ticks):
        m = fac[k] @ m
    phi_w = (rot ** ll.timing.ticks)[:, None, None] * m[None]
    y0 = np.linalg.solve(np.eye(ll.n)[None] - phi_w, y_n[:, :, None])[:, :, 0]
    return sweep(y0, True)[1] / ll.timing.ticks


__all__ = ["LiftedLoop", "MultirateTiming", "filter_model", "gain_margin_db", "harmonic_response", "lifted_loop",
           "meets_margins", "multirate_timing", "phase_margin_deg", "spectral_radius", "steady_state_gain",
           "with_integrator"]
