"""The twin's devices: coil drivers, motion capture, advancer and the camera wrapper.

Each device calls ``TwinSystem.sync(t_s)`` with the backend clock's time on every read/write and
is registered once as type ``"twin"``: ``make_device(kind, "twin", twin=system)`` builds the
system's device of that kind on first use and returns the same one after (the backend factory,
``control.backend``, builds the devices; the physics, ``control.twin.system``, imports nothing
from here).  Fault knobs (``system.faults``) act on the next call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from control.devices import (
    Advancer,
    AdvancerReadout,
    CoilDriver,
    CoilReadout,
    CoilWrite,
    Device,
    DeviceStatus,
    MarkerReading,
    MotionCapture,
    Status,
    StereoCamera,
    StereoFrame,
    register_driver,
)

if TYPE_CHECKING:
    from control.twin.system import TwinSystem

_OK = DeviceStatus()


class TwinCoilDriver(CoilDriver):
    """The amplifiers: ``write`` clamps to ±current limit and returns what it accepted;
    ``read`` returns measured currents (true + noise) and per-coil faults.

    Faults: ``amplifier_fault_coil`` (that coil reports "amplifier fault", its output decays to
    0 with the coil's L/R), ``stuck_coil`` (the current stays frozen, silently),
    ``command_loss`` (writes are dropped before the amplifiers; after ``watchdog_ms`` the
    firmware watchdog ramps the setpoints to 0 and reports "watchdog"), ``loop_stall_s`` (one
    shot: the write blocks that long — real time: sleeps; batch: advances the SimClock — and
    the command reaches the amplifiers that much later)."""

    def __init__(self, twin: TwinSystem) -> None:
        self._twin = twin
        self.n_coils = twin.n_coils
        self.limit_a = twin.current_limit_a

    def connect(self) -> DeviceStatus:
        return self.status()

    def close(self) -> None:
        pass

    def _faults(self) -> tuple[str, ...]:
        f = self._twin.faults.amplifier_fault_coil
        wd = self._twin.watchdog_tripped()
        if f is None and not wd:
            return ("",) * self.n_coils
        out = []
        for c in range(self.n_coils):
            if f is not None and c == int(f):
                out.append("amplifier fault")
            elif wd:
                out.append("watchdog")
            else:
                out.append("")
        return tuple(out)

    def status(self) -> DeviceStatus:
        return self._status(self._faults())

    @staticmethod
    def _status(faults: tuple[str, ...]) -> DeviceStatus:
        if not any(faults):
            return _OK
        return DeviceStatus(Status.ERROR, "; ".join(f"coil {c}: {m}" for c, m in enumerate(faults) if m))

    def write(self, currents_a: np.ndarray, t_s: float) -> CoilWrite:
        i = np.asarray(currents_a, dtype=float)
        if i.shape != (self.n_coils,):
            raise ValueError(f"coil currents must have shape ({self.n_coils},), got {i.shape}")
        if not np.all(np.isfinite(i)):
            raise ValueError("coil currents must be finite")
        twin = self._twin
        twin.sync(t_s)
        stall = float(twin.faults.loop_stall_s)
        if stall > 0.0:
            twin.faults.loop_stall_s = 0.0
            twin.stall(stall)
            t_s = t_s + stall
            twin.sync(t_s)
        applied = np.clip(i, -self.limit_a, self.limit_a)
        if not twin.faults.command_loss:
            twin.command_currents(applied, t_s)
        return CoilWrite(applied, self.status())

    def read(self, t_s: float) -> CoilReadout:
        twin = self._twin
        twin.sync(t_s)
        noise = twin.cfg.twin.amplifier.noise_rms_a
        measured = twin.true_currents_a() + noise * twin._rng_coils.standard_normal(self.n_coils)
        faults = self._faults()
        return CoilReadout(measured, t_s, self._status(faults), faults)


class _AlwaysConnected:
    """Lifecycle of a twin device with no failure modes of its own: always connected and OK."""

    def connect(self) -> DeviceStatus:
        return _OK

    def close(self) -> None:
        pass

    def status(self) -> DeviceStatus:
        return _OK


class TwinMotionCapture(_AlwaysConnected, MotionCapture):
    """Holder markers (``twin.mocap.markers_h_m``) reported in W with isotropic Gaussian noise."""

    def __init__(self, twin: TwinSystem, markers_h_m: np.ndarray, noise_m: float) -> None:
        self._twin = twin
        self.markers_h_m = np.asarray(markers_h_m, dtype=float)
        self.noise_m = float(noise_m)

    def read(self, t_s: float) -> MarkerReading:
        twin = self._twin
        twin.sync(t_s)
        m = twin.world_from_holder.apply(self.markers_h_m)
        m = m + self.noise_m * twin._rng_mocap.standard_normal(m.shape)
        return MarkerReading(m, t_s, _OK)


class TwinAdvancer(_AlwaysConnected, Advancer):
    """Motor speed (mm/s, clamped to ±max) → acceleration-limited speed → insertion length."""

    def __init__(self, twin: TwinSystem, max_speed_mm_s: float, max_accel_mm_s2: float) -> None:
        self._twin = twin
        self.max_speed_mm_s = float(max_speed_mm_s)
        self.max_accel_mm_s2 = float(max_accel_mm_s2)

    def write(self, speed_mm_s: float, t_s: float) -> float:
        v = float(speed_mm_s)
        if not np.isfinite(v):
            raise ValueError("advancer speed must be finite")
        self._twin.sync(t_s)
        applied = min(max(v, -self.max_speed_mm_s), self.max_speed_mm_s)
        self._twin.set_advancer_speed(applied * 1e-3)
        return applied

    def read(self, t_s: float) -> AdvancerReadout:
        self._twin.sync(t_s)
        return AdvancerReadout(self._twin.insertion_mm, self._twin.advancer_speed_mm_s, t_s, _OK)


class TwinCameraDevice(StereoCamera):
    """The rendered stereo pair (``control.twin.cameras.TwinStereoCamera``), synced to the twin
    before every grab so that the pose source covers the capture times."""

    def __init__(self, twin: TwinSystem, inner: Any) -> None:
        self._twin = twin
        self.inner = inner
        self.rate_hz = float(getattr(inner, "rate_hz", twin.camera_rate_hz))

    def connect(self) -> DeviceStatus:
        return self.inner.connect() if hasattr(self.inner, "connect") else _OK

    def close(self) -> None:
        if hasattr(self.inner, "close"):
            self.inner.close()

    def status(self) -> DeviceStatus:
        return self.inner.status() if hasattr(self.inner, "status") else _OK

    def grab(self, t_s: float) -> StereoFrame | None:
        self._twin.sync(t_s)
        return self.inner.grab(t_s)

    def set_windows(self, windows: Any) -> None:
        self.inner.set_windows(windows)

    def background(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.inner.background()


def _need(twin: TwinSystem | None, kind: str) -> TwinSystem:
    if twin is None:
        raise ValueError(f"the twin {kind} driver needs twin=<TwinSystem>")
    return twin


def _one_per_twin(kind: str, build: Callable[[TwinSystem], Device]) -> Callable[..., Device]:
    """A factory returning the twin's single device of ``kind`` (built on first use)."""

    def factory(twin: TwinSystem | None = None, **_: Any) -> Device:
        t = _need(twin, kind)
        dev = t._devices.get(kind)
        if dev is None:
            dev = t._devices[kind] = build(t)
        return dev

    return factory


def camera_render_config(twin: TwinSystem) -> Any:
    """The twin's render settings, refraction resolved: the wire is in water (refraction at the
    phantom's wall) in every preset except air."""
    from control.twin.cameras import resolve_render

    return resolve_render(twin.cfg.cameras.render, in_water=twin.preset_name != "air")


def _build_cameras(twin: TwinSystem) -> Device:
    from control.twin.cameras import TwinStereoCamera

    cfg = twin.cfg.cameras
    inner = TwinStereoCamera(cfg, camera_render_config(twin), twin.true_tip_pose_holder, twin.faults, twin.camera_seed,
                             twin.camera_rate_hz, twin.delays.camera_latency_s, twin.camera_phase_s)
    return TwinCameraDevice(twin, inner)


def _cameras(twin: TwinSystem | None = None, **kwargs: Any) -> Device:
    if twin is None:  # stand-alone camera (control.twin.cameras's own signature)
        from control.twin.cameras import TwinStereoCamera

        return TwinStereoCamera(**kwargs)
    return _one_per_twin("cameras", _build_cameras)(twin)


# Registered once, when the registry first imports this module (control.devices.register_lazy).
register_driver("coils", "twin")(_one_per_twin("coils", TwinCoilDriver))
register_driver("advancer", "twin")(_one_per_twin("advancer", lambda t: TwinAdvancer(
    t, t.cfg.twin.advancer.max_speed_mm_s, t.cfg.twin.advancer.max_accel_mm_s2)))
register_driver("mocap", "twin")(_one_per_twin("mocap", lambda t: TwinMotionCapture(
    t, np.asarray(t.cfg.twin.mocap.markers_h_m, dtype=float), t.cfg.twin.mocap.noise_m)))
register_driver("cameras", "twin")(_cameras)
