"""Real stereo camera drivers (``cameras.type``): ``opencv`` (two ``cv2.VideoCapture`` sources —
device indices, video files or image sequences such as ``left_%05d.png`` — with recorded empty
frames as the background reference, so recorded stereo video can be tracked offline) and
``basler`` (two Basler cameras through pypylon, imported lazily).

pypylon is not a required dependency: ``pip install pypylon`` into the venv.  It has been
exercised here (pypylon 26.10) with pylon's camera emulation (``PYLON_CAMEMU=2``: two emulated
cameras serving test patterns or image files); it has not been run against physical acA1440
cameras.  Hardware triggering of the pair is configured in the cameras (pylon Viewer / user
set), not here: this driver grabs the newest image of each.
Times on the backend clock (s); a live frame's capture time is the grab time minus
``latency_s``.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import cv2
import numpy as np

from control.devices import DeviceStatus, Status, StereoCamera, StereoFrame, register_driver
from control.tracking.config import CamerasConfig


def read_grey(path: Path | str) -> np.ndarray:
    """An image file as 8-bit grey (H, W); a clear error if unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return to_grey(img)


def to_grey(img: np.ndarray) -> np.ndarray:
    """8-bit grey from grey, BGR or BGRA (16-bit images are scaled down)."""
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise ValueError(f"unsupported image type {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(img, code)
    return np.ascontiguousarray(img)


def _source(spec: int | str) -> int | str:
    if isinstance(spec, int):
        return spec
    return int(spec) if spec.strip().isdigit() else spec


@register_driver("cameras", "opencv")
class OpenCVStereoCamera(StereoCamera):
    """Two ``cv2.VideoCapture`` sources read in lock step.

    File / image-sequence sources: frame k has capture time ``k / rate_hz``; ``read_next()`` returns
    the frames in order (offline tracking), ``grab(t)`` the newest with capture time ≤ t − latency.
    Device sources: ``grab(t)`` reads one pair, captured at ``t − latency_s``."""

    def __init__(self, cameras_cfg: CamerasConfig, left: int | str | None = None, right: int | str | None = None,
                 background_left: Path | str | None = None, background_right: Path | str | None = None,
                 rate_hz: float | None = None, latency_s: float | None = None,
                 base_dir: Path | str | None = None) -> None:
        o = cameras_cfg.opencv
        self.cameras_cfg = cameras_cfg
        self.rate_hz = float(rate_hz if rate_hz is not None else cameras_cfg.rate_hz)
        self.latency_s = float(latency_s if latency_s is not None else cameras_cfg.latency_s)
        base = Path(base_dir) if base_dir is not None else Path.cwd()
        self._specs = (_source(left if left is not None else o.left), _source(right if right is not None else o.right))
        self._is_file = tuple(isinstance(s, str) for s in self._specs)
        bl = background_left if background_left is not None else o.background_left
        br = background_right if background_right is not None else o.background_right

        def res(p: Path | str | None) -> Path | None:
            if p is None:
                return None
            q = Path(p)
            return q if q.is_absolute() else base / q

        self._bg_paths = (res(bl), res(br))
        self._caps: list[cv2.VideoCapture] = []
        self._k = -1
        self._status = DeviceStatus(Status.DEACTIVATE, "not connected")
        self._bg: tuple[np.ndarray, np.ndarray] | None = None

    def connect(self) -> DeviceStatus:
        caps = []
        for name, spec in zip(("left", "right"), self._specs, strict=True):
            cap = cv2.VideoCapture(spec)
            if not cap.isOpened():
                for c in caps:
                    c.release()
                self._status = DeviceStatus(Status.ERROR, f"cannot open {name} source {spec!r}")
                return self._status
            caps.append(cap)
        self._caps = caps
        if all(p is not None for p in self._bg_paths):
            bl, br = (read_grey(p) for p in self._bg_paths)  # type: ignore[arg-type]
            self._bg = (bl, br)
        self._status = DeviceStatus()
        return self._status

    def close(self) -> None:
        for c in self._caps:
            c.release()
        self._caps = []
        self._status = DeviceStatus(Status.DEACTIVATE, "closed")

    def status(self) -> DeviceStatus:
        return self._status

    def frame_count(self) -> int | None:
        """Frames in the shorter file source (None for devices or when unknown)."""
        if not self._caps or not all(self._is_file):
            return None
        n = [int(c.get(cv2.CAP_PROP_FRAME_COUNT)) for c in self._caps]
        return min(n) if min(n) > 0 else None

    def _read_pair(self) -> tuple[np.ndarray, np.ndarray] | None:
        imgs = []
        for name, cap in zip(("left", "right"), self._caps, strict=True):
            ok, img = cap.read()
            if not ok or img is None:
                if not all(self._is_file):
                    self._status = DeviceStatus(Status.ERROR, f"{name} camera returned no image")
                return None
            imgs.append(to_grey(img))
        return imgs[0], imgs[1]

    def read_next(self) -> StereoFrame | None:
        """The next pair of a recording (None at the end)."""
        if not self._caps:
            raise RuntimeError("camera not connected")
        pair = self._read_pair()
        if pair is None:
            return None
        self._k += 1
        return StereoFrame(pair[0], pair[1], self._k / self.rate_hz, self._k)

    def grab(self, t_s: float) -> StereoFrame | None:
        if not self._caps:
            return None
        if not all(self._is_file):
            pair = self._read_pair()
            if pair is None:
                return None
            self._k += 1
            return StereoFrame(pair[0], pair[1], t_s - self.latency_s, self._k)
        k_new = int(np.floor((t_s - self.latency_s) * self.rate_hz + 1e-9))
        if k_new <= self._k:
            return None
        while self._k < k_new - 1:        # skip frames that are older than the newest one
            if not (self._caps[0].grab() and self._caps[1].grab()):
                return None
            self._k += 1
        return self.read_next()

    def background(self) -> tuple[np.ndarray, np.ndarray] | None:
        return None if self._bg is None else (self._bg[0].copy(), self._bg[1].copy())


def _import_pylon():  # type: ignore[no-untyped-def]
    try:
        from pypylon import pylon
    except ImportError as exc:  # pragma: no branch - depends on the environment
        raise ImportError("the basler camera driver needs pypylon: pip install pypylon") from exc
    return pylon


@register_driver("cameras", "basler")
class BaslerStereoCamera(StereoCamera):
    """Two Basler cameras (pypylon ``InstantCameraArray``), Mono8, newest image of each."""

    def __init__(self, cameras_cfg: CamerasConfig, latency_s: float | None = None,
                 base_dir: Path | str | None = None) -> None:
        self.cameras_cfg = cameras_cfg
        self.cfg = cameras_cfg.basler
        self.rate_hz = float(cameras_cfg.rate_hz)
        self.latency_s = float(latency_s if latency_s is not None else cameras_cfg.latency_s)
        self._base = Path(base_dir) if base_dir is not None else Path.cwd()
        self._cams: list = []
        self._k = -1
        self._status = DeviceStatus(Status.DEACTIVATE, "not connected")
        self._bg: tuple[np.ndarray, np.ndarray] | None = None

    def connect(self) -> DeviceStatus:
        pylon = _import_pylon()
        tl = pylon.TlFactory.GetInstance()
        devices = list(tl.EnumerateDevices())
        by_serial = {d.GetSerialNumber(): d for d in devices}
        chosen = []
        for name, serial in (("left", self.cfg.serial_left), ("right", self.cfg.serial_right)):
            if serial:
                if serial not in by_serial:
                    self._status = DeviceStatus(Status.ERROR, f"{name} Basler camera {serial} not found; "
                                                f"present: {sorted(by_serial)}")
                    return self._status
                chosen.append(by_serial[serial])
            else:
                rest = [d for d in devices if d not in chosen]
                if not rest:
                    self._status = DeviceStatus(Status.ERROR, f"{len(devices)} Basler camera(s) found, need 2")
                    return self._status
                chosen.append(rest[0])
        cams = []
        emu = (self.cfg.emulation_images_left, self.cfg.emulation_images_right)
        for calib, dev, images in zip((self.cameras_cfg.left, self.cameras_cfg.right), chosen, emu, strict=True):
            cam = pylon.InstantCamera(tl.CreateDevice(dev))
            cam.Open()
            if images is not None:      # pylon camera emulation: replay image files
                path = images if Path(images).is_absolute() else self._base / images
                cam.ImageFilename.Value = str(path)
                cam.ImageFileMode.Value = "On"
                cam.TestImageSelector.Value = "Off"
            cam.PixelFormat.Value = "Mono8"
            cam.Width.Value = min(calib.width, cam.Width.Max)
            cam.Height.Value = min(calib.height, cam.Height.Max)
            if hasattr(cam, "ExposureTime"):
                with contextlib.suppress(Exception):  # emulated cameras may name it ExposureTimeAbs
                    cam.ExposureTime.Value = self.cfg.exposure_us
            cam.StartGrabbing(pylon.GrabStrategy_LatestImageOnly)
            cams.append(cam)
        self._cams = cams
        bl, br = self.cfg.background_left, self.cfg.background_right
        if bl is not None and br is not None:
            paths = [p if Path(p).is_absolute() else self._base / p for p in (bl, br)]
            self._bg = (read_grey(paths[0]), read_grey(paths[1]))
        self._status = DeviceStatus()
        return self._status

    def close(self) -> None:
        for cam in self._cams:
            with contextlib.suppress(Exception):  # closing a vanished camera is not worth raising
                cam.StopGrabbing()
                cam.Close()
        self._cams = []
        self._status = DeviceStatus(Status.DEACTIVATE, "closed")

    def status(self) -> DeviceStatus:
        return self._status

    def grab(self, t_s: float) -> StereoFrame | None:
        if not self._cams:
            return None
        pylon = _import_pylon()
        imgs = []
        for name, cam in zip(("left", "right"), self._cams, strict=True):
            res = cam.RetrieveResult(self.cfg.timeout_ms, pylon.TimeoutHandling_Return)
            if res is None or not res.IsValid() or not res.GrabSucceeded():
                self._status = DeviceStatus(Status.ERROR, f"{name} Basler camera: no image")
                if res is not None and res.IsValid():
                    res.Release()
                return None
            imgs.append(np.array(res.Array, dtype=np.uint8, copy=True))
            res.Release()
        self._status = DeviceStatus()
        self._k += 1
        return StereoFrame(imgs[0], imgs[1], t_s - self.latency_s, self._k)

    def background(self) -> tuple[np.ndarray, np.ndarray] | None:
        return None if self._bg is None else (self._bg[0].copy(), self._bg[1].copy())
