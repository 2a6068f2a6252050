"""The whole system's configuration as validated pydantic models (units in the field names).

``load_config(overlays)`` reads ``config/default.yaml`` and deep-merges each overlay YAML onto
it; validation errors name the offending key path (``ConfigError``).  Relative file paths in
the configuration are resolved against the directory of the default file.
"""

from __future__ import annotations

import copy
from functools import cached_property
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
import yaml
from pydantic import Field, ValidationError, model_validator

from control.controllers.config import ControllersConfig
from control.estimation import EstimatorConfig
from control.fluoroscopy.config import FluoroscopyConfig
from control.frames import RigidTransform
from control.pose_source import pose_loss_floor_ms as pose_loss_floor_for
from control.schema import Rotation3, StrictModel, format_validation_error
from control.sysid.multisine import SysidConfig
from control.tracking.config import CamerasConfig, TrackingConfig
from control.twin.config import TwinConfig

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"





class TransformConfig(StrictModel):
    """``x_to = rotation · x_from + translation_m``."""

    rotation: Rotation3 = Field(default_factory=lambda: np.eye(3).tolist())
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def transform(self) -> RigidTransform:
        return RigidTransform(np.asarray(self.rotation, dtype=float), np.asarray(self.translation_m, dtype=float))


class MagneticsConfig(StrictModel):
    """Field models: the one the controller allocates with (and the twin's truth lives in ``twin``)."""

    model_file: Path = Path("navion/Navion_2_Calibration_24-02-2020.yaml")
    mpem_to_world: TransformConfig = TransformConfig(
        rotation=[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], translation_m=(0.0, 0.0, 0.20)
    )


class CoilsConfig(StrictModel):
    """Coil hardware limits (Navion: 7.5 Ω coils; the paper's amplifiers run 45 A)."""

    n_coils: int = Field(3, ge=1, le=8)
    current_limit_a: float = Field(45.0, gt=0.0, le=60.0)
    resistance_ohm: float = Field(7.5, gt=0.0)
    slew_limit_a_per_s: float = Field(3000.0, gt=0.0)
    # The drive's voltage headroom: L di/dt = v − R i with |v| ≤ bus voltage.  The supervisor never
    # commands a change the amplifier cannot follow (else measured ≠ commanded looks like a fault).
    inductance_h: float = Field(0.15, gt=0.0)
    bus_voltage_v: float = Field(400.0, gt=0.0)
    voltage_headroom: float = Field(0.8, gt=0.0, le=1.0)


class TipConfig(StrictModel):
    """The tip magnet: 0.6 mm × 9 mm tube, 2.47 mm³, b_r = 0.28 T → |m| ≈ 5.5e-4 A m²."""

    m_abs_am2: float = Field(5.5e-4, gt=0.0)
    lever_m: float = Field(0.010, ge=0.0)
    magnet_length_m: float = Field(0.009, gt=0.0)
    magnet_diameter_m: float = Field(0.0006, gt=0.0)


class HolderConfig(StrictModel):
    """Holder frame H in W (registered by motion capture on hardware; nominal here)."""

    world_from_holder: TransformConfig = TransformConfig(
        rotation=[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], translation_m=(0.0, 0.0, 0.437)
    )


class AllocationConfig(StrictModel):
    """Torque allocation (paper Eq. regularized_allocation)."""

    method: Literal["constrained", "pinv", "clip"] = "constrained"
    epsilon: float = Field(1e-6, gt=0.0, lt=1.0)
    # A(p) re-evaluated when the magnet moved this far, first-order in between (control.actuation_cache)
    model_cache_tol_m: float = Field(2.5e-4, ge=0.0, le=0.005)


class LoopConfig(StrictModel):
    """The control loop (``loop:``)."""

    rate_hz: float = Field(100.0, gt=1.0, le=1000.0)
    pose_source: Literal["images", "twin_pose", "fluoroscopy"] = "images"
    backend: Literal["twin"] = "twin"
    reference_period_s: float = Field(4.0 / 3.0, gt=0.0)


class SafetyConfig(StrictModel):
    """Safety limits and watchdog times (docs/architecture.md §6; used by control/safety.py)."""

    deadman_ms: float = Field(250.0, gt=0.0, le=2000.0)
    pose_loss_ms: float = Field(100.0, gt=0.0, le=2000.0)
    fault_ramp_a_per_s: float = Field(900.0, gt=0.0)
    continuous_current_a: float = Field(35.0, gt=0.0)
    thermal_time_constant_s: float = Field(120.0, gt=0.0)
    thermal_derate_start: float = Field(0.85, gt=0.0, lt=1.0)
    overrun_window: int = Field(100, ge=1)
    overrun_fault_count: int = Field(10, ge=1)
    stall_fault_periods: float = Field(5.0, gt=1.0)
    current_tracking_a: float = Field(6.0, gt=0.0)
    current_tracking_ms: float = Field(150.0, gt=0.0)
    arm_delay_s: float = Field(1.0, ge=0.0, le=30.0)


class Config(StrictModel):
    """The whole system."""

    magnetics: MagneticsConfig = MagneticsConfig()
    coils: CoilsConfig = CoilsConfig()
    tip: TipConfig = TipConfig()
    holder: HolderConfig = HolderConfig()
    allocation: AllocationConfig = AllocationConfig()
    loop: LoopConfig = LoopConfig()
    safety: SafetyConfig = SafetyConfig()
    cameras: CamerasConfig = CamerasConfig()
    tracking: TrackingConfig = TrackingConfig()
    fluoroscopy: FluoroscopyConfig = FluoroscopyConfig()
    # The console's own section (``server:``) belongs to the application layer: control only
    # carries it along (so every part reads the same file); server.config.AppConfig validates it.
    server: dict[str, Any] = Field(default_factory=dict)
    sysid: SysidConfig = SysidConfig()
    controllers: ControllersConfig = ControllersConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    twin: TwinConfig = TwinConfig()

    base_dir: Path = CONFIG_DIR

    @model_validator(mode="after")
    def _pose_loss_covers_the_pose_source(self) -> Config:
        if self.loop.pose_source == "fluoroscopy" and self.safety.pose_loss_ms <= self.fluoroscopy.max_pose_age_ms():
            need = self.fluoroscopy.max_pose_age_ms()
            raise ValueError(f"safety.pose_loss_ms ({self.safety.pose_loss_ms:g} ms) must exceed the fluoroscopy "
                             f"pose's own age between frames ({need:.0f} ms = 1/frame_rate_hz + latency_s); "
                             "config/overlays/fluoroscopy.yaml sets both")
        return self

    def resolve(self, path: Path | str) -> Path:
        """A config path relative to the default config directory (absolute paths unchanged)."""
        p = Path(path)
        return p if p.is_absolute() else (self.base_dir / p).resolve()

    @cached_property
    def mpem_to_world(self) -> RigidTransform:
        return self.magnetics.mpem_to_world.transform()

    @cached_property
    def world_from_holder(self) -> RigidTransform:
        return self.holder.world_from_holder.transform()


C = TypeVar("C", bound=Config)


class ConfigError(ValueError):
    """A configuration that does not validate; the message names every offending key."""


def deep_merge(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge: mappings merge key by key, everything else is replaced."""
    out = copy.deepcopy(base)
    for k, v in overlay.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read config {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"config {path}: top level must be a mapping")
    return data



def config_from_dict(data: dict[str, Any], model: type[C] = Config) -> C:  # type: ignore[assignment]
    """``data`` validated as ``model`` (Config or an application's extension of it)."""
    data = dict(data)
    data.setdefault("base_dir", str(CONFIG_DIR))
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError("invalid configuration: " + format_validation_error(exc)) from exc


def load_config_dict(overlays: list[Path | str] | None = None, extra: dict[str, Any] | None = None) -> dict:
    """The merged raw configuration mapping (default ← overlays ← extra)."""
    data = _read_yaml(DEFAULT_CONFIG)
    for ov in overlays or []:
        data = deep_merge(data, _read_yaml(Path(ov)))
    if extra:
        data = deep_merge(data, extra)
    return data


def load_config(overlays: list[Path | str] | None = None, extra: dict[str, Any] | None = None,
                model: type[C] = Config) -> C:  # type: ignore[assignment]
    """Default configuration with each overlay YAML (then ``extra``) deep-merged onto it."""
    return config_from_dict(load_config_dict(overlays, extra), model)


def pose_loss_floor_ms(data: dict) -> float:
    """The pose-loss limit (ms, rounded up) that tolerates one missed frame of a configuration's
    pose source (``data``: a config dict): two frame periods plus the delivery latency; 0 for the
    twin's ideal pose, which comes every period."""
    source = (data.get("loop") or {}).get("pose_source", LoopConfig().pose_source)
    if source == "fluoroscopy":
        return FluoroscopyConfig(**(data.get("fluoroscopy") or {})).pose_loss_floor_ms()
    if source == "images":
        cams = CamerasConfig(**(data.get("cameras") or {}))
        return pose_loss_floor_for(cams.rate_hz, cams.latency_s)
    return 0.0
