"""Fluoroscopy in the console (docs/fluoroscopy.md, docs/architecture.md §7.7): the pose-source
switch and the newest exposure's two images, encoded in the server process.

**Switching the pose source** restarts the loop process with the new ``loop.pose_source`` (the
pose source is built with the runtime and the designed gains depend on its rate and latency, so
nothing is swapped under a running loop).  It is allowed only when that restart cannot move
anything: the operator seat is held by the caller, no realtime trial runs, and the loop is in mode
``idle`` and state ``idle`` (currents zero, nothing commanded).  Otherwise 409 and nothing
changes.  The pose-loss limit is raised to tolerate one missed frame of the new pose source
(``control.config.pose_loss_floor_ms``: fluoroscopy's is 194 ms, as
``config/overlays/fluoroscopy.yaml`` sets); switching away restores the configured limit.  If the
new loop does not start, the previous pose source is restored and restarted (500 with the reason).

**Images.** :class:`FluoroFrames` asks the loop (``fluoro_frame``, answered in its command
thread, off the loop thread) for the newest exposure at most twice per frame period, whoever
and however many are watching, encodes both views as PNG here and keeps the result;
``GET /api/fluoro/frame?after=k`` waits up to a second for an exposure newer than ``k`` (then
answers the newest, or ``index`` 0 and ``views`` null before the first).
"""

from __future__ import annotations

import asyncio
import base64
import copy
import math
import time
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from fastapi import HTTPException

from control.config import ConfigError, config_from_dict, pose_loss_floor_ms
from server.config import AppConfig

if TYPE_CHECKING:
    from server.state import ServerState

POSE_SOURCES = ("images", "twin_pose", "fluoroscopy")
WAIT_NEWER_S = 1.0


def encode_png(pixels: bytes, shape: tuple[int, int]) -> bytes:
    """An 8-bit grey image as PNG bytes."""
    ok, buf = cv2.imencode(".png", np.frombuffer(pixels, dtype=np.uint8).reshape(shape))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def encode_frame(rep: dict[str, Any]) -> dict[str, Any]:
    """The loop's ``fluoro_frame`` reply with each view's pixels as a base64 PNG."""
    t0 = time.perf_counter()
    views = [{"name": v["name"], "roi": v["roi"], "overlay": v["overlay"],
              "png_base64": base64.b64encode(encode_png(v["pixels"], tuple(v["shape"]))).decode()}
             for v in rep["views"]]
    rp = rep.get("reprojection_px")
    return {"index": rep["index"], "t_capture_s": rep["t_capture_s"], "valid": rep["valid"], "reason": rep["reason"],
            "reprojection_px": rp if isinstance(rp, float) and math.isfinite(rp) else None,
            "frame_rate_hz": rep["frame_rate_hz"], "detector_px": rep["detector_px"], "views": views,
            "encode_ms": round((time.perf_counter() - t0) * 1e3, 3)}


class FluoroFrames:
    """The newest exposure, encoded once for every viewer."""

    def __init__(self) -> None:
        self.latest: dict[str, Any] | None = None
        self._loop_start = -1
        self._asked_mono = -math.inf
        self._lock = asyncio.Lock()
        self.loop_calls = 0
        self.waiting: str | None = None     # why the loop gave no exposure at the last ask

    async def _refresh(self, st: ServerState) -> dict[str, Any] | None:
        async with self._lock:
            if st.loop.starts != self._loop_start:      # a new loop counts its exposures from 1
                self._loop_start, self.latest, self._asked_mono = st.loop.starts, None, -math.inf
            rate = self.latest["frame_rate_hz"] if self.latest else st.cfg.fluoroscopy.frame_rate_hz
            if time.monotonic() - self._asked_mono < 0.5 / rate:
                return self.latest
            self._asked_mono = time.monotonic()
            self.loop_calls += 1
            rep = await st.call("fluoro_frame", {"after": self.latest["index"] if self.latest else 0})
            if not rep.get("ok"):
                # the configuration says fluoroscopy but the loop answering does not serve it yet (a
                # switch is restarting it): no exposure yet, not a refusal -- the caller asks again
                self.waiting = str(rep.get("error"))
                return self.latest
            self.waiting = None
            if rep.get("views") is not None:
                self.latest = await asyncio.get_running_loop().run_in_executor(None, encode_frame, rep)
            return self.latest

    async def newer_than(self, st: ServerState, after: int) -> dict[str, Any]:
        """The newest exposure once it is newer than ``after`` (or after ``WAIT_NEWER_S``)."""
        if st.cfg.loop.pose_source != "fluoroscopy":
            raise HTTPException(409, f"the pose source is {st.cfg.loop.pose_source!r}, not fluoroscopy; "
                                     "POST /api/pose_source switches it")
        t_end = time.monotonic() + WAIT_NEWER_S
        while True:
            f = await self._refresh(st)
            if f is not None and (f["index"] > after or time.monotonic() >= t_end):
                return f
            if time.monotonic() >= t_end:          # no exposure yet (a loop just started): ask again
                return {"index": 0, "views": None, "frame_rate_hz": st.cfg.fluoroscopy.frame_rate_hz,
                        "waiting": self.waiting}
            await asyncio.sleep(0.5 / st.cfg.fluoroscopy.frame_rate_hz)


def switch_refusal(st: ServerState) -> str | None:
    """Why the pose source cannot be switched now (None: it can)."""
    if not st.loop.alive:
        return "the control loop is not running (POST /api/reset first)"
    if st.trials.realtime_id is not None:
        return f"realtime trial {st.trials.realtime_id} is running"
    f = st.hub.latest_frame() or {}
    if f.get("mode") != "idle" or f.get("state") != "idle":
        return (f"switching the pose source restarts the control loop: set the mode to idle first "
                f"(mode {f.get('mode')!r}, state {f.get('state')!r})")
    return None


def config_with_pose_source(cfg_dict: dict[str, Any], pose_source: str, configured_pose_loss_ms: float) -> dict:
    """The configuration (a copy) with ``pose_source``, and the pose-loss limit it needs."""
    d = copy.deepcopy(cfg_dict)
    d.setdefault("loop", {})["pose_source"] = pose_source
    safety = d.setdefault("safety", {})
    safety["pose_loss_ms"] = max(configured_pose_loss_ms, pose_loss_floor_ms(d))
    return d


async def switch_pose_source(st: ServerState, pose_source: str, who: str) -> dict[str, Any]:
    """Restart the loop with ``pose_source`` (409 when not allowed now, 422 when the configuration
    refuses it, 500 when the new loop does not start: the old one is then restored)."""
    old = st.cfg.loop.pose_source
    if pose_source == old:
        return {"pose_source": old, "changed": False, "pose_loss_ms": st.cfg.safety.pose_loss_ms}
    why = switch_refusal(st)
    if why:
        raise HTTPException(409, why)
    new = config_with_pose_source(st.cfg_dict, pose_source, st.configured_pose_loss_ms)
    try:
        new_cfg = config_from_dict(new, AppConfig)
    except ConfigError as exc:
        raise HTTPException(422, f"pose source {pose_source!r} refused by the configuration: {exc}") from None
    saved = copy.deepcopy(st.cfg_dict), st.cfg
    _apply(st, new, new_cfg)
    st.event("pose_source", f"{old} -> {pose_source} ({who})",
             {"from": old, "to": pose_source, "pose_loss_ms": new_cfg.safety.pose_loss_ms})
    try:
        await st.restart_loop(f"pose source {old} -> {pose_source}")
    except HTTPException as exc:
        _apply(st, *saved)
        st.event("pose_source", f"{pose_source} did not start; back to {old}",
                 {"from": pose_source, "to": old, "error": str(exc.detail)})
        await st.restart_loop(f"pose source back to {old}")
        raise HTTPException(500, f"the loop did not start with pose source {pose_source!r}: {exc.detail}; "
                                 f"back to {old!r}") from None
    return {"pose_source": pose_source, "changed": True, "pose_loss_ms": new_cfg.safety.pose_loss_ms}


def _apply(st: ServerState, cfg_dict: dict[str, Any], cfg: Any) -> None:
    """Replace the configuration in place: the loop process handle and the trial manager hold
    ``st.cfg_dict`` itself, so the next loop start and batch trials see the new one."""
    st.cfg_dict.clear()
    st.cfg_dict.update(cfg_dict)
    st.cfg = cfg


__all__ = ["POSE_SOURCES", "FluoroFrames", "config_with_pose_source", "encode_frame", "encode_png",
           "switch_pose_source", "switch_refusal"]
