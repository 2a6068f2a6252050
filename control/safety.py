"""Safety supervisor (docs/architecture.md §6): one place that decides what a fault does.

Every period the runtime asks the supervisor for the system state and hands it the currents
the allocator wants; the supervisor returns the currents that may be written:

- hard clamp ``|i_k| ≤ ī`` (derated by the thermal model) and a slew-rate limit, never faster
  than the voltage-limited drive can follow (``L di/dt = v − R i``, ``|v| ≤ V_bus``);
- per-coil I²t thermal model (7.5 Ω coils): first-order heating ``θ̇ = (i²/i_cont² − θ)/τ_th``;
  the limit is derated above ``derate_start`` and a latched fault raised at ``θ ≥ 1``
  (before the coil overheats);
- deadman: operator commands older than ``deadman_ms`` (or ``enable`` released) → zero torque,
  advancer stop, state ``hold`` (not latched: it resumes with fresh, enabled commands);
- pose loss: no valid pose for ``pose_loss_ms`` while driving → currents ramp to zero, latched fault;
- e-stop: currents commanded to zero within the same period, latched until reset;
- repeated loop overruns, a loop stall, an amplifier error, measured currents that do not
  follow the command (stuck coil, lost commands) → latched fault.

States: ``idle | running | hold | fault | estop``.  Only an explicit ``reset`` clears a latch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control.config import SafetyConfig


@dataclass(frozen=True)
class Fault:
    code: str
    message: str
    t_s: float

    def as_dict(self) -> dict:
        return {"code": self.code, "message": self.message, "t": round(self.t_s, 4)}


def clamp_currents(currents_a: np.ndarray, limit_a: np.ndarray | float) -> np.ndarray:
    """Componentwise hard clamp to ±limit (A); NaN becomes 0 (never write a NaN to an amplifier)."""
    i = np.asarray(currents_a, dtype=float)
    finite = np.isfinite(i)
    if not finite.all():
        i = np.where(finite, i, 0.0)
    lim = np.asarray(limit_a, dtype=float)
    return np.minimum(np.maximum(i, -lim), lim)  # np.clip's result, without its Python-level overhead


def slew_limit(currents_a: np.ndarray, previous_a: np.ndarray, max_step_a: float | np.ndarray) -> np.ndarray:
    """Limit the change per period to ±max_step_a per coil (A; scalar or per coil)."""
    return previous_a + np.clip(currents_a - previous_a, -max_step_a, max_step_a)


def drive_slew_step_a(previous_a: np.ndarray, wanted_a: np.ndarray, resistance_ohm: float, inductance_h: float,
                      bus_voltage_v: float, headroom: float, dt_s: float) -> np.ndarray:
    """Largest current change per period (A, per coil) a voltage-limited drive can make:
    ``L di/dt = v − R i``, ``|v| ≤ V_bus``, using ``headroom`` of the voltage left over the
    resistive drop — h (V − R|i|)/L away from zero, h (V + R|i|)/L towards it."""
    ri = resistance_ohm * np.abs(previous_a)
    away = np.sign(wanted_a - previous_a) == np.sign(previous_a)
    rate = headroom * np.where(away, np.maximum(bus_voltage_v - ri, 0.0), bus_voltage_v + ri) / inductance_h
    return rate * dt_s


def thermal_step(theta: np.ndarray, currents_a: np.ndarray, i_cont_a: float, tau_s: float, dt_s: float) -> np.ndarray:
    """One exact step of ``θ̇ = (i²/i_cont² − θ)/τ`` with the current held over dt (dimensionless θ)."""
    target = (np.asarray(currents_a) / i_cont_a) ** 2
    a = math.exp(-dt_s / tau_s)
    return target + (theta - target) * a


def thermal_derating(theta: np.ndarray, start: float) -> np.ndarray:
    """Current-limit factor in [0, 1]: 1 below ``start``, falling as √((1 − θ)/(1 − start)) to 0 at θ = 1."""
    return np.sqrt(np.minimum(np.maximum((1.0 - theta) / (1.0 - start), 0.0), 1.0))


@dataclass
class Supervisor:
    """Safety state machine and current limiter.  Times in seconds on the backend clock."""

    cfg: SafetyConfig
    n_coils: int
    current_limit_a: float
    slew_a_per_s: float
    period_s: float
    resistance_ohm: float = 7.5
    inductance_h: float = 0.15
    bus_voltage_v: float = 400.0
    voltage_headroom: float = 0.8
    estopped: bool = False
    estop_event: Fault | None = None
    faults: list[Fault] = field(default_factory=list)
    theta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    last_written_a: np.ndarray = field(default_factory=lambda: np.zeros(0))
    overrun_history: list[int] = field(default_factory=list)
    hold_reason: str = ""
    _tracking_since: float | None = None

    def __post_init__(self) -> None:
        self.theta = np.zeros(self.n_coils)
        self.last_written_a = np.zeros(self.n_coils)

    # --- latches ---------------------------------------------------------------------------
    @property
    def latched(self) -> bool:
        return self.estopped or bool(self.faults)

    def estop(self, reason: str, t_s: float) -> None:
        if not self.estopped:
            self.estopped = True
            self.estop_event = Fault("estop", reason, t_s)

    def raise_fault(self, code: str, message: str, t_s: float) -> None:
        """Latch a fault (once per code until reset)."""
        if not any(f.code == code for f in self.faults):
            self.faults.append(Fault(code, message, t_s))

    def reset(self) -> list[str]:
        """Clear the latches; returns the codes cleared."""
        codes = [f.code for f in self.faults] + (["estop"] if self.estopped else [])
        self.faults.clear()
        self.estopped = False
        self.estop_event = None
        self.overrun_history.clear()
        self._tracking_since = None
        return codes

    # --- checks fed by the runtime ------------------------------------------------------------
    def note_period(self, overrun: bool, gap_s: float, t_s: float) -> None:
        """Record a period's timing: repeated overruns or a stall (gap ≫ period) latch a fault."""
        self.overrun_history.append(1 if overrun else 0)
        if len(self.overrun_history) > self.cfg.overrun_window:
            del self.overrun_history[0]
        if sum(self.overrun_history) >= self.cfg.overrun_fault_count:
            self.raise_fault("overruns", f"{sum(self.overrun_history)} overruns in the last "
                             f"{len(self.overrun_history)} periods", t_s)
        if gap_s > self.cfg.stall_fault_periods * self.period_s:
            self.raise_fault("loop_stall", f"control loop stalled for {gap_s * 1e3:.0f} ms", t_s)

    def check_amplifiers(self, ok: bool, message: str, coil_faults: tuple[str, ...], t_s: float) -> None:
        if not ok or any(coil_faults):
            detail = "; ".join(f"coil {k}: {f}" for k, f in enumerate(coil_faults) if f) or message
            self.raise_fault("amplifier", f"amplifier error: {detail}", t_s)

    def check_current_tracking(self, measured_a: np.ndarray, t_s: float) -> None:
        """Measured currents must follow what was written (a stuck coil, lost commands or a dead
        amplifier show as a sustained deviation beyond ``current_tracking_a``)."""
        dev = np.abs(np.asarray(measured_a, dtype=float) - self.last_written_a)
        if np.all(dev <= self.cfg.current_tracking_a):
            self._tracking_since = None
            return
        if self._tracking_since is None:
            self._tracking_since = t_s
        elif t_s - self._tracking_since >= self.cfg.current_tracking_ms * 1e-3:
            k = int(np.argmax(dev))
            self.raise_fault("current_tracking", f"coil {k} current {measured_a[k]:.1f} A does not follow the "
                             f"command {self.last_written_a[k]:.1f} A", t_s)

    def check_pose(self, pose_age_s: float, driving: bool, t_s: float) -> None:
        if driving and pose_age_s > self.cfg.pose_loss_ms * 1e-3:
            self.raise_fault("pose_loss", f"no valid pose for {pose_age_s * 1e3:.0f} ms "
                             f"(limit {self.cfg.pose_loss_ms:.0f} ms)", t_s)

    def deadman_ok(self, enable: bool, cmd_age_s: float) -> bool:
        """Operator commands are honoured only while enabled and fresh."""
        if not enable:
            self.hold_reason = "enable released"
            return False
        if cmd_age_s > self.cfg.deadman_ms * 1e-3:
            self.hold_reason = f"operator command {cmd_age_s * 1e3:.0f} ms old"
            return False
        self.hold_reason = ""
        return True

    # --- the current path -------------------------------------------------------------------
    def limit_a(self) -> np.ndarray:
        """Present per-coil current limit (A), thermally derated."""
        return self.current_limit_a * thermal_derating(self.theta, self.cfg.thermal_derate_start)

    def filter_currents(self, wanted_a: np.ndarray, t_s: float) -> np.ndarray:
        """Currents that may be written this period: zero on e-stop, ramp to zero on a fault,
        else clamp (derated) and slew-limit.  Updates the thermal model and its fault."""
        dt = self.period_s
        if self.estopped:
            out = np.zeros(self.n_coils)
        elif self.faults:
            out = slew_limit(np.zeros(self.n_coils), self.last_written_a, self.cfg.fault_ramp_a_per_s * dt)
        else:
            target = clamp_currents(wanted_a, self.limit_a())
            step = np.minimum(self.slew_a_per_s * dt, drive_slew_step_a(
                self.last_written_a, target, self.resistance_ohm, self.inductance_h, self.bus_voltage_v,
                self.voltage_headroom, dt))
            out = slew_limit(target, self.last_written_a, step)
            out = clamp_currents(out, self.limit_a())
        self.last_written_a = out
        return out

    def note_measured(self, measured_a: np.ndarray, t_s: float) -> None:
        """Advance the I²t model with the MEASURED currents (a stuck coil heats whatever is
        commanded); the derated limit keeps commanded currents below the fault, so the fault
        means the coil does not follow its command."""
        i = np.asarray(measured_a, dtype=float)
        nan = np.isnan(i)
        if nan.any():
            i = np.where(nan, 0.0, i)  # NaN reads as 0; ±inf stays (and latches the thermal fault)
        self.theta = thermal_step(self.theta, i, self.cfg.continuous_current_a, self.cfg.thermal_time_constant_s,
                                  self.period_s)
        if np.any(self.theta >= 1.0):
            k = int(np.argmax(self.theta))
            self.raise_fault("thermal", f"coil {k} I²t limit reached (θ = {self.theta[k]:.2f})", t_s)

    def fault_list(self) -> list[dict]:
        out = [f.as_dict() for f in self.faults]
        if self.estop_event is not None:
            out.insert(0, self.estop_event.as_dict())
        return out
