"""Device interfaces (coil drivers, stereo cameras, motion capture, advancer) and their factory.

Modelled on ros2_control's hardware interfaces and LeRobot's device registry: every driver
has ``connect()``/``close()``, reports a typed status (OK / ERROR / DEACTIVATE), and returns
what it actually applied (after its own clamping).  Drivers are selected by ``type`` name from
the configuration; the digital twin registers its drivers like any other, vendor SDKs are
imported lazily inside their driver modules.  The supervisor in the runtime alone decides what
a fault does.  Units: A, m, mm/s, seconds on the backend clock.
"""

from __future__ import annotations

import enum
import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class Status(enum.Enum):
    OK = "ok"
    ERROR = "error"
    DEACTIVATE = "deactivate"


@dataclass(frozen=True)
class DeviceStatus:
    status: Status = Status.OK
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is Status.OK


class Clock(ABC):
    """Time base shared by the runtime and the devices (seconds, monotonic)."""

    @abstractmethod
    def now(self) -> float: ...

    @abstractmethod
    def sleep_until(self, t_s: float) -> None:
        """Real time: sleep; batch: advance simulated time to ``t_s`` (never backwards)."""


class Device(ABC):
    """Lifecycle shared by all devices."""

    @abstractmethod
    def connect(self) -> DeviceStatus: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def status(self) -> DeviceStatus: ...


@dataclass(frozen=True)
class CoilWrite:
    """What a coil driver actually applied: the (clamped) commanded currents."""

    applied_a: np.ndarray
    status: DeviceStatus


@dataclass(frozen=True)
class CoilReadout:
    """Measured coil currents (A) at time ``t_s``; ``faults`` per coil (empty string = none)."""

    measured_a: np.ndarray
    t_s: float
    status: DeviceStatus
    coil_faults: tuple[str, ...] = ()


class CoilDriver(Device):
    """Current amplifiers of the coils."""

    n_coils: int

    @abstractmethod
    def write(self, currents_a: np.ndarray, t_s: float) -> CoilWrite: ...

    @abstractmethod
    def read(self, t_s: float) -> CoilReadout: ...


@dataclass(frozen=True)
class StereoFrame:
    """A synchronously triggered image pair (8-bit grey) and its capture time.  Each image is the
    full frame or an area of interest whose top-left pixel is ``origin_*_px`` = (x, y) of the
    full frame (cameras read out a window when asked, ``StereoCamera.set_windows``)."""

    left: np.ndarray
    right: np.ndarray
    t_capture_s: float
    index: int
    origin_left_px: tuple[int, int] = (0, 0)
    origin_right_px: tuple[int, int] = (0, 0)


class StereoCamera(Device):
    """Two synchronously triggered cameras.  ``grab`` returns the newest pair not yet
    returned whose capture has been delivered by ``t_s`` (None if there is none)."""

    rate_hz: float

    @abstractmethod
    def grab(self, t_s: float) -> StereoFrame | None: ...

    def set_windows(self, windows: tuple[tuple[int, int, int, int] | None, tuple[int, int, int, int] | None]
                    | None) -> None:
        """Read out only these areas of interest (x, y, w, h per view; None = full frame) from the
        next capture on; the tracker asks for a window around its predicted tip.  Optional:
        a camera without areas of interest ignores it and keeps delivering full frames."""
        return None

    @abstractmethod
    def background(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Reference (empty) frames for background subtraction, if the source has them."""


@dataclass(frozen=True)
class MarkerReading:
    """Motion-capture marker positions in W (K, 3) m, the same order as the holder model."""

    markers_w_m: np.ndarray
    t_s: float
    status: DeviceStatus


class MotionCapture(Device):
    @abstractmethod
    def read(self, t_s: float) -> MarkerReading: ...


@dataclass(frozen=True)
class AdvancerReadout:
    insertion_mm: float
    speed_mm_s: float
    t_s: float
    status: DeviceStatus


class Advancer(Device):
    """Motorized guidewire advancer (axial insertion/retraction)."""

    @abstractmethod
    def write(self, speed_mm_s: float, t_s: float) -> float:
        """Command a speed; returns the speed actually applied (after limits)."""

    @abstractmethod
    def read(self, t_s: float) -> AdvancerReadout: ...


# --- registry --------------------------------------------------------------------------------

DeviceFactory = Callable[..., Device]


@dataclass
class _Registry:
    factories: dict[tuple[str, str], DeviceFactory] = field(default_factory=dict)
    # Modules that register drivers when imported, by (kind, type); imported lazily on demand.
    lazy: dict[tuple[str, str], str] = field(default_factory=dict)


REGISTRY = _Registry()

KINDS = ("coils", "cameras", "mocap", "advancer")


def register_driver(kind: str, type_name: str) -> Callable[[DeviceFactory], DeviceFactory]:
    """Class/function decorator: register a driver factory under (kind, type name)."""
    if kind not in KINDS:
        raise ValueError(f"unknown device kind {kind!r}; expected one of {KINDS}")

    def deco(factory: DeviceFactory) -> DeviceFactory:
        REGISTRY.factories[(kind, type_name)] = factory
        return factory

    return deco


def register_lazy(kind: str, type_name: str, module: str) -> None:
    """Declare that importing ``module`` registers the driver (kind, type name)."""
    REGISTRY.lazy[(kind, type_name)] = module


def make_device(kind: str, type_name: str, **kwargs: Any) -> Device:
    """Instantiate the driver registered under (kind, type name)."""
    key = (kind, type_name)
    if key not in REGISTRY.factories and key in REGISTRY.lazy:
        importlib.import_module(REGISTRY.lazy[key])
    if key not in REGISTRY.factories:
        known = sorted(t for k, t in {**REGISTRY.factories, **REGISTRY.lazy} if k == kind)
        raise ValueError(f"no {kind} driver of type {type_name!r}; known: {known}")
    return REGISTRY.factories[key](**kwargs)


# Drivers that register themselves when their module is imported (vendor SDKs stay lazy).
for _kind in KINDS:
    register_lazy(_kind, "twin", "control.twin.devices")
register_lazy("cameras", "opencv", "control.tracking.drivers")
register_lazy("cameras", "basler", "control.tracking.drivers")
