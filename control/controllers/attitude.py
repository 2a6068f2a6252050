"""Reduced-attitude PD feedback (paper Eq. reduced_attitude_feedback).

``τ_fb = −K_d ω_B + k_p R (n × n_SP)`` in the body frame B, R = R_WBᵀ (world → body).  Since
``n = e_Bz``, ``R (n × n_SP)`` has no z component; the law returns the realisable (τx, τy).
For small errors ``τ_Bx ≈ k_p (β_SP − β)`` and ``τ_By ≈ k_p (α_SP − α)``.
"""

from __future__ import annotations

import numpy as np

from control.controllers.base import Controller, ControlOutput, ControlState
from control.frames import body_rotation, cross3, n_from_angles


def damping_matrix(kd_nms_per_rad: float | np.ndarray) -> np.ndarray:
    """K_d as a (2, 2) matrix acting on (ω_Bx, ω_By); accepts a scalar, (2,), (2, 2) or (3, 3)."""
    kd = np.asarray(kd_nms_per_rad, dtype=float)
    if kd.ndim == 0:
        m = float(kd) * np.eye(2)
    elif kd.shape == (2,):
        m = np.diag(kd)
    elif kd.shape == (2, 2):
        m = kd.copy()
    elif kd.shape == (3, 3):
        m = kd[:2, :2].copy()
    else:
        raise ValueError(f"K_d must be a scalar, (2,), (2,2) or (3,3), got shape {kd.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("K_d must be finite")
    if np.min(np.linalg.eigvalsh(0.5 * (m + m.T))) < -1e-15:
        raise ValueError("K_d must be positive semidefinite")
    return m


def reduced_attitude_torque(
    n_w: np.ndarray,
    n_sp_w: np.ndarray,
    r_wb: np.ndarray,
    omega_body_rad_s: np.ndarray,
    kp_nm_per_rad: float,
    kd: np.ndarray,
) -> np.ndarray:
    """Body (τx, τy) in N m of Eq. reduced_attitude_feedback; ``kd`` a (2, 2) K_d in N m s/rad."""
    tau_p = kp_nm_per_rad * (np.asarray(r_wb).T @ cross3(n_w, n_sp_w))
    return tau_p[:2] - kd @ np.asarray(omega_body_rad_s, dtype=float)[:2]


class ReducedAttitudeController(Controller):
    """PD on the reduced attitude n ∈ S² towards ``n_SP = n(α_ref, β_ref)`` (via the holder).

    The body frame and n are taken from the estimated angles (α, β) of the state; ``kd`` may be
    0 (water, paper), a scalar, or a (2, 2) matrix in N m s/rad.
    """

    name = "attitude"

    def __init__(self, kp_nm_per_rad: float, kd_nms_per_rad: float | np.ndarray = 0.0) -> None:
        if not (np.isfinite(kp_nm_per_rad) and kp_nm_per_rad > 0.0):
            raise ValueError(f"kp_nm_per_rad must be finite and > 0, got {kp_nm_per_rad}")
        self.kp_nm_per_rad = float(kp_nm_per_rad)
        self.kd = damping_matrix(kd_nms_per_rad)

    def reset(self) -> None:
        """Stateless law: nothing to forget."""

    def torque(self, state: ControlState) -> np.ndarray:
        """τ_fb (2,) in N m for a state."""
        r_wb = body_rotation(state.alpha_rad, state.beta_rad, state.r_wh)
        n_sp = n_from_angles(state.alpha_ref_rad, state.beta_ref_rad, state.r_wh)
        return reduced_attitude_torque(r_wb[:, 2], n_sp, r_wb, state.omega_body_rad_s, self.kp_nm_per_rad,
                                       self.kd)

    def step(self, state: ControlState, dt_s: float) -> ControlOutput:
        tau = self.torque(state)
        return ControlOutput(tau_body_nm=tau, b_sp_w_t=None, info={"tau_fb_nm": tau.copy()})
