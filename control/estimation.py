"""Delay-aware Kalman filter on the tip angles (paper Sec. Reduced Attitude Feedback Control).

Per axis φ ∈ {α, β} (independent, same model) a kinematic or plant state, one of

- ``constant_velocity``: ``x = [φ, φ̇]``, ``φ̈ = w``, w white angular acceleration of PSD q
  (rad²/s³); needs no plant knowledge and is unbiased under rest deflections and contact;
- ``constant_acceleration`` (default): ``x = [φ, φ̇, φ̈]``, white jerk of PSD q (rad²/s⁵); also
  plant-free, and predicts smooth (e.g. sinusoidal) motion much better over a delay or between
  15 Hz frames (the error of a 48 ms prediction is third order in the horizon, not second);
- ``second_order``: the identified plant ``φ̈ = −ω0² φ − 2Dω0 φ̇ + Kω0² τ_φ + w`` driven by the
  commanded torque (τ_α = τ_By, τ_β = τ_Bx), the paper's Eq. guidewire_identified_model
  without its delay (any actuation delay is left to the process noise); best when the torque
  is known and the plant fits (air: derivative feedback on a resonant wire).

Discretisation is exact (matrix exponential; Van Loan for the process noise) for every interval.

Delay: a measurement is *captured* at ``t_capture`` and arrives later.  The filter keeps a short
history of nodes (time, input over the preceding interval, attached measurements, prior and
posterior state and covariance).  ``update`` inserts the measurement at its capture time and
re-propagates every later node with its stored input, re-fusing the measurements stored there,
so the result equals a filter that had received every measurement in capture order.

Input convention: ``predict_to(t, u)`` propagates from the newest node to t with ``u`` (α, β)
held over that interval, i.e. ``u`` is the torque that was applied since the previous call.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import Field
from scipy.linalg import expm

from control.frames import body_rotation, rot_y
from control.schema import StrictModel

_T_EPS_S = 1e-9




class EstimatorConfig(StrictModel):
    """The ``estimator:`` section (units in the names).

    ``measurement_delay_ms`` is what the runtime subtracts from a pose's arrival time when the
    pose source gives no capture time.  The ``plant_*`` fields are used by ``second_order`` only
    (defaults: the paper's water fit).
    """

    enabled: bool = True
    # None: chosen by the gain-design rule (control.controllers.design) with the gains
    model: Literal["constant_velocity", "constant_acceleration", "second_order"] | None = None
    accel_noise_psd_rad2_per_s3: float = Field(20.0, gt=0.0)   # constant_velocity, second_order
    jerk_noise_psd_rad2_per_s5: float = Field(3.0, gt=0.0)     # constant_acceleration
    measurement_noise_rad: float = Field(0.002, gt=0.0)
    measurement_delay_ms: float = Field(15.0, ge=0.0, le=1000.0)
    history_s: float = Field(0.5, gt=0.0, le=10.0)
    initial_rate_std_rad_s: float = Field(1.0, gt=0.0)
    plant_static_gain_rad_per_nm: float = Field(8.3e5, gt=0.0)
    plant_natural_frequency_hz: float = Field(2.9, gt=0.0)
    plant_damping_ratio: float = Field(0.40, ge=0.0)


def omega_body_from_rates(alpha_rad: float, beta_rad: float, alpha_rate_rad_s: float,
                          beta_rate_rad_s: float, r_wh: np.ndarray) -> np.ndarray:
    """Body angular velocity ω_B (3,) in rad/s of ``R_WB = R_WH R_y(α) R_x(β)``.

    ``ω_W = α̇ R_WH e_y + β̇ R_WH R_y(α) e_x``, ``ω_B = R_WBᵀ ω_W``.
    """
    r_wh = np.asarray(r_wh, dtype=float)
    omega_w = alpha_rate_rad_s * r_wh[:, 1] + beta_rate_rad_s * (r_wh @ rot_y(alpha_rad))[:, 0]
    return body_rotation(alpha_rad, beta_rad, r_wh).T @ omega_w


def _discretise(a: np.ndarray, b: np.ndarray, q: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact (F, G, Q) of ``ẋ = A x + B u + e_n w`` over ``dt`` (ZOH input, Van Loan noise)."""
    n = a.shape[0]
    gqg = np.zeros((n, n))
    gqg[-1, -1] = q
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n] = -a
    vl[:n, n:] = gqg
    vl[n:, n:] = a.T
    ev = expm(vl * dt)
    f = ev[n:, n:].T
    qd = f @ ev[:n, n:]
    ab = np.zeros((n + 1, n + 1))
    ab[:n, :n] = a
    ab[:n, n] = b
    g = expm(ab * dt)[:n, n]
    return f, g, 0.5 * (qd + qd.T)


def discretise_kinematic(n: int, q: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form (F, G, Q) of the n-th order integrator chain driven by white noise of PSD q on
    its highest derivative (n = 2: constant velocity, n = 3: constant acceleration) — the same
    result as ``_discretise`` without matrix exponentials (real-time dt differs every period)."""
    f = np.eye(n)
    for k in range(1, n):
        f += np.diag(np.full(n - k, dt**k / math.factorial(k)), k)
    # Q_ij = q dt^(2n-1-i-j) / ((n-1-i)! (n-1-j)! (2n-1-i-j)), states ordered φ, φ̇, φ̈
    qd = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            a, b = n - 1 - i, n - 1 - j
            qd[i, j] = q * dt ** (a + b + 1) / (math.factorial(a) * math.factorial(b) * (a + b + 1))
    return f, np.zeros(n), qd


@dataclass
class _Node:
    t_s: float
    u_in: np.ndarray                      # (2,) input over (previous node, this node]
    x_prior: np.ndarray                   # (2 axes, n states)
    p_prior: np.ndarray                   # (2 axes, n, n)
    x: np.ndarray = field(init=False)
    p: np.ndarray = field(init=False)
    z: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.x = self.x_prior.copy()
        self.p = self.p_prior.copy()


class DelayAwareKalman:
    """Kalman filter on (α, β) that fuses delayed measurements at their capture time.

    ``predict_to(t_s, u)``, ``update(alpha, beta, t_capture_s) -> bool`` (False if older than the
    history), ``estimate(t_s) -> (α, β, α̇, β̇)``, ``reset()``.  Angles rad, rates rad/s, times s,
    inputs (τ_α, τ_β) = (τ_By, τ_Bx) in N m.
    """

    def __init__(
        self,
        process_noise_psd: float = 3.0,
        measurement_noise_rad: float = 0.002,
        history_s: float = 0.5,
        model: Literal["constant_velocity", "constant_acceleration", "second_order"] = "constant_acceleration",
        plant_static_gain_rad_per_nm: float = 8.3e5,
        plant_natural_frequency_hz: float = 2.9,
        plant_damping_ratio: float = 0.4,
        initial_rate_std_rad_s: float = 1.0,
    ) -> None:
        for name, v in (("process_noise_psd", process_noise_psd),
                        ("measurement_noise_rad", measurement_noise_rad), ("history_s", history_s),
                        ("initial_rate_std_rad_s", initial_rate_std_rad_s)):
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        self.q = float(process_noise_psd)
        self.r = float(measurement_noise_rad) ** 2
        self.history_s = float(history_s)
        self.initial_rate_var = float(initial_rate_std_rad_s) ** 2
        self.model = model
        if model == "constant_velocity":
            self._a = np.array([[0.0, 1.0], [0.0, 0.0]])
            self._b = np.zeros(2)
        elif model == "constant_acceleration":
            self._a = np.diag([1.0, 1.0], 1)
            self._b = np.zeros(3)
        elif model == "second_order":
            w0 = 2.0 * np.pi * plant_natural_frequency_hz
            self._a = np.array([[0.0, 1.0], [-(w0**2), -2.0 * plant_damping_ratio * w0]])
            self._b = np.array([0.0, plant_static_gain_rad_per_nm * w0**2])
        else:
            raise ValueError(f"unknown estimator model {model!r} "
                             "(constant_velocity | constant_acceleration | second_order)")
        self._n = self._a.shape[0]
        self._cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.reset()

    @classmethod
    def from_config(cls, cfg: EstimatorConfig) -> DelayAwareKalman:
        if cfg.model is None:
            raise ValueError("estimator.model is not set: resolve the designed configuration first "
                             "(control.controllers.resolve.resolve_design)")
        q = cfg.jerk_noise_psd_rad2_per_s5 if cfg.model == "constant_acceleration" else cfg.accel_noise_psd_rad2_per_s3
        return cls(q, cfg.measurement_noise_rad, cfg.history_s, cfg.model,
                   cfg.plant_static_gain_rad_per_nm, cfg.plant_natural_frequency_hz, cfg.plant_damping_ratio,
                   cfg.initial_rate_std_rad_s)

    def reset(self) -> None:
        """Forget everything (the next measurement re-initialises the filter)."""
        self._nodes: list[_Node] = []
        self._t_now_s: float | None = None
        self._u_last = np.zeros(2)
        self.n_fused = 0
        self.n_dropped = 0

    @property
    def initialized(self) -> bool:
        return bool(self._nodes)

    @property
    def t_now_s(self) -> float | None:
        return self._t_now_s

    # --- model ---------------------------------------------------------------------------------
    def _matrices(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = round(dt, 12)
        m = self._cache.get(key)
        if m is None:
            if self.model == "second_order":
                m = _discretise(self._a, self._b, self.q, dt)
            else:
                m = discretise_kinematic(self._n, self.q, dt)
            if len(self._cache) > 512:
                self._cache.clear()
            self._cache[key] = m
        return m

    def _propagate(self, x: np.ndarray, p: np.ndarray, dt: float, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if dt <= 0.0:
            return x.copy(), p.copy()
        f, g, qd = self._matrices(dt)
        x_new = x @ f.T + u[:, None] * g
        p_new = f @ p @ f.T + qd
        return x_new, p_new

    def _fuse(self, x: np.ndarray, p: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = p[:, 0, 0] + self.r                      # (2,) innovation variance per axis
        k = p[:, :, 0] / s[:, None]                  # (2 axes, 2)
        x_new = x + k * (z - x[:, 0])[:, None]
        p_new = p - s[:, None, None] * k[:, :, None] * k[:, None, :]
        return x_new, 0.5 * (p_new + np.swapaxes(p_new, 1, 2))

    def _settle(self, node: _Node) -> None:
        node.x, node.p = node.x_prior.copy(), node.p_prior.copy()
        for z in node.z:
            node.x, node.p = self._fuse(node.x, node.p, z)

    def _repropagate(self, start: int) -> None:
        for k in range(start, len(self._nodes)):
            node = self._nodes[k]
            if k > 0:
                prev = self._nodes[k - 1]
                node.x_prior, node.p_prior = self._propagate(prev.x, prev.p, node.t_s - prev.t_s, node.u_in)
            self._settle(node)

    def _append(self, t_s: float, u: np.ndarray) -> None:
        last = self._nodes[-1]
        x, p = self._propagate(last.x, last.p, t_s - last.t_s, u)
        self._nodes.append(_Node(t_s, u.copy(), x, p))

    def _prune(self) -> None:
        if self._t_now_s is None:
            return
        cutoff = self._t_now_s - self.history_s
        drop = 0
        while drop + 1 < len(self._nodes) and self._nodes[drop + 1].t_s <= cutoff:
            drop += 1
        if drop:
            del self._nodes[:drop]

    # --- API -----------------------------------------------------------------------------------
    def predict_to(self, t_s: float, u: np.ndarray | None = None) -> None:
        """Advance to ``t_s`` with input ``u`` = (τ_α, τ_β) N m held since the previous call (None: hold)."""
        if not np.isfinite(t_s):
            raise ValueError(f"predict_to: time must be finite, got {t_s}")
        u_arr = self._u_last if u is None else np.asarray(u, dtype=float)
        if u_arr.shape != (2,) or not np.all(np.isfinite(u_arr)):
            raise ValueError(f"predict_to: input must be finite with shape (2,), got {u}")
        if self._t_now_s is not None and t_s < self._t_now_s - _T_EPS_S:
            raise ValueError(f"predict_to: time went backwards ({t_s} < {self._t_now_s})")
        self._u_last = u_arr.copy()
        if self._nodes and t_s > self._nodes[-1].t_s + _T_EPS_S:
            self._append(float(t_s), u_arr)
        self._t_now_s = float(t_s) if self._t_now_s is None else max(self._t_now_s, float(t_s))
        self._prune()

    def update(self, alpha_rad: float, beta_rad: float, t_capture_s: float) -> bool:
        """Fuse a measurement captured at ``t_capture_s``; False (dropped) if older than the history."""
        z = np.array([alpha_rad, beta_rad], dtype=float)
        if not (np.all(np.isfinite(z)) and np.isfinite(t_capture_s)):
            raise ValueError(f"update: measurement and capture time must be finite, got {z.tolist()}, "
                             f"{t_capture_s}")
        t_c = float(t_capture_s)
        if not self._nodes:
            x0 = np.zeros((2, self._n))
            x0[:, 0] = z
            var0 = [1.0e4 * self.r, self.initial_rate_var] + [self.initial_rate_var * 100.0] * (self._n - 2)
            p0 = np.tile(np.diag(var0), (2, 1, 1))
            node = _Node(t_c, np.zeros(2), x0, p0)
            node.z.append(z)
            self._settle(node)
            self._nodes.append(node)
            if self._t_now_s is not None and self._t_now_s > t_c + _T_EPS_S:
                self._append(self._t_now_s, self._u_last)
            self._t_now_s = t_c if self._t_now_s is None else max(self._t_now_s, t_c)
            self.n_fused += 1
            return True
        if t_c < self._nodes[0].t_s - _T_EPS_S:
            self.n_dropped += 1
            return False
        if t_c > self._nodes[-1].t_s + _T_EPS_S:   # the usual case: newer than every node
            self._append(t_c, self._u_last)
            self._nodes[-1].z.append(z)
            self._settle(self._nodes[-1])
            self._t_now_s = max(self._t_now_s or t_c, t_c)
        else:
            times = [n.t_s for n in self._nodes]
            j = bisect.bisect_right(times, t_c + _T_EPS_S) - 1
            if abs(times[j] - t_c) <= _T_EPS_S:
                self._nodes[j].z.append(z)
                self._repropagate(j)
            else:
                nxt = self._nodes[j + 1]
                node = _Node(t_c, nxt.u_in.copy(), self._nodes[j].x, self._nodes[j].p)
                node.z.append(z)
                self._nodes.insert(j + 1, node)
                self._repropagate(j + 1)
        self.n_fused += 1
        self._prune()
        return True

    def estimate(self, t_s: float) -> tuple[float, float, float, float]:
        """(α, β, α̇, β̇) at ``t_s`` (rad, rad/s), predicted from the newest node at or before t_s."""
        if not self._nodes:
            raise ValueError("estimate: no measurement fused yet")
        nodes = self._nodes
        if t_s < nodes[0].t_s - _T_EPS_S:
            raise ValueError(f"estimate: t_s = {t_s} precedes the history (oldest {nodes[0].t_s})")
        if t_s + _T_EPS_S >= nodes[-1].t_s:   # the usual case: at or after the newest node
            j = len(nodes) - 1
        else:
            j = max(bisect.bisect_right([n.t_s for n in nodes], t_s + _T_EPS_S) - 1, 0)
        u = nodes[j + 1].u_in if j + 1 < len(nodes) else self._u_last
        node = nodes[j]
        dt = t_s - node.t_s
        x = node.x
        if dt > 0.0:   # the mean only (as _propagate's)
            f, g, _ = self._matrices(dt)
            x = x @ f.T + u[:, None] * g
        return float(x[0, 0]), float(x[1, 0]), float(x[0, 1]), float(x[1, 1])

    def smoothed(self, t_s: float) -> tuple[float, float, float, float]:
        """(α, β, α̇, β̇) at a past ``t_s`` given every measurement fused so far (rad, rad/s): the
        Rauch–Tung–Striebel smoother's mean over the history, backwards from the newest node
        (``x_s,k = x_k + C_k (x_s,k+1 − x⁻_k+1)``, ``C_k = P_k Fᵀ (P⁻_k+1)⁻¹``); a ``t_s`` between
        two nodes is smoothed as a node without a measurement there.  At or after the newest node
        it is ``estimate`` (nothing newer to smooth with).  A fixed-lag smoother when called at
        ``t_now − lag`` every period."""
        if not self._nodes:
            raise ValueError("smoothed: no measurement fused yet")
        nodes = self._nodes
        if t_s + _T_EPS_S >= nodes[-1].t_s:
            return self.estimate(t_s)
        if t_s < nodes[0].t_s - _T_EPS_S:
            raise ValueError(f"smoothed: t_s = {t_s} precedes the history (oldest {nodes[0].t_s})")
        # Backwards over the nodes that carry a measurement only: across nodes without one the
        # smoother step composes exactly (the stored prior at the later node is the pure
        # prediction from the earlier one, F(Δt) the product of the steps' transitions).
        later = len(nodes) - 1
        xs = nodes[later].x
        i = later - 1
        while nodes[i].t_s > t_s + _T_EPS_S:
            if nodes[i].z:
                xs = self._rts_step(nodes[i].x, nodes[i].p, nodes[later], nodes[later].t_s - nodes[i].t_s, xs)
                later = i
            i -= 1
        node, nxt = nodes[i], nodes[later]
        if t_s - node.t_s <= _T_EPS_S:
            return self._out(self._rts_step(node.x, node.p, nxt, nxt.t_s - node.t_s, xs))
        # inside (t_i, t_i+1): filtered there = predicted from t_i, then one smoother step
        x_f, p_f = self._propagate(node.x, node.p, t_s - node.t_s, nodes[i + 1].u_in)
        return self._out(self._rts_step(x_f, p_f, nxt, nxt.t_s - t_s, xs))

    @staticmethod
    def _out(x: np.ndarray) -> tuple[float, float, float, float]:
        return float(x[0, 0]), float(x[1, 0]), float(x[0, 1]), float(x[1, 1])

    def _rts_step(self, x: np.ndarray, p: np.ndarray, nxt: _Node, dt: float, xs_next: np.ndarray) -> np.ndarray:
        """One smoother step: the smoothed mean at a time with filtered ``x``, ``p`` from the
        smoothed mean ``xs_next`` of a node ``dt`` later and that node's prior (no measurement
        between the two)."""
        f = self._matrices(dt)[0]
        c_t = np.linalg.solve(nxt.p_prior, np.einsum("ij,ajk->aik", f, p))     # Cᵀ = (P⁻)⁻¹ F P
        return x + np.einsum("aji,aj->ai", c_t, xs_next - nxt.x_prior)

    def covariance(self, t_s: float) -> np.ndarray:
        """(2 axes, n, n) state covariance at ``t_s`` (as ``estimate``); states [φ, φ̇(, φ̈)]."""
        if not self._nodes:
            raise ValueError("covariance: no measurement fused yet")
        times = [n.t_s for n in self._nodes]
        j = max(bisect.bisect_right(times, t_s + _T_EPS_S) - 1, 0)
        u = self._nodes[j + 1].u_in if j + 1 < len(self._nodes) else self._u_last
        node = self._nodes[j]
        return self._propagate(node.x, node.p, t_s - node.t_s, u)[1]
