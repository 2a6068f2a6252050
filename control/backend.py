"""The backend the runtime drives: clock, coil and advancer drivers, a pose source, and (for the
digital twin) the truth.  ``build_backend`` is the factory from the configuration
(docs/architecture.md §5): it builds the twin's physics (``control.twin.system``) and then its
devices through the driver registry (``control.twin.devices``)."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control.config import Config
from control.devices import Advancer, Clock, CoilDriver
from control.pose_source import PoseSource


@dataclass
class Backend:
    """What the runtime drives: clock, devices, a pose source and (for the twin) the truth."""

    clock: Clock
    coils: CoilDriver
    advancer: Advancer
    pose: PoseSource
    twin: Any = None
    closers: list = field(default_factory=list)

    def close(self) -> None:
        for c in [self.pose, self.coils, self.advancer, *self.closers]:
            with contextlib.suppress(Exception):
                c.close()



def build_backend(cfg: Config, *, seed: int = 0, realtime: bool, preset: str | None = None) -> Backend:
    """The configured backend (the digital twin by default) with its clock and pose source."""
    if cfg.loop.backend != "twin":
        raise ValueError(f"unknown backend {cfg.loop.backend!r}")
    from control.devices import make_device
    from control.twin.clock import MonotonicClock, SimClock
    from control.twin.system import TwinSystem

    clock = MonotonicClock() if realtime else SimClock()
    use_images = cfg.loop.pose_source == "images"
    twin = TwinSystem(cfg, seed=seed, preset=preset, clock=clock)
    coils = make_device("coils", "twin", twin=twin)
    advancer = make_device("advancer", "twin", twin=twin)
    for d in (coils, advancer):
        st = d.connect()
        if not st.ok:
            raise RuntimeError(f"device failed to connect: {st.message}")
    if use_images:
        import cv2

        from control.tracking.registration import HolderRegistration

        # OpenCV on one thread: the areas of interest are ~200 × 100 px, where a thread pool costs
        # more than it saves (and the loop process is single-threaded for its scheduling anyway).
        cv2.setNumThreads(1)
        mocap = make_device("mocap", "twin", twin=twin)
        mocap.connect()
        registration = HolderRegistration(np.asarray(cfg.twin.mocap.markers_h_m, dtype=float))
        in_worker = cfg.twin.cameras.worker
        if realtime if in_worker is None else in_worker:
            # real time: render and track in their own process, like hardware (docs/architecture.md §5)
            from control.camera_worker import worker_pose_source

            pose: PoseSource = worker_pose_source(cfg, twin, registration, mocap)
        else:
            from control.pose_source import ImagePoseSource
            from control.tracking.camera_model import StereoCalibration
            from control.tracking.tracker import StereoTracker

            cams = make_device("cameras", "twin", twin=twin)
            cams.connect()
            tracker = StereoTracker(StereoCalibration.from_config(cfg.cameras), cfg.tracking)
            pose = ImagePoseSource(cams, tracker, registration, mocap)
        closers = [mocap]
    elif cfg.loop.pose_source == "fluoroscopy":
        fl, tip = cfg.fluoroscopy, cfg.tip
        if realtime if fl.worker is None else fl.worker:
            # real time: render and reconstruct in the exposure worker process (docs/architecture.md §5)
            from control.fluoroscopy.source import worker_fluoroscopy_source

            pose = worker_fluoroscopy_source(fl, twin, tip.magnet_length_m, tip.magnet_diameter_m, seed=seed)
        else:
            from control.fluoroscopy.source import FluoroscopyPoseSource

            pose = FluoroscopyPoseSource(fl, twin, tip.magnet_length_m, tip.magnet_diameter_m, seed=seed)
        closers = []
    else:
        from control.twin.pose_sensor import TwinPoseSensor

        pose = TwinPoseSensor(twin, seed=seed)
        closers = []
    return Backend(clock=clock, coils=coils, advancer=advancer, pose=pose, twin=twin, closers=closers)


__all__ = ["Backend", "build_backend"]
