"""Manual torque control (paper Sec. Manual Torque Control): the operator commands (τx, τy)."""

from __future__ import annotations

import numpy as np

from control.controllers.base import Controller, ControlOutput, ControlState


def limit_radial(tau_body_nm: np.ndarray, max_torque_nm: float) -> np.ndarray:
    """Scale a (2,) torque down to norm ``max_torque_nm`` if it exceeds it (direction kept)."""
    tau = np.asarray(tau_body_nm, dtype=float)
    norm = float(np.linalg.norm(tau))
    return tau * (max_torque_nm / norm) if norm > max_torque_nm else tau.copy()


class ManualTorqueController(Controller):
    """Returns the operator's body torque, limited radially to ``max_torque_nm`` (default 10 µN m)."""

    name = "manual"

    def __init__(self, max_torque_nm: float = 1.0e-5) -> None:
        if not (np.isfinite(max_torque_nm) and max_torque_nm > 0.0):
            raise ValueError(f"max_torque_nm must be finite and > 0, got {max_torque_nm}")
        self.max_torque_nm = float(max_torque_nm)
        self._tau_nm = np.zeros(2)

    def set_command(self, tau_body_nm: np.ndarray) -> np.ndarray:
        """Set the operator command (body (τx, τy) in N m); returns the limited command."""
        tau = np.asarray(tau_body_nm, dtype=float)
        if tau.shape != (2,):
            raise ValueError(f"manual torque command must have shape (2,), got {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"manual torque command must be finite, got {tau.tolist()}")
        self._tau_nm = limit_radial(tau, self.max_torque_nm)
        return self._tau_nm.copy()

    @property
    def command_nm(self) -> np.ndarray:
        return self._tau_nm.copy()

    def reset(self) -> None:
        self._tau_nm = np.zeros(2)

    def step(self, state: ControlState, dt_s: float) -> ControlOutput:
        return ControlOutput(tau_body_nm=self._tau_nm.copy(), b_sp_w_t=None,
                             info={"tau_cmd_nm": self._tau_nm.copy()})
