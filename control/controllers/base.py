"""The controller interface the runtime calls once per control period (paper Sec. Control).

Frames (docs/architecture.md §2, ``control/frames.py``): tip angles α (about e_Hy) and β (about e_Hx) of the
holder frame H; body frame ``R_WB = body_rotation(α, β, r_wh)`` with ``e_Bz = n``.  The paper's R
(world → body) is ``R_WB.T``.  Only the body x, y torque components are realisable; to first
order a positive τ_Bx increases β and a positive τ_By increases α.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _vector(name: str, v: Any, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


@dataclass(frozen=True)
class ControlState:
    """What a controller sees at one control period (estimated, not raw, tip state).

    Angles in rad, rates in rad/s, ``n_w`` a unit vector in W, ``omega_body_rad_s`` in B,
    ``r_wh`` = R_WH (holder → world), ``p_w_m`` the tip position in W (m).
    """

    t_s: float
    alpha_rad: float
    beta_rad: float
    alpha_rate_rad_s: float
    beta_rate_rad_s: float
    n_w: np.ndarray
    omega_body_rad_s: np.ndarray
    r_wh: np.ndarray
    p_w_m: np.ndarray
    alpha_ref_rad: float
    beta_ref_rad: float
    pose_valid: bool
    # the filter's smoothed (α, β) at t_s − lag for a learner that asks for it (rad; None: not asked)
    lagged_rad: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_w", _vector("n_w", self.n_w, (3,)))
        object.__setattr__(self, "omega_body_rad_s", _vector("omega_body_rad_s", self.omega_body_rad_s, (3,)))
        object.__setattr__(self, "r_wh", _vector("r_wh", self.r_wh, (3, 3)))
        object.__setattr__(self, "p_w_m", _vector("p_w_m", self.p_w_m, (3,)))
        for name in ("t_s", "alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s",
                     "alpha_ref_rad", "beta_ref_rad"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"ControlState.{name} must be finite, got {getattr(self, name)}")


@dataclass(frozen=True)
class ControlOutput:
    """A controller's command for one period.

    Exactly one of the two is set: ``tau_body_nm`` (2,) = body-frame (τx, τy) in N m for torque
    allocation, or ``b_sp_w_t`` (3,) = a field setpoint in W in tesla (field alignment, allocated
    as ``i = A_b(p)⁺ b_SP``).  ``info`` carries telemetry values (floats and small arrays).
    """

    tau_body_nm: np.ndarray | None
    b_sp_w_t: np.ndarray | None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.tau_body_nm is None) == (self.b_sp_w_t is None):
            raise ValueError("ControlOutput needs exactly one of tau_body_nm and b_sp_w_t")
        if self.tau_body_nm is not None:
            object.__setattr__(self, "tau_body_nm", _vector("tau_body_nm", self.tau_body_nm, (2,)))
        if self.b_sp_w_t is not None:
            object.__setattr__(self, "b_sp_w_t", _vector("b_sp_w_t", self.b_sp_w_t, (3,)))


class Controller(ABC):
    """A control law with state: ``reset()`` forgets it, ``step(state, dt)`` runs one period."""

    name: str

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state (learned corrections, commands)."""

    @abstractmethod
    def step(self, state: ControlState, dt_s: float) -> ControlOutput:
        """The command for this period; ``dt_s`` is the measured period in s."""
