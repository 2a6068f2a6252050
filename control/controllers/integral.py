"""Integral action on the reduced attitude, designed from the plant (docs/architecture.md §2).

Why.  The paper's law is P(D) (Eq. reduced_attitude_feedback).  On a quasi-static plant
``φ = K τ`` it leaves ``1/(1 + k_p K)`` of a step, and ``k_p K`` is capped by the resonance and
the delay (GM 6 dB: 0.58 in the vessel, 0.03 in air).  An integral of the angle error adds a pole
at ``s = 0`` to the controller: the loop has infinite gain at DC, so a constant reference or
disturbance leaves no error whatever the true K (``τ_i = k_i ∫ e dt`` stops changing only at
``e = 0``).  An IMC disturbance estimate ``d̂ = LPF(φ − K τ)`` with feedforward ``(φ_ref − d̂)/K``
does the same with its gain tied to the model K; the plain integral is one gain, enters the
lifted loop as one state, and its robustness to K is what the gain margin states.

Law (per axis, the angle errors mapped as the P term maps them: α → τ_By, β → τ_Bx)::

    τ_i[k] = k_i z[k],     z[k+1] = z[k] + T_s (φ_ref[k] − φ̂[k])        (forward Euler, rad s)

Design (``design_integral``).  On a static plant a P + I loop has the slow pole
``λ = k_i K/(1 + k_p K)``: the static error decays as ``e^{−λt}`` and ``|S(jω)| ≈ ω/λ`` below
it.  The integral is designed for a settling time, not for the largest gain (a faster one costs
phase margin for nothing a held set point needs): ``λ = 1/time_constant_s`` (default 1 s: a
step's error falls to 5 % of the P loop's in 3 s).  ``k_i = λ (1 + k_p K)/K``; ``k_p``
is the P design's, lowered on a grid (×1, 0.95, …, 0.05) to the first one whose loop *with the
integral* holds PM ≥ 45° and GM ≥ 6 dB on the lifted multirate loop (``multirate.with_integrator``;
the ``second_order`` filter also on its ×0.5/×1.5 gain loops).  When no k_p allows the target λ,
the largest λ that meets the margins is taken (``targets_met`` False: the time constant is longer).
At a 15 Hz pose the margins are the same targets; what they allow is stated as the design's λ.

Anti-windup (``IntegralTerm``).  ``z`` is frozen while the pose is not valid, and, while the
allocation cannot realise the commanded torque (currents on the 45 A bound and a torque residual
> 0.1 %), it may only move towards zero (a wound-up term unwinds, never winds further); it is
reset when the deadman or enable drops, on a mode change and when the gains change.

Never combined with repetitive control (``control.controller_bank``): under a learner its DC bin
is the integral action, and the combination measured worse on the paper's specs and unstable on
set-point steps (docs/architecture.md §2).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from control.controllers import design as dz
from control.controllers import multirate as mr

# k_p grid, as fractions of the P-only design, searched from the top for the integral's margins
KP_FRACTIONS = tuple(np.round(np.arange(1.0, 0.0, -0.05), 2))
SATURATION_RESIDUAL = 1e-3       # relative torque residual above which the allocation "clipped"


@dataclass(frozen=True)
class IntegralDesign:
    """Designed integral gain with the P gain it goes with, and the margins of the loop with it."""

    ki_nm_per_rad_s: float
    kp_nm_per_rad: float
    time_constant_s: float           # 1/λ = (1 + k_p K)/(k_i K), the static error's decay time
    target_time_constant_s: float
    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float | None
    closed_loop_bandwidth_hz: float
    targets_met: bool

    @property
    def integral_time_s(self) -> float:
        """T_i = k_p / k_i (the PI zero at 1/T_i)."""
        return self.kp_nm_per_rad / self.ki_nm_per_rad_s


def _loops(plant: dz.Plant, loop: dz.Loop, model: dz.EstimatorModel) -> tuple[mr.LiftedLoop, ...]:
    return tuple(mr.with_integrator(ll) for ll in dz.robustness_loops(plant, loop, model))


def _meets(lls: tuple[mr.LiftedLoop, ...], kp: float, kd: float, ki: float, pm_deg: float, gm_db: float) -> bool:
    return all(mr.meets_margins(ll, kp, kd, pm_deg, gm_db, ki) for ll in lls)


def _max_ki(lls: tuple[mr.LiftedLoop, ...], kp: float, kd: float, k_static: float, pm_deg: float,
            gm_db: float) -> float | None:
    """Largest k_i meeting the margins with ``kp`` (log bisection of k_i K from 1e-4 to 1e3 1/s)."""
    lo, hi = 1e-4 / k_static, 1e3 / k_static
    if not _meets(lls, kp, kd, lo, pm_deg, gm_db):
        return None
    while hi / lo > 1.01:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if _meets(lls, kp, kd, mid, pm_deg, gm_db) else (lo, mid)
    return lo


def design_integral(plant: dz.Plant, loop: dz.Loop, kp_nm_per_rad: float, kd_nms_per_rad: float,
                    model: dz.EstimatorModel, time_constant_s: float = 1.0, pm_deg: float = 45.0,
                    gm_db: float = 6.0, kp_fixed: bool = False) -> IntegralDesign:
    """The rule of the module docstring.  ``kp_nm_per_rad``: the P design's (or a configured)
    gain, the top of the k_p grid; ``kp_fixed``: keep it (a configured k_p) and design k_i only."""
    if not (math.isfinite(time_constant_s) and time_constant_s > 0.0):
        raise ValueError(f"time_constant_s must be finite and > 0, got {time_constant_s}")
    k = plant.K_rad_per_nm
    lam = 1.0 / time_constant_s
    lls = _loops(plant, loop, model)
    fractions = (1.0,) if kp_fixed else KP_FRACTIONS
    pick = None
    for fr in fractions:
        kp = kp_nm_per_rad * float(fr)
        ki = lam * (1.0 + kp * k) / k
        if _meets(lls, kp, kd_nms_per_rad, ki, pm_deg, gm_db):
            pick = (kp, ki, True)
            break
    if pick is None:
        # the target λ is out of reach: the largest λ any k_p of the grid allows (stated as such)
        best = None
        for fr in fractions:
            kp = kp_nm_per_rad * float(fr)
            ki = _max_ki(lls, kp, kd_nms_per_rad, k, pm_deg, gm_db)
            if ki is not None and (best is None or ki * k / (1 + kp * k) > best[1] * k / (1 + best[0] * k)):
                best = (kp, ki)
        if best is None:
            raise ValueError("no integral gain keeps the loop within the margins (the P loop itself does not "
                             "meet them): design k_p first")
        pick = (*best, False)
    kp, ki, met = pick
    m = dz.loop_margins(plant, loop, kp, kd_nms_per_rad, model, ki)
    bw = dz.closed_loop_bandwidth_hz(plant, loop, kp, kd_nms_per_rad, model, ki)
    return IntegralDesign(ki, kp, (1.0 + kp * k) / (ki * k), time_constant_s, m.gain_margin_db,
                          m.phase_margin_deg, m.crossover_hz, bw, met)


def with_integral(att: dz.AttitudeDesign, plant: dz.Plant, loop: dz.Loop, time_constant_s: float,
                  kp_fixed: bool = False) -> tuple[dz.AttitudeDesign, IntegralDesign | None]:
    """The feedback in force with the integral term on ``att`` (its k_p lowered as the rule
    needs, its margins and bandwidth those of the loop with the integral), and the term's
    design; ``(att, None)`` when no integral gain keeps the margins (``att`` misses them)."""
    try:
        i = design_integral(plant, loop, att.kp_nm_per_rad, att.kd_nms_per_rad, att.estimator_model,
                            time_constant_s, att.pm_target_deg, att.gm_target_db, kp_fixed)
    except ValueError:
        return att, None
    return dataclasses.replace(att, kp_nm_per_rad=i.kp_nm_per_rad, loop_gain=i.kp_nm_per_rad * plant.K_rad_per_nm,
                               gain_margin_db=i.gain_margin_db, phase_margin_deg=i.phase_margin_deg,
                               crossover_hz=i.crossover_hz, closed_loop_bandwidth_hz=i.closed_loop_bandwidth_hz), i


def integral_design_dict(d: IntegralDesign) -> dict:
    return {**dataclasses.asdict(d), "integral_time_s": d.integral_time_s}


class IntegralTerm:
    """The integrated angle error ``z`` (2,) in rad s, ordered as the torque (τ_Bx ← β, τ_By ← α),
    and its torque ``k_i z`` (N m); see the module docstring for the anti-windup rules."""

    def __init__(self, ki_nm_per_rad_s: float) -> None:
        if not (math.isfinite(ki_nm_per_rad_s) and ki_nm_per_rad_s >= 0.0):
            raise ValueError(f"ki_nm_per_rad_s must be finite and >= 0, got {ki_nm_per_rad_s}")
        self.ki_nm_per_rad_s = float(ki_nm_per_rad_s)
        self.z_rad_s = np.zeros(2)
        self.saturated = False

    @property
    def active(self) -> bool:
        return self.ki_nm_per_rad_s > 0.0

    def reset(self) -> None:
        self.z_rad_s = np.zeros(2)
        self.saturated = False

    def torque_nm(self) -> np.ndarray:
        """(τx, τy) = k_i z in N m."""
        return self.ki_nm_per_rad_s * self.z_rad_s

    def advance(self, alpha_err_rad: float, beta_err_rad: float, dt_s: float, pose_valid: bool) -> None:
        """Add this period's error (after its torque was taken): frozen without a valid pose;
        while ``saturated`` only the components that unwind (move z towards 0) change."""
        if not (pose_valid and self.active):
            return
        e = np.array([beta_err_rad, alpha_err_rad], dtype=float)
        if not np.all(np.isfinite(e)):
            raise ValueError("integral action: the error must be finite")
        dz_ = dt_s * e
        if self.saturated:
            dz_ = np.where(dz_ * self.z_rad_s < 0.0, dz_, 0.0)
            dz_ = np.where(np.abs(dz_) > np.abs(self.z_rad_s), -self.z_rad_s, dz_)   # unwind to 0, not past
        self.z_rad_s = self.z_rad_s + dz_


__all__ = ["KP_FRACTIONS", "SATURATION_RESIDUAL", "IntegralDesign", "IntegralTerm", "design_integral",
           "integral_design_dict", "with_integral"]
