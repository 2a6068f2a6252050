"""The twin's truth accessors (docs/architecture.md §3): what the controller does not share —
the true pose, field, torque, currents and contact state — for the telemetry's ``truth``, the
tests and the reports.  Read-only views of ``control.twin.system.TwinSystem``'s state (a mixin
of it: the physics lives there).
"""

from __future__ import annotations

import math

import numpy as np

from control.magnetics.wrench import effective_torque
from control.twin.amplifier import effective_current_a
from control.twin.physics import ContactState, truth_field_w


class TwinTruth:
    """Truth accessors of ``TwinSystem`` (holder frame H, world frame W, SI units)."""

    @property
    def lever_m(self) -> float:
        """The TRUE lever arm (m): pivot → magnet centre (``twin.tip.lever_m``)."""
        return self._tip.lever_m

    def magnet_position_h(self) -> np.ndarray:
        return self._pivot_h + self._tip.lever_m * np.asarray(self._n)

    def true_tip_pose_w(self) -> tuple[np.ndarray, np.ndarray]:
        """Magnet centre (3,) m and dipole axis n (3,) in W, now."""
        t = self.world_from_holder
        return t.apply(self.magnet_position_h()), t.apply_vector(np.asarray(self._n))

    def true_tip_angles_rad(self) -> tuple[float, float]:
        """(α, β) of the true axis with respect to the holder (docs/architecture.md §2)."""
        nx, ny, nz = self._n
        return math.atan2(nx, nz), math.asin(max(-1.0, min(1.0, -ny)))

    def true_currents_a(self) -> np.ndarray:
        """The currents the amplifiers regulate (A): what their current sensors report before
        readback noise; the coils carry ``delivered_currents_a()``."""
        return np.asarray(self._i, dtype=float)

    def delivered_currents_a(self) -> np.ndarray:
        """The currents in the coils (A) in the last substep: regulated + offset + output noise
        (before the field gain saturation)."""
        return np.asarray(self._i, dtype=float) + self._out_last_a

    def contact_state(self) -> ContactState | None:
        """The tip's contact state (stuck, friction level, wall angle), None without contact."""
        return self._contact

    def setpoint_currents_a(self) -> np.ndarray:
        """The setpoint the current loops follow now (after the watchdog ramp)."""
        return np.asarray(self._u, dtype=float)

    def true_field_at_tip(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact true field b (3,) T and gradient 5-vector g (5,) T/m at the magnet, in W
        (truth model at the effective delivered currents, field offset included)."""
        amp = self.cfg.twin.amplifier
        eff = effective_current_a(self.delivered_currents_a(), amp.saturation_knee_a, amp.saturation_width_a)
        return truth_field_w(self.truth, self._mpem_to_world, self.true_tip_pose_w()[0], eff)

    def true_torque_w(self) -> np.ndarray:
        """Effective torque τ_c = m × b + ℓ n × f (N m, W) at the current state, exact."""
        _, n_w = self.true_tip_pose_w()
        b, g = self.true_field_at_tip()
        tau_c, _, _ = effective_torque(n_w, self._tip.m_abs_am2, self._tip.lever_m, b, g)
        return tau_c

    def applied_torque_w(self) -> np.ndarray:
        """τ_c the integrator applied in its last substep (cached field), N m in W."""
        return self.world_from_holder.apply_vector(np.asarray(self._tau_h))

    def rest_direction_h(self) -> np.ndarray:
        return self._rest_h.copy()

    def pivot_h(self) -> np.ndarray:
        return self._pivot_h.copy()

    @property
    def insertion_mm(self) -> float:
        return self._s_m * 1e3

    @property
    def advancer_speed_mm_s(self) -> float:
        return self._v_m_s * 1e3

    @property
    def vessel_branches(self) -> tuple[str, ...]:
        """The branches the wire occupies, root first."""
        return tuple(self._path.branches)

    def vessel_mesh_w(self) -> tuple[np.ndarray, np.ndarray]:
        """The phantom's tube mesh: vertices (V, 3) m in W, faces (F, 3)."""
        v, f = self.vessel.tube_mesh()
        return self.world_from_holder.apply(v), f

    def markers_w(self) -> np.ndarray:
        """True marker positions (K, 3) m in W."""
        return self.world_from_holder.apply(np.asarray(self.cfg.twin.mocap.markers_h_m, dtype=float))
