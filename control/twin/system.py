"""The digital twin (docs/architecture.md §3): amplifiers, true field, guidewire tip, advancer, vessel phantom
and holder, advanced on a fixed substep — physics only.

``TwinSystem(cfg, seed, preset)`` holds all physical state.  Its devices (coils, cameras, mocap,
advancer: ``control.twin.devices``, built by the backend factory ``control.backend`` through
``make_device(kind, "twin", twin=system)``, or ``system.device(kind)``) call
``sync(t_s)`` with the backend clock's time on every read/write, so the same twin runs in real
time (``MonotonicClock``) or as fast as possible (``SimClock``).  Physics time is an integer
number of substeps (no drift); events (command arrival) act at the nearest substep boundary.

Field evaluation: the true per-ampere field and gradient at the magnet (truth MPEM model,
rotated into H) are cached and re-evaluated when the magnet has moved more than
``twin.field_cache_tol_m`` (0.5 mm); in between, b per ampere is extrapolated to first order
with the cached gradient at the start of every 10-substep chunk, the gradient held.  At 437 mm
from the cover (|∇b|/|b| ≈ 5 /m) this errs by < 1e-5 relative in b and < 0.3 % in the
gradient, i.e. < 0.03 % of τ_c (the force moment is 2–8 % of it).

Delay budget: ``control.twin.delays`` (the preset's T_d split over command hold, amplifier,
command transport and camera frame age; the total stays the paper's T_d per preset).

Truth the controller does not share (each a knob, docs/architecture.md §3): the true field
(``twin.truth_model_file``: by default the model fitted to the measurements, the controller
allocates with the shipped calibration), the true lever arm (``twin.tip.lever_m``, 12 mm against
the controller's 10 mm: a different centre of rotation), the vessel's friction and wall
(``control.twin.physics``, per preset), the delivered-current noise and per-coil offset that the
readback does not show (``twin.amplifier.output_*``) and the field gain saturation above 40 A.
Physiological motion (``twin.physiology``, ``control.twin.physiology``; off by default) moves the
pivot, the rest direction and the holder and adds a pulsatile flow torque, chunk by chunk.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from control.config import Config
from control.devices import Clock, Device, make_device
from control.frames import RigidTransform, n_from_angles
from control.magnetics import load_mpem
from control.twin.amplifier import effective_current_a, loop_discretisation, loop_equivalent_delay_s
from control.twin.clock import SimClock
from control.twin.delays import DelayBudget, delay_budget, trigger_phase_s
from control.twin.history import PoseFrame, PoseHistory
from control.twin.physics import (
    ContactState,
    TipParams,
    amplifier_chunk,
    make_amp_params,
    ou_step,
    ramped_travel,
    tip_chunk,
    truth_rows_h,
)
from control.twin.physiology import PhysioClock, PhysioSample, chunk_disturbance
from control.twin.truth import TwinTruth
from control.twin.vessel import VesselPath, VesselTree, rotation_between

CHUNK_STEPS = 10

__all__ = ["CHUNK_STEPS", "DelayBudget", "PoseFrame", "TwinSystem", "delay_budget"]


class TwinSystem(TwinTruth):
    """All physics of the twin; see the module docstring (its truth accessors: ``control.twin.truth``)."""

    def __init__(
        self, cfg: Config, seed: int = 0, preset: str | None = None, clock: Clock | None = None,
        cameras: bool | None = None,
    ) -> None:
        tw = cfg.twin
        self.cfg = cfg
        self.clock: Clock = clock if clock is not None else SimClock()
        self.faults = tw.faults.knobs()
        self.preset_name = preset if preset is not None else tw.guidewire.preset
        if self.preset_name not in tw.guidewire.presets:
            raise ValueError(f"unknown guidewire preset {self.preset_name!r}; known: {sorted(tw.guidewire.presets)}")
        self.preset = tw.guidewire.presets[self.preset_name]
        self.truth = load_mpem(cfg.resolve(tw.truth_model_file))
        self.n_coils = self.truth.n_coils
        if self.n_coils != cfg.coils.n_coils:
            raise ValueError(f"truth model has {self.n_coils} coils, coils.n_coils is {cfg.coils.n_coils}")
        self.dt_s = tw.substep_s
        self._k = 0
        seeds = np.random.SeedSequence(seed).spawn(6)
        self._rng_coils = np.random.default_rng(seeds[0])
        self._rng_mocap = np.random.default_rng(seeds[1])
        self._rng_pose = np.random.default_rng(seeds[2])
        self.camera_seed = int(seeds[3].generate_state(1)[0])
        self._rng_output = np.random.default_rng(seeds[4])      # delivered-current noise and offsets
        self._rng_contact = np.random.default_rng(seeds[5])     # friction level

        # Amplifiers.
        amp = tw.amplifier
        phi, gamma = loop_discretisation(amp.bandwidth_hz, amp.damping_ratio, self.dt_s, amp.order)
        self._amp = make_amp_params(
            phi, gamma, amp.inductance_h, cfg.coils.resistance_ohm, amp.bus_voltage_v, amp.output_limit_a,
            amp.watchdog_ramp_a_per_s, self.dt_s, CHUNK_STEPS,
        )
        self.current_limit_a = min(cfg.coils.current_limit_a, amp.output_limit_a)
        self._i = [0.0] * self.n_coils
        self._w = [0.0] * self.n_coils
        self._u = [0.0] * self.n_coils
        self._pending: list[tuple[int, list[float]]] = []
        self._last_cmd_k: int | None = None
        self._sat_knee_a = amp.saturation_knee_a
        self._sat_width_a = amp.saturation_width_a
        self._out_noise_a = amp.output_noise_rms_a
        self._out_offset_a = amp.output_offset_rms_a * self._rng_output.standard_normal(self.n_coils)
        self._out_last_a = self._out_offset_a.copy()   # delivered − regulated, last substep

        # Tip: the TRUE lever arm (twin.tip.lever_m) and the preset's contact mechanics.
        p = self.preset
        lever = tw.tip.lever_m if tw.tip.lever_m is not None else cfg.tip.lever_m
        self._tip = TipParams(
            cfg.tip.m_abs_am2, lever, p.stiffness_nm_per_rad, p.inertia_kg_m2, p.damping_nms_per_rad,
            self.dt_s, p.friction_coefficient, p.friction_torque_nm, p.stiction_ratio,
            p.wall_stiffness_ratio * p.stiffness_nm_per_rad if p.wall_contact else 0.0,
        )
        self._contact = ContactState() if (p.wall_contact or self._tip.has_friction) else None
        self._magnet_radius_m = 0.5 * cfg.tip.magnet_diameter_m
        self._ou_x = 0.0   # friction level ν = max(0, 1 + x), x Ornstein-Uhlenbeck
        self._rest_local = n_from_angles(math.radians(p.rest_alpha_deg), math.radians(p.rest_beta_deg), np.eye(3))

        # Frames.
        self._mpem_to_world = cfg.mpem_to_world
        self._world_from_holder = cfg.world_from_holder
        self._cache_p_h: np.ndarray | None = None
        # Physiological motion (control.twin.physiology; off by default).
        self._physio = PhysioClock(tw.physiology, seed) if tw.physiology.enabled else None
        self.physio_now: PhysioSample | None = None

        # Vessel and advancer.
        self.vessel = VesselTree.from_config(tw.vessel)
        self._path = VesselPath(self.vessel)
        adv = tw.advancer
        self._s_m = self._path.update(adv.initial_insertion_mm * 1e-3, np.array([0.0, 0.0, 1.0]))
        self._v_m_s = 0.0
        self._v_target_m_s = 0.0
        self._update_pivot()
        self._n = self._rest_h.tolist()
        self._omega = [0.0, 0.0, 0.0]
        self._tau_h: tuple[float, float, float] = (0.0, 0.0, 0.0)

        # History ring (k, magnet centre (3), axis (3)) in H.
        self._history = PoseHistory(round(tw.history_s / self.dt_s) + 2 * CHUNK_STEPS, self.dt_s)
        self._record([(self._k, *self.magnet_position_h().tolist(), *self._n)])

        # Delays.
        rate = getattr(getattr(cfg, "loop", None), "rate_hz", 100.0)
        self.loop_period_s = 1.0 / rate
        cams_cfg = getattr(cfg, "cameras", None)
        cam_latency = tw.cameras.latency_s if tw.cameras.latency_s is not None else cams_cfg.latency_s
        self.delays = delay_budget(
            p.delay_s, self.loop_period_s, loop_equivalent_delay_s(amp.bandwidth_hz, amp.damping_ratio, amp.order),
            self.dt_s, cam_latency, amp.command_latency_s,
        )
        self.camera_rate_hz = tw.cameras.rate_hz or getattr(cams_cfg, "rate_hz", 100.0)
        # frame k exposed at k / rate + phase: triggered its latency ahead of the tick it reaches
        self.camera_phase_s = trigger_phase_s(self.delays.camera_latency_s, self.camera_rate_hz)
        self._pose_frame_last: PoseFrame | None = None

        # No devices here: the backend factory (control.backend) builds them through the driver
        # registry (control.twin.devices); ``device(kind)`` is the same for scripts and tests.
        self._devices: dict[str, Device] = {}
        del cameras   # accepted for old callers: cameras are the backend's choice (loop.pose_source)

    def device(self, kind: str) -> Device:
        """This twin's device of ``kind`` (coils, mocap, advancer, cameras), built once through
        ``make_device(kind, "twin", twin=self)``."""
        if kind not in self._devices:
            self._devices[kind] = make_device(kind, "twin", twin=self)
        return self._devices[kind]

    @property
    def coils(self) -> Any:
        return self.device("coils")

    @property
    def mocap(self) -> Any:
        return self.device("mocap")

    @property
    def advancer(self) -> Any:
        return self.device("advancer")

    # --- time -----------------------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """Physics time (s): substeps done × substep."""
        return self._k * self.dt_s

    def _step_of(self, t_s: float) -> int:
        return math.floor(t_s / self.dt_s + 1e-6)

    def sync(self, t_s: float) -> None:
        """Advance the physics to ``t_s`` (to the substep at or just before it); never backwards."""
        if not math.isfinite(t_s):
            raise ValueError(f"sync time must be finite, got {t_s}")
        k_target = self._step_of(t_s)
        while self._k < k_target:
            self._apply_due_command()
            k = self._k
            n = min(k_target - k, CHUNK_STEPS)
            trip = None if self._last_cmd_k is None else self._last_cmd_k + self._watchdog_steps() + 1
            ramp = trip is not None and k >= trip
            if trip is not None and k < trip:
                n = min(n, trip - k)
            switch = None
            if self._pending and self._pending[0][0] < k + n:
                k_sw, u_sw = self._pending.pop(0)
                switch = (k_sw - k, u_sw)
                if self._pending:
                    n = min(n, self._pending[0][0] - k)
            self._chunk(n, ramp, switch)
            if switch is not None:
                self._last_cmd_k = k + switch[0]
        self._apply_due_command()

    def _apply_due_command(self) -> None:
        while self._pending and self._pending[0][0] <= self._k:
            self._u = list(self._pending.pop(0)[1])
            self._last_cmd_k = self._k

    def _watchdog_steps(self) -> int:
        return math.floor(self.cfg.twin.amplifier.watchdog_ms * 1e-3 / self.dt_s + 1e-9)

    def watchdog_tripped(self) -> bool:
        return self._last_cmd_k is not None and self._k > self._last_cmd_k + self._watchdog_steps()

    # --- one chunk of substeps --------------------------------------------------------------------

    def _field_per_amp_h(self, p_h: np.ndarray) -> None:
        """Evaluate and cache the truth model's per-ampere field/gradient and offset at p (H)."""
        self._cache_p_h = p_h.copy()
        self._cache_f, self._cache_f0, self._cache_df, self._cache_df0 = truth_rows_h(
            self.truth, self._world_from_holder, self._mpem_to_world, p_h)

    def _chunk(self, n: int, ramp: bool, switch: tuple[int, list[float]] | None) -> None:
        fault, stuck = self.faults.coil_indices(self.n_coils)
        lev = self._tip.lever_m
        piv, rest, tau_ext, dh = self._pivot_list, self._rest_list, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if self._physio is not None:
            piv, rest, tau_ext, dh = self._physio_chunk(n)
        nx, ny, nz = self._n
        p_h = [piv[0] + lev * nx + dh[0], piv[1] + lev * ny + dh[1], piv[2] + lev * nz + dh[2]]
        c = self._cache_p_h
        if c is None or math.dist(p_h, c) > self.cfg.twin.field_cache_tol_m:
            self._field_per_amp_h(np.asarray(p_h))
        dp = np.asarray(p_h) - self._cache_p_h
        f_c = self._cache_f + self._cache_df @ dp                     # (C, 9) per ampere at p
        f_0 = self._cache_f0 + self._cache_df0 @ dp

        cur = amplifier_chunk(self._amp, self._i, self._w, self._u, n, ramp, fault, stuck, switch)
        cur = self._delivered(cur, fault)
        if float(np.abs(cur).max()) > self._sat_knee_a:
            cur = effective_current_a(cur, self._sat_knee_a, self._sat_width_a)
        field_rows = (cur @ f_c + f_0).tolist()
        if self._contact is not None:
            self._step_friction_level(n * self.dt_s)
        rows, tau = tip_chunk(self._tip, self._n, self._omega, rest, field_rows, piv, self._k,
                              self._contact, tau_ext)
        self._tau_h = tau
        self._k += n
        self._record(rows)
        if self._v_m_s != 0.0 or self._v_target_m_s != 0.0:
            self._advance_advancer(n * self.dt_s)

    def _physio_chunk(self, n: int) -> tuple[list[float], list[float], tuple[float, float, float], np.ndarray]:
        """Pivot, rest, flow torque for the next ``n`` substeps (disturbance at their middle), holder shift in H."""
        s = self.physio_now = self._physio.sample((self._k + 0.5 * n) * self.dt_s)
        piv, rest, tan, tau = chunk_disturbance(
            s, self._pivot_h, self._rest_h, self._tangent_h, self._n, self._physio.cfg, self._tip.lever_m,
            self._magnet_radius_m * 2.0, self.cfg.tip.magnet_length_m)
        if self._contact is not None:
            self._contact.tangent_h = tan
        return piv, rest, tau, self._world_from_holder.rotation.T @ s.holder_translation_w_m

    def _delivered(self, cur: np.ndarray, fault: int | None) -> np.ndarray:
        """Delivered currents (n, C) A: the regulated ones plus the per-coil offset and white
        noise (a faulted coil's output stage is off: neither)."""
        if self._out_noise_a == 0.0 and not self._out_offset_a.any():
            return cur
        err = self._out_offset_a + self._out_noise_a * self._rng_output.standard_normal(cur.shape)
        if fault is not None:
            err[:, fault] = 0.0
        self._out_last_a = err[-1]
        return cur + err

    def _step_friction_level(self, h_s: float) -> None:
        """Advance the Ornstein-Uhlenbeck friction level over ``h_s`` (exact discretisation)."""
        p = self.preset
        if p.friction_variation > 0.0:
            self._ou_x = ou_step(self._ou_x, h_s, p.friction_correlation_s, p.friction_variation,
                                 float(self._rng_contact.standard_normal()))
        self._contact.level = max(0.0, 1.0 + self._ou_x)

    # --- advancer / vessel ----------------------------------------------------------------------

    def _update_pivot(self) -> None:
        self._pivot_h = self._path.point_at(self._s_m)
        self._pivot_list = self._pivot_h.tolist()
        tangent = self._tangent_h = self._path.tangent_at(self._s_m)
        self._rest_h = rotation_between(np.array([0.0, 0.0, 1.0]), tangent) @ self._rest_local
        self._rest_list = self._rest_h.tolist()
        if getattr(self, "_contact", None) is not None:
            room = self._path.radius_at(self._s_m) - self._magnet_radius_m
            self._contact.tangent_h = (float(tangent[0]), float(tangent[1]), float(tangent[2]))
            self._contact.wall_angle_rad = math.asin(min(max(room, 0.0) / self._tip.lever_m, 1.0))

    def _advance_advancer(self, h: float) -> None:
        ds, v1 = ramped_travel(self._v_m_s, self._v_target_m_s, self.cfg.twin.advancer.max_accel_mm_s2 * 1e-3, h)
        s_new = self._s_m + ds
        s_cl = self._path.update(s_new, np.asarray(self._n))
        if s_cl != s_new:
            v1 = 0.0
            if self._v_target_m_s * (s_new - s_cl) > 0:
                self._v_target_m_s = 0.0
        self._s_m, self._v_m_s = s_cl, v1
        self._update_pivot()

    def set_advancer_speed(self, speed_m_s: float) -> None:
        self._v_target_m_s = float(speed_m_s)

    # --- history --------------------------------------------------------------------------------

    def _record(self, rows: list[tuple[float, ...]]) -> None:
        self._history.record(rows)

    def true_tip_pose_holder(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """TRUE magnet centre (3,) m and axis (3,) in H at a past time ``t_s`` (linear
        interpolation between substeps, axis renormalised).  Times up to one substep after the
        physics time give the current state; older than the history → ValueError."""
        return self._history.pose_at(t_s, self.t_s)

    # --- pose path without images -----------------------------------------------------------------

    def pose_frame(self, t_s: float) -> PoseFrame | None:
        """The newest capture delivered by ``t_s`` on the camera grid (k / rate + phase, delivered
        after the configured camera latency): the true pose then, noise-free — the ``twin_pose`` path.
        Honours camera_dropout (None), camera_freeze (the previous frame) and pose outliers."""
        self.sync(t_s)
        if self.faults.camera_dropout:
            return None
        if self.faults.camera_freeze and self._pose_frame_last is not None:
            return self._pose_frame_last
        k = math.floor((t_s - self.delays.camera_latency_s - self.camera_phase_s) * self.camera_rate_hz + 1e-6)
        if k < 0:
            return None
        t_cap = k / self.camera_rate_hz + self.camera_phase_s
        try:
            p, n = self.true_tip_pose_holder(max(t_cap, 0.0))   # before t = 0: the initial state
        except ValueError:
            return None
        if self.faults.pose_outlier_prob > 0 and self._rng_pose.random() < self.faults.pose_outlier_prob:
            d = self._rng_pose.normal(size=3)
            p = p + self.faults.pose_outlier_offset_m * d / np.linalg.norm(d)
        self._pose_frame_last = PoseFrame(t_cap, p, n, k)
        return self._pose_frame_last

    # --- placement ------------------------------------------------------------------------------

    @property
    def world_from_holder(self) -> RigidTransform:
        """The TRUE holder pose (what motion capture sees; moved by physiological motion)."""
        if self.physio_now is None:
            return self._world_from_holder
        t = self._world_from_holder
        return RigidTransform(t.rotation, t.translation_m + self.physio_now.holder_translation_w_m)

    def set_world_from_holder(self, t: RigidTransform) -> None:
        self._world_from_holder = t
        self._cache_p_h = None

    def place_tip(self, p_w: np.ndarray) -> None:
        """Translate the holder so that the magnet, with the tip along the holder axis (α = β = 0),
        sits at ``p_w`` (m, W); the holder's rotation is kept."""
        p_w = np.asarray(p_w, dtype=float)
        if p_w.shape != (3,) or not np.all(np.isfinite(p_w)):
            raise ValueError("place_tip needs a finite position (3,) in metres")
        r = self._world_from_holder.rotation
        ref_h = self._pivot_h + self._tip.lever_m * np.array([0.0, 0.0, 1.0])
        self.set_world_from_holder(RigidTransform(r, p_w - r @ ref_h))

    def place_tip_at_distance(self, distance_m: float) -> None:
        """The magnet (at α = β = 0) at ``distance_m`` from the coil cover, on the W z axis."""
        self.place_tip(np.array([0.0, 0.0, float(distance_m)]))

    def set_tip_state(self, n_h: np.ndarray, omega_h: np.ndarray | None = None) -> None:
        """Set the tip direction (and angular velocity, projected ⟂ n), holder frame."""
        n = np.asarray(n_h, dtype=float)
        n = n / np.linalg.norm(n)
        w = np.zeros(3) if omega_h is None else np.asarray(omega_h, dtype=float)
        self._n = n.tolist()
        self._omega = (w - (w @ n) * n).tolist()

    # --- commands from the devices ----------------------------------------------------------------

    def command_currents(self, currents_a: np.ndarray, t_s: float) -> None:
        """Queue a coil setpoint arriving at the amplifiers after the command latency."""
        k_apply = math.floor((t_s + self.delays.command_s) / self.dt_s + 0.5)
        k_apply = max(k_apply, self._k)
        self._pending = [e for e in self._pending if e[0] < k_apply]
        self._pending.append((k_apply, [float(x) for x in currents_a]))
        if k_apply <= self._k:
            self.sync(t_s)

    def stall(self, dt_s: float) -> None:
        """A loop stall: block ``dt_s`` of real time or advance the simulated clock."""
        adv = getattr(self.clock, "advance", None)
        if adv is not None:
            adv(dt_s)
        else:
            self.clock.sleep_until(self.clock.now() + dt_s)
