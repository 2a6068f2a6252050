"""Config models of the ``twin:`` section (the digital twin, docs/architecture.md §3).

``control/config.py`` imports this module while it builds ``Config``; to avoid an import cycle
the models derive from a local base with exactly the settings of ``control.config.Strict``
(unknown keys and non-finite numbers are errors, frozen).  Units in the field names.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from control.schema import StrictModel
from control.twin.faults import FaultsConfig
from control.twin.physiology import PhysiologyConfig


class GuidewirePreset(StrictModel):
    """Identified torque → angle dynamics ``G(s) = e^{−sT_d} K ω0² / (s² + 2Dω0 s + ω0²)``
    (paper Eq. guidewire_identified_model) and the rest deflection the environment imposes.

    The twin derives stiffness ``k = 1/K`` (N m/rad), inertia ``J = k/ω0²`` (kg m²) and viscous
    damping ``c = 2 D ω0 J`` (N m s/rad); ``delay_s`` is the total delay of the chain
    (command hold + amplifier + command transport + camera), see ``control.twin.system``.
    ``rest_alpha_deg``/``rest_beta_deg`` rotate the rest direction away from the local
    centreline tangent (the tip angles' convention, docs/architecture.md §2)."""

    K_rad_per_nm: float = Field(gt=0.0)
    f0_hz: float = Field(gt=0.0, le=200.0)
    damping: float = Field(gt=0.0, le=10.0)
    delay_s: float = Field(ge=0.0, le=1.0)
    rest_alpha_deg: float = Field(0.0, ge=-45.0, le=45.0)
    rest_beta_deg: float = Field(0.0, ge=-45.0, le=45.0)
    # Contact mechanics the controller does not model (control.twin.physics): Coulomb friction
    # τ_f = ν (friction_torque_nm + friction_coefficient |τ_restoring|) with stick-slip
    # (stiction_ratio: breakaway / sliding), ν a slowly varying level (Ornstein-Uhlenbeck, relative
    # σ friction_variation, correlation time friction_correlation_s), and the vessel wall.
    friction_coefficient: float = Field(0.0, ge=0.0, le=1.0)
    friction_torque_nm: float = Field(0.0, ge=0.0)
    stiction_ratio: float = Field(1.0, ge=1.0, le=5.0)
    friction_variation: float = Field(0.0, ge=0.0, le=1.0)
    friction_correlation_s: float = Field(0.5, gt=0.0, le=60.0)
    # wall contact: the magnet touches the vessel wall (tube radius at the pivot); the wall's
    # angular stiffness relative to the preset's (1/K)
    wall_contact: bool = False
    wall_stiffness_ratio: float = Field(50.0, gt=0.0, le=1000.0)

    @property
    def stiffness_nm_per_rad(self) -> float:
        return 1.0 / self.K_rad_per_nm

    @property
    def omega0_rad_s(self) -> float:
        return 2.0 * math.pi * self.f0_hz

    @property
    def inertia_kg_m2(self) -> float:
        return self.stiffness_nm_per_rad / self.omega0_rad_s**2

    @property
    def damping_nms_per_rad(self) -> float:
        return 2.0 * self.damping * self.omega0_rad_s * self.inertia_kg_m2


def _default_presets() -> dict[str, GuidewirePreset]:
    return {
        # Paper Fig. sysid_beta (beta direction).
        "air": GuidewirePreset(K_rad_per_nm=9.8e5, f0_hz=4.8, damping=0.035, delay_s=0.048),
        "water": GuidewirePreset(K_rad_per_nm=8.3e5, f0_hz=2.9, damping=0.40, delay_s=0.015),
        # In the fluid-filled vascular model (paper Figs. allocation_limit, max_distance): walls
        # stiffen the effective restoring torque (K = water / 19, about the inertia in water,
        # f0 = 13 Hz) and hold a rest deflection beta = 2.3 deg from the centreline.  Chosen
        # against the DEFAULT truth (the field fitted to the measurements) with the controller
        # allocating on the shipped calibration, so that the 437 mm alpha (5 deg) and 549 mm
        # beta (5.5 deg) trials at 0.75 Hz have an active current constraint in part of each
        # cycle (controller's pinv > 45 A in ~12 % of each cycle statically, 4-7 % in the closed-loop
        # trials) while an exact allocation under the truth needs at most 42.1 A of field
        # (42.3 A of current through the gain saturation above 40 A): a current margin of >= 5 %
        # below 45 A at both distances
        # (tests/control/twin/test_vessel_preset.py).
        # Friction and wall (not in the paper, which gives no figure): μ = 0.02 of the restoring
        # torque (the wall's normal load) -- the low end of what is reported for hydrophilic-coated
        # guidewires on silicone in water -- a 1.5x breakaway torque and a ±30 % level that drifts
        # over ~0.5 s; it uses part of the margin above (≈ 2 % of the torque while sliding).
        "vessel": GuidewirePreset(
            K_rad_per_nm=4.4e4, f0_hz=13.0, damping=0.5, delay_s=0.015, rest_alpha_deg=0.0, rest_beta_deg=2.3,
            friction_coefficient=0.02, stiction_ratio=1.5, friction_variation=0.3, friction_correlation_s=0.5,
            wall_contact=True,
        ),
    }


class GuidewireConfig(StrictModel):
    """The tip's mechanical model: which preset is active and the presets by name."""

    preset: str = "water"
    presets: dict[str, GuidewirePreset] = Field(default_factory=_default_presets)

    @model_validator(mode="after")
    def _check_preset(self) -> GuidewireConfig:
        if self.preset not in self.presets:
            raise ValueError(f"preset {self.preset!r} is not among presets {sorted(self.presets)}")
        return self


class AmplifierConfig(StrictModel):
    """Current amplifiers (Elmo Gold Drum HV on 7.5 Ω coils, paper Sec. Electromagnetic Navigation System).

    A closed current loop, −3 dB exactly at ``bandwidth_hz`` for small signals: first order
    (``order: 1``, a PI loop on the coil, equivalent delay 6.5 ms at 24.5 Hz) or second order
    (``order: 2``, natural frequency ``bandwidth_hz``, ``damping_ratio`` 1/√2, 9.2 ms; see
    ``control.twin.amplifier`` for why order 1 is the default), the current's rate of change
    limited by the bus voltage through the coil, ``L di/dt = v − R i``, ``|v| ≤ bus_voltage_v``
    (so the bandwidth drops at large amplitudes), an output current limit and measurement noise.
    Gain saturation of the magnetic field above ``saturation_knee_a`` (see
    ``control.twin.amplifier.effective_current_a``)."""

    bandwidth_hz: float = Field(24.5, gt=0.0, le=1000.0)
    order: Literal[1, 2] = 1
    damping_ratio: float = Field(1.0 / math.sqrt(2.0), gt=0.0, le=5.0)   # order 2 only
    inductance_h: float = Field(0.15, gt=0.0)
    bus_voltage_v: float = Field(400.0, gt=0.0)
    output_limit_a: float = Field(45.0, gt=0.0)
    noise_rms_a: float = Field(0.02, ge=0.0)                 # readback (measurement) noise
    # Error of the DELIVERED current, which the readback does not show (the drive regulates its
    # own, offset, current sensor): white noise per substep and a constant per-coil offset drawn
    # once per seed (N(0, σ)).  The paper gives no figure; defaults of the order of a servo
    # drive's current-sensing error (0.1 % of the 45 A range).
    output_noise_rms_a: float = Field(0.01, ge=0.0, le=5.0)
    output_offset_rms_a: float = Field(0.05, ge=0.0, le=5.0)
    watchdog_ms: float = Field(50.0, gt=0.0)
    watchdog_ramp_a_per_s: float = Field(200.0, gt=0.0)
    saturation_knee_a: float = Field(40.0, gt=0.0)
    saturation_width_a: float = Field(4.5, gt=0.0)
    # Command transport latency (s); None: the remainder of the preset's delay budget below one
    # loop period (control.twin.system.delay_budget).
    command_latency_s: float | None = Field(None, ge=0.0, le=1.0)


class TipTruthConfig(StrictModel):
    """The twin's true tip geometry where it differs from the controller's (``tip:``).

    ``lever_m``: the true lever arm from the centre of rotation C (the pivot on the centreline)
    to the magnet centre; the controller assumes ``tip.lever_m`` (10 mm, r ≈ ℓ n).  Default
    12 mm: the magnet's half-length (4.5 mm) plus the free wire proximal to it; the paper calls ℓ
    a characteristic, configuration-dependent constant and gives no true value.  It sets the
    true force moment and the radius the magnet swings on.  None: the controller's value."""

    lever_m: float | None = Field(0.012, gt=0.0, le=0.05)


class TwinCamerasConfig(StrictModel):
    """The twin's stereo cameras (the calibrations and renderer live in ``cameras:``)."""

    enabled: bool = True
    rate_hz: float | None = Field(None, gt=0.0, le=1000.0)   # None: cameras.rate_hz (100 Hz)
    latency_s: float | None = Field(None, ge=0.0, le=1.0)    # None: cameras.latency_s
    # Render and track in a worker process (control/camera_worker.py); None: in real time yes,
    # in batch no (the in-loop path is the deterministic one).
    worker: bool | None = None


def _default_markers() -> list[tuple[float, float, float]]:
    return [
        (0.03, 0.02, -0.20), (-0.03, 0.025, -0.18), (0.0, -0.035, -0.16), (0.025, -0.01, -0.12), (-0.02, 0.0, -0.14),
    ]


class MocapConfig(StrictModel):
    """Motion-capture markers rigidly attached to the holder (holder frame, m) and their noise."""

    markers_h_m: list[tuple[float, float, float]] = Field(default_factory=_default_markers)
    noise_m: float = Field(1e-4, ge=0.0)

    @field_validator("markers_h_m")
    @classmethod
    def _check_markers(cls, v: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
        m = np.asarray(v, dtype=float)
        if m.shape[0] < 4:
            raise ValueError("need at least 4 markers")
        if np.linalg.matrix_rank(m - m.mean(axis=0), tol=1e-6) < 3:
            raise ValueError("markers must not be coplanar")
        return v


class AdvancerConfig(StrictModel):
    """Motorised advancer: insertion length (mm of wire past the vessel entry) from the speed command."""

    max_speed_mm_s: float = Field(10.0, gt=0.0)
    max_accel_mm_s2: float = Field(50.0, gt=0.0)
    initial_insertion_mm: float = Field(118.0, ge=0.0)


class VesselBranch(StrictModel):
    """One branch of the vessel centreline: a polyline in the holder frame (mm)."""

    name: str
    parent: str | None = None
    points_h_mm: list[tuple[float, float, float]]
    radius_mm: float = Field(2.5, gt=0.0)

    @field_validator("points_h_mm")
    @classmethod
    def _check_points(cls, v: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
        p = np.asarray(v, dtype=float)
        if p.shape[0] < 2:
            raise ValueError("a branch needs at least 2 points")
        if np.any(np.linalg.norm(np.diff(p, axis=0), axis=1) < 1e-6):
            raise ValueError("consecutive branch points must differ")
        return v


def _default_branches() -> list[VesselBranch]:
    # A small ventricle-like tree.  The root runs along e_Hz through the holder origin so that at
    # the initial insertion (118 mm) the pivot is at (0, 0, -12) mm and the magnet (true lever 12 mm)
    # at the holder origin; bifurcations at z = 20 mm and at the end of "left".
    def br(name: str, parent: str | None, pts: list[tuple[float, float, float]], r: float) -> VesselBranch:
        return VesselBranch(name=name, parent=parent, points_h_mm=pts, radius_mm=r)

    return [
        br("root", None, [(0.0, 0.0, -130.0), (0.0, 0.0, 20.0)], 3.0),
        br("left", "root", [(0.0, 0.0, 20.0), (6.0, -3.0, 35.0), (14.0, -6.0, 50.0), (20.0, -8.0, 62.0)], 2.5),
        br("right", "root", [(0.0, 0.0, 20.0), (-6.0, 4.0, 35.0), (-13.0, 9.0, 50.0), (-18.0, 14.0, 62.0)], 2.5),
        br("left_a", "left", [(20.0, -8.0, 62.0), (30.0, -8.0, 70.0), (40.0, -6.0, 75.0)], 2.0),
        br("left_b", "left", [(20.0, -8.0, 62.0), (22.0, -16.0, 75.0), (24.0, -24.0, 85.0)], 2.0),
    ]


class VesselConfig(StrictModel):
    """The vessel phantom: a tree of centreline polylines (holder frame); each child starts at
    its parent's last point."""

    branches: list[VesselBranch] = Field(default_factory=_default_branches)
    tangent_window_mm: float = Field(3.0, gt=0.0)

    @model_validator(mode="after")
    def _check_tree(self) -> VesselConfig:
        names = [b.name for b in self.branches]
        if len(set(names)) != len(names):
            raise ValueError("vessel branch names must be unique")
        roots = [b for b in self.branches if b.parent is None]
        if len(roots) != 1:
            raise ValueError("the vessel needs exactly one root branch (parent: null)")
        by_name = {b.name: b for b in self.branches}
        for b in self.branches:
            if b.parent is None:
                continue
            if b.parent not in by_name:
                raise ValueError(f"branch {b.name!r}: unknown parent {b.parent!r}")
            if not np.allclose(by_name[b.parent].points_h_mm[-1], b.points_h_mm[0], atol=1e-6):
                raise ValueError(f"branch {b.name!r} must start at the last point of {b.parent!r}")
        return self


class TwinConfig(StrictModel):
    """The digital twin (docs/architecture.md §3)."""

    # The twin's true field: independent of magnetics.model_file (the controller's model).  By
    # default the model fitted to the real Navion measurements (emns calibrate, sensor axes),
    # while the controller allocates with the shipped 2020 calibration: the real field differs
    # from the calibration the lab controlled with (A_b by ~13.5 % at 437 mm, ~18 % at 549 mm).
    truth_model_file: Path = Path("navion/Navion_2_fit_dipole3.yaml")
    substep_s: float = Field(0.001, gt=0.0, le=0.005)
    history_s: float = Field(2.0, gt=0.1, le=60.0)
    # The cached per-ampere field at the magnet is re-evaluated when the magnet moved this far.
    field_cache_tol_m: float = Field(5e-4, gt=0.0, le=0.01)
    amplifier: AmplifierConfig = AmplifierConfig()
    tip: TipTruthConfig = TipTruthConfig()
    guidewire: GuidewireConfig = GuidewireConfig()
    cameras: TwinCamerasConfig = TwinCamerasConfig()
    mocap: MocapConfig = MocapConfig()
    advancer: AdvancerConfig = AdvancerConfig()
    vessel: VesselConfig = VesselConfig()
    faults: FaultsConfig = FaultsConfig()
    physiology: PhysiologyConfig = PhysiologyConfig()
