"""Which attitude setpoints the torque headroom can hold (issue 18 item 3; docs/architecture.md §7.5).

The rule, shared by the console's α–β pad (``web/js/steer.js`` mirrors it) and the 3D view:

1. **Holding torque.**  The identified plant maps torque to angle with the static gain K
   (rad/N m, paper Eq. guidewire_identified_model), linear about the present pose.  The torque
   that holds the present direction n, ``τ_now`` (body frame B, N m), is at rest the torque the
   coils realise: the command clipped to the headroom (``clip_to_headroom_nm``; a saturated
   command is not realised beyond it), which the console averages over 0.25 s so that the
   plant's transients do not count.  Holding the setpoint direction n_SP needs, to first
   order, ``τ_req = τ_now + φ_B / K`` where
   ``φ_B = θ R_WBᵀ (n × n_SP)/‖n × n_SP‖`` is the rotation vector from n to n_SP in B
   (θ = ∠(n, n_SP); its z component is zero since n = e_Bz).  For small angles
   ``τ_Bx ≈ τ_now,x + Δβ/K`` and ``τ_By ≈ τ_now,y + Δα cos β/K`` (the axes of the attitude law).
2. **Headroom polygon.**  The telemetry's headroom gives, in D directions ⟂ n, the largest
   realisable torque ρ_j (constrained and pinv).  Both realisable sets are convex (a zonotope,
   and the preimage of a box under Λ⁺), so the polygon through the D boundary points
   ``ρ_j û_j`` lies inside them: its radial function ``ρ_poly(û)`` never promises a torque the
   coils cannot make (conservative between the samples, exact at them).
3. **Reachable** ⇔ ``‖τ_req‖ ≤ ρ_poly(τ_req/‖τ_req‖)``, i.e. the headroom fraction
   ``‖τ_req‖ / ρ_poly ≤ 1``; ``pinv`` if within pinv's polygon, ``constrained`` if only the
   nullspace reaches it, else ``unreachable``.  The console shows the class; it never clips.

Limits of the rule: the headroom is the present pose's (the position and Λ change little over
a few degrees of tip rotation); K is the identified plant's (a stiffer environment than
identified makes the rule optimistic).  The same fraction of the torque *commanded now* is what
the haptic warning scales with (``web/js/haptics.js``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from control.frames import body_rotation, cross3, n_from_angles

__all__ = ["HOLD_AVERAGE_S", "Reach", "SetpointReach", "average_holding_torque_nm", "body_polar_angles_rad",
           "clip_to_headroom_nm", "headroom_fraction", "holding_torque_body_nm", "polygon_radius_nm",
           "setpoint_reach"]

Reach = Literal["pinv", "constrained", "unreachable"]
# Time constant (s) of the average of the realised torque that stands for τ_now (web/js/headroom.js
# HOLD_AVERAGE_S is the same number): long against the plant's transients (13 Hz, D 0.5 in the
# vessel), short against an operator's steering.
HOLD_AVERAGE_S = 0.25


@dataclass(frozen=True)
class SetpointReach:
    """A setpoint's holding torque ``torque_body_nm`` (2,) in B (N m), its fractions of the
    constrained and pinv headroom in that direction (dimensionless; > 1: beyond it) and the class."""

    torque_body_nm: np.ndarray
    fraction: float
    fraction_pinv: float
    reach: Reach


def body_polar_angles_rad(directions_w: np.ndarray, r_wb: np.ndarray) -> np.ndarray:
    """Polar angles (rad, in (−π, π]) in the body plane (e_Bx, e_By) of directions (D, 3) in W;
    ``r_wb`` (3, 3) the body rotation (columns e_Bx, e_By, n in W)."""
    d = np.asarray(directions_w, dtype=float) @ np.asarray(r_wb, dtype=float)[:, :2]
    return np.arctan2(d[:, 1], d[:, 0])


def polygon_radius_nm(angles_rad: np.ndarray, radii_nm: np.ndarray, query_rad: float) -> float:
    """Radial function (N m) along the angle ``query_rad`` of the closed polygon through the
    points ``r_j (cos θ_j, sin θ_j)`` (angles in any order, at least 3, spanning the circle:
    no gap of π or more).  On the edge P_j P_k bracketing the query direction u:
    ``s = (P_j × P_k) / (u × (P_k − P_j))`` (2-D cross products)."""
    th = np.mod(np.asarray(angles_rad, dtype=float), 2.0 * math.pi)
    r = np.asarray(radii_nm, dtype=float)
    if th.shape != r.shape or th.size < 3 or not (np.isfinite(th).all() and np.isfinite(r).all()) or (r < 0).any():
        raise ValueError("need >= 3 finite angles and radii >= 0 of one shape")
    order = np.argsort(th)
    th, r = th[order], r[order]
    gaps = np.diff(np.concatenate([th, th[:1] + 2.0 * math.pi]))
    if gaps.max() >= math.pi:
        raise ValueError("the headroom directions leave a gap of π or more")
    q = math.fmod(float(query_rad), 2.0 * math.pi) % (2.0 * math.pi)
    k = int(np.searchsorted(th, q, side="right"))
    j, k = (k - 1) % th.size, k % th.size
    pj = r[j] * np.array([math.cos(th[j]), math.sin(th[j])])
    pk = r[k] * np.array([math.cos(th[k]), math.sin(th[k])])
    u = np.array([math.cos(q), math.sin(q)])
    e = pk - pj
    den = u[0] * e[1] - u[1] * e[0]
    num = pj[0] * pk[1] - pj[1] * pk[0]
    if abs(den) <= 1e-300:      # both ends at the origin, or u along the edge through it
        return float(min(r[j], r[k]))
    return max(0.0, float(num / den))


def headroom_fraction(tau_body_nm: np.ndarray, angles_rad: np.ndarray, radii_nm: np.ndarray) -> float:
    """``‖τ‖ / ρ_poly(τ/‖τ‖)`` (dimensionless): 0 for τ = 0, inf where the headroom is 0."""
    tx, ty = (float(v) for v in tau_body_nm)
    mag = math.hypot(tx, ty)
    if mag == 0.0:
        return 0.0
    rho = polygon_radius_nm(angles_rad, radii_nm, math.atan2(ty, tx))
    return math.inf if rho <= 0.0 else mag / rho


def clip_to_headroom_nm(tau_body_nm: np.ndarray, angles_rad: np.ndarray, radii_nm: np.ndarray) -> np.ndarray:
    """τ scaled back radially onto the headroom polygon where it lies beyond it (2,) N m: the
    torque a saturated command realises, to first order (the allocator's least-residual torque
    lies on the boundary; the radial point stands in for it)."""
    tau = np.asarray(tau_body_nm, dtype=float)[:2]
    f = headroom_fraction(tau, angles_rad, radii_nm)
    return tau.copy() if f <= 1.0 else (np.zeros(2) if math.isinf(f) else tau / f)


def average_holding_torque_nm(prev_nm: np.ndarray | None, cmd_body_nm: np.ndarray, dt_s: float,
                              angles_rad: np.ndarray, radii_nm: np.ndarray,
                              tau_s: float = HOLD_AVERAGE_S) -> np.ndarray:
    """One step of τ_now's exponential average (2,) N m: the realised torque
    ``clip_to_headroom_nm(cmd)`` weighted ``1 − exp(−dt/τ)`` (the first sample taken as is)."""
    r = clip_to_headroom_nm(cmd_body_nm, angles_rad, radii_nm)
    if prev_nm is None:
        return r
    w = 1.0 - math.exp(-max(0.0, float(dt_s)) / tau_s)
    p = np.asarray(prev_nm, dtype=float)
    return p + w * (r - p)


def holding_torque_body_nm(alpha_rad: float, beta_rad: float, alpha_sp_rad: float, beta_sp_rad: float,
                           r_wh: np.ndarray, tau_now_body_nm: np.ndarray, k_rad_per_nm: float) -> np.ndarray:
    """``τ_now + φ_B / K`` (2,) in B (N m): the torque that holds n_SP (step 1 of the rule)."""
    if not (math.isfinite(k_rad_per_nm) and k_rad_per_nm > 0.0):
        raise ValueError(f"the plant's static gain K must be finite and > 0 rad/N m, got {k_rad_per_nm}")
    r_wb = body_rotation(alpha_rad, beta_rad, r_wh)
    n = r_wb[:, 2]
    n_sp = n_from_angles(alpha_sp_rad, beta_sp_rad, r_wh)
    axis = cross3(n, n_sp)
    s = float(np.linalg.norm(axis))
    theta = math.atan2(s, float(n @ n_sp))
    phi_b = np.zeros(3) if s == 0.0 else (theta / s) * (r_wb.T @ axis)
    return np.asarray(tau_now_body_nm, dtype=float)[:2] + phi_b[:2] / k_rad_per_nm


def setpoint_reach(alpha_deg: float, beta_deg: float, alpha_sp_deg: float, beta_sp_deg: float, r_wh: np.ndarray,
                   tau_now_body_nm: np.ndarray, k_rad_per_nm: float, directions_w: np.ndarray,
                   torque_max_nm: np.ndarray, torque_max_pinv_nm: np.ndarray) -> SetpointReach:
    """Classify a setpoint (α_SP, β_SP) at the present estimated angles (α, β), with the
    telemetry's headroom (``directions_w`` (D, 3), ``torque_max_nm``, ``torque_max_pinv_nm``
    (D,)) and the torque commanded now (body, N m).  Angles in degrees, ``r_wh`` (3, 3)."""
    a, b = math.radians(alpha_deg), math.radians(beta_deg)
    tau = holding_torque_body_nm(a, b, math.radians(alpha_sp_deg), math.radians(beta_sp_deg), r_wh,
                                 tau_now_body_nm, k_rad_per_nm)
    ang = body_polar_angles_rad(directions_w, body_rotation(a, b, r_wh))
    frac = headroom_fraction(tau, ang, torque_max_nm)
    frac_pinv = headroom_fraction(tau, ang, torque_max_pinv_nm)
    reach: Reach = "pinv" if frac_pinv <= 1.0 else "constrained" if frac <= 1.0 else "unreachable"
    return SetpointReach(tau, frac, frac_pinv, reach)
