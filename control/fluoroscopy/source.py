"""``pose_source: fluoroscopy``: the tip pose from two simulated X-ray views of the twin.

Exposures fall on the frame grid ``k / frame_rate_hz`` (7.5 or 15 frames/s); exposure k shows
the twin's TRUE state at ``k / rate`` and its pose is delivered ``latency_s`` later, with its
capture time, to the delay-aware Kalman filter.  Each exposure renders both views in a region of
interest around the last reconstructed tip (the whole detector when there is none), segments the
magnet, reconstructs it in the C-arm frame and maps it to W with the registration that the
fiducial beads gave at start-up (``BiplaneCArm``).  The C-arm's true placement differs from its
nominal one by ``carm_placement_error_*``; only the registration knows it.

Where the exposure is computed (about 20 ms of CPU per biplane exposure):
- ``FluoroscopyPoseSource``: in the period that delivers the pose, from the twin's history (batch
  runs on the simulated clock: deterministic, and a period may take as long as it needs);
- ``WorkerFluoroscopyPoseSource`` (the live loop, ``fluoroscopy.worker``): in the exposure worker
  process (``control.camera_worker``, docs/architecture.md §5), fed the twin's true state at the
  exposure time after the write before it; the loop takes the answer at ``capture + latency_s``
  (the same capture times and latency as in batch) and never renders.
Both keep the newest delivered exposure (images, ROIs, fit) for the console's display
(``control/fluoroscopy/display.py``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.camera_worker import ExposureWorker, WorkerPoseSource, parent_rt_priority
from control.fluoroscopy.config import FluoroscopyConfig
from control.fluoroscopy.geometry import biplane, perturbed_placement
from control.fluoroscopy.packing import PackedImage, pack_image
from control.fluoroscopy.reconstruct import FluoroPose, Registration, reconstruct, register_from_exposure
from control.fluoroscopy.render import SUPERSAMPLE, Roi, Scene, render, roi_around
from control.frames import RigidTransform
from control.pose_source import PoseMeasurement, PoseSource

_E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Exposure:
    """One biplane exposure, kept for a display (``control/fluoroscopy/display.py``): both views'
    log-attenuation images of their ROIs and what the reconstruction found in them."""

    index: int
    """Exposures since the source started (1, 2, …)."""
    t_capture_s: float
    """Backend-clock time the exposure shows (s)."""
    images: tuple[np.ndarray, np.ndarray] | tuple[PackedImage, PackedImage]
    """Both views' log-attenuation images; packed to 16 bits when they come from the worker
    (``control.fluoroscopy.packing``: only the display reads them, ``as_image`` unpacks)."""
    rois: tuple[Roi, Roi]
    fit: FluoroPose
    compute_s: float = 0.0
    """CPU wall time of rendering and reconstruction (s)."""


class BiplaneCArm:
    """The imaging chain: the two views, the C-arm's true (perturbed) placement, the bead
    registration, and the ROI that follows the last reconstructed tip.  Seeded: the same seed
    gives the same placement, registration and exposure noise wherever it runs."""

    def __init__(self, cfg: FluoroscopyConfig, magnet_length_m: float, seed: int = 0) -> None:
        self.cfg = cfg
        self.magnet_length_m = magnet_length_m
        self.cams = biplane(cfg)
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 19]))
        self.true_world_from_carm = perturbed_placement(cfg, self._rng)
        self.registration: Registration = register_from_exposure(cfg, self.cams, self.true_world_from_carm, self._rng)
        self._last_p_c: np.ndarray | None = None
        self._count = 0

    def expose(self, scene: Scene, forward_w: np.ndarray, t_capture_s: float) -> Exposure:
        """Render both views of ``scene`` (W) and reconstruct the magnet (``forward_w``: the
        holder's forward axis, which end is the tip)."""
        w0 = time.perf_counter()
        if self._last_p_c is not None:
            rois = tuple(roi_around(cam, self._last_p_c, self.cfg.roi_px) for cam in self.cams)
        else:
            rois = tuple(Roi(0, 0, cam.width) for cam in self.cams)
        ss = SUPERSAMPLE if self._last_p_c is not None else 1   # the whole-detector search is coarser
        images = tuple(render(self.cfg, cam, self.true_world_from_carm, scene, roi, self._rng, ss)
                       for cam, roi in zip(self.cams, rois, strict=True))
        reg = self.registration
        fp = reconstruct(self.cams, images, rois, reg, self.cfg.magnet_threshold, self.magnet_length_m, forward_w)
        # search the whole detector after a failure
        self._last_p_c = reg.world_from_carm.inverse().apply(fp.p_w_m) if fp.valid else None
        self._count += 1
        return Exposure(self._count, t_capture_s, images, rois, fp, time.perf_counter() - w0)


def twin_scene(cfg: FluoroscopyConfig, twin: Any, t_s: float, magnet_length_m: float,
               magnet_diameter_m: float) -> Scene:
    """What the X-rays see at ``t_s`` (W): the twin's true magnet and the wire back to the holder."""
    p_h, n_h = twin.true_tip_pose_holder(t_s)
    t = twin.world_from_holder
    p_w, n_w = t.apply(p_h), t.apply_vector(n_h)
    back = p_w - 0.5 * magnet_length_m * n_w
    pivot = t.apply(twin.pivot_h())
    wire = [back, pivot]
    if cfg.wire_length_m > np.linalg.norm(back - pivot):
        d = pivot - back
        wire.append(pivot + d / max(np.linalg.norm(d), 1e-9) * (cfg.wire_length_m - np.linalg.norm(d)))
    return Scene(p_w, n_w, magnet_length_m, magnet_diameter_m, np.array(wire), np.zeros((0, 3)))


def exposure_pose(ex: Exposure, world_from_holder: RigidTransform) -> PoseMeasurement:
    """An exposure's reconstruction as the loop's measurement (W), stamped with its capture time."""
    fp = ex.fit
    if not fp.valid:
        return PoseMeasurement(np.zeros(3), _E_Z.copy(), ex.t_capture_s, False, fp.reason, fp.reprojection_px,
                               world_from_holder)
    return PoseMeasurement(fp.p_w_m, fp.n_w, ex.t_capture_s, True, "", fp.reprojection_px, world_from_holder)


class FluoroscopyPoseSource(PoseSource):
    """Biplane fluoroscopy of the digital twin, exposed in the period that delivers it (batch)."""

    def __init__(self, cfg: FluoroscopyConfig, twin, magnet_length_m: float, magnet_diameter_m: float,
                 seed: int = 0) -> None:
        self.cfg = cfg
        self.twin = twin
        self.rate_hz = float(cfg.frame_rate_hz)
        self.magnet_length_m = magnet_length_m
        self.magnet_diameter_m = magnet_diameter_m
        self.carm = BiplaneCArm(cfg, magnet_length_m, seed)
        self.cams = self.carm.cams
        self.true_world_from_carm = self.carm.true_world_from_carm
        self.registration: Registration = self.carm.registration
        self._last_index: int | None = None
        self.last_exposure: Exposure | None = None
        """Replaced whole once per exposure (a reader in another thread sees one exposure or the next)."""

    def world_from_holder(self) -> RigidTransform:
        return self.twin.world_from_holder

    def scene_at(self, t_s: float) -> Scene:
        return twin_scene(self.cfg, self.twin, t_s, self.magnet_length_m, self.magnet_diameter_m)

    def expose(self, t_capture_s: float) -> PoseMeasurement:
        """Render both views at ``t_capture_s``, reconstruct, and map to W."""
        t_wh = self.twin.world_from_holder
        self.last_exposure = self.carm.expose(self.scene_at(t_capture_s), t_wh.rotation[:, 2], t_capture_s)
        return exposure_pose(self.last_exposure, t_wh)

    def poll(self, t_s: float) -> PoseMeasurement | None:
        self.twin.sync(t_s)
        faults = getattr(self.twin, "faults", None)
        if faults is not None and faults.camera_dropout:
            return None
        k = math.floor((t_s - self.cfg.latency_s) * self.rate_hz + 1e-6)
        if k < 0 or k == self._last_index:
            return None
        self._last_index = k
        try:
            return self.expose(k / self.rate_hz)
        except ValueError:                                          # older than the twin's history
            return None


@dataclass(frozen=True)
class BiplaneSetup:
    """What the exposure worker builds its C-arm from (picklable)."""

    cfg: FluoroscopyConfig
    magnet_length_m: float
    seed: int
    rt_priority: int | None     # SCHED_FIFO priority for the worker; None: normal scheduling

    def build(self) -> _BiplaneJob:
        return _BiplaneJob(BiplaneCArm(self.cfg, self.magnet_length_m, self.seed))


@dataclass(frozen=True)
class BiplaneShot:
    """One exposure request: frame index, capture time (s), the TRUE scene then (W), the
    holder's forward axis (W)."""

    k: int
    t_capture_s: float
    scene: Scene
    forward_w: np.ndarray


class _BiplaneJob:
    """The worker's C-arm: answers each shot with its exposure."""

    def __init__(self, carm: BiplaneCArm) -> None:
        self.carm = carm

    def info(self) -> tuple[Registration, RigidTransform]:
        """The bead registration and (for the twin's oracles) the true placement."""
        return self.carm.registration, self.carm.true_world_from_carm

    def answer(self, shot: BiplaneShot) -> Exposure:
        """The exposure, its images packed for the pipe (a quarter of float64's bytes)."""
        ex = self.carm.expose(shot.scene, shot.forward_w, shot.t_capture_s)
        return dataclasses.replace(ex, images=(pack_image(ex.images[0]), pack_image(ex.images[1])))


class WorkerFluoroscopyPoseSource(WorkerPoseSource):
    """Biplane fluoroscopy with the C-arm in the exposure worker (the live loop); see the module
    docstring.  The loop only builds each shot's scene and takes the answer when it is due."""

    pose_worker = "fluoroscopy"

    def __init__(self, cfg: FluoroscopyConfig, twin: Any, magnet_length_m: float, magnet_diameter_m: float,
                 worker: ExposureWorker) -> None:
        super().__init__(twin, worker, cfg.frame_rate_hz, cfg.latency_s, 0.0)
        self.cfg = cfg
        self.magnet_length_m = magnet_length_m
        self.magnet_diameter_m = magnet_diameter_m
        self.cams = biplane(cfg)
        self.registration, self.true_world_from_carm = worker.info
        self.last_exposure: Exposure | None = None
        """The newest delivered exposure, replaced whole (as ``FluoroscopyPoseSource``'s)."""

    def world_from_holder(self) -> RigidTransform:
        return self.twin.world_from_holder

    def request(self, k: int, t_capture_s: float) -> BiplaneShot:
        t = max(t_capture_s, 0.0)
        scene = twin_scene(self.cfg, self.twin, t, self.magnet_length_m, self.magnet_diameter_m)
        return BiplaneShot(k, t_capture_s, scene, self.twin.world_from_holder.rotation[:, 2].copy())

    def measurement(self, answer: Exposure) -> PoseMeasurement:
        self.last_exposure = answer
        return exposure_pose(answer, self.twin.world_from_holder)

    def stats(self) -> dict[str, Any]:
        """The worker's counters and the newest exposure's compute time in the worker (ms)."""
        ex = self.last_exposure
        return {**super().stats(), "exposure_ms": round(ex.compute_s * 1e3, 3) if ex is not None else None}


def worker_fluoroscopy_source(cfg: FluoroscopyConfig, twin: Any, magnet_length_m: float, magnet_diameter_m: float,
                              seed: int = 0) -> WorkerFluoroscopyPoseSource:
    """The C-arm in an exposure worker process (waits for it to start: start-up, not a period)."""
    worker = ExposureWorker(BiplaneSetup(cfg, magnet_length_m, seed, parent_rt_priority()))
    return WorkerFluoroscopyPoseSource(cfg, twin, magnet_length_m, magnet_diameter_m, worker)


FLUOROSCOPY_SOURCES = (FluoroscopyPoseSource, WorkerFluoroscopyPoseSource)
"""The pose sources whose newest exposure a display can show."""

__all__ = ["FLUOROSCOPY_SOURCES", "BiplaneCArm", "Exposure", "FluoroscopyPoseSource", "WorkerFluoroscopyPoseSource",
           "exposure_pose", "twin_scene", "worker_fluoroscopy_source"]
