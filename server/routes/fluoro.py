"""Fluoroscopy in the console (``server/fluoro.py``, docs/architecture.md §7.7):

- ``GET /api/pose_source``: the pose source in use, the choices, and whether a switch is allowed
  now (and why not);
- ``POST /api/pose_source`` ``{"pose_source": "fluoroscopy"}`` (operator token): restart the loop
  with another pose source, only in mode and state ``idle`` with no realtime trial (409 else);
- ``GET /api/fluoro/frame?after=k`` (open): the newest biplane exposure newer than ``k`` (waits up to
  a second): both views as base64 PNGs of their rendered region with the detected magnet's ends
  in that region's pixels; 409 when the pose source is not fluoroscopy.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query

from control.schema import StrictModel
from server.deps import OperatorClaim, State
from server.fluoro import POSE_SOURCES, switch_pose_source, switch_refusal

router = APIRouter(prefix="/api", tags=["fluoroscopy"])


class PoseSourceRequest(StrictModel):
    """The pose source to switch to."""

    pose_source: Literal["images", "twin_pose", "fluoroscopy"]


class PoseSourceState(StrictModel):
    """The pose source in use and whether it may be switched now."""

    pose_source: str
    choices: list[str]
    switch_allowed: bool
    refusal: str | None
    pose_loss_ms: float


class PoseSourceSwitched(StrictModel):
    """The pose source after a switch (``changed`` false when it already was that one)."""

    pose_source: str
    changed: bool
    pose_loss_ms: float


@router.get("/pose_source", response_model=PoseSourceState)
async def pose_source(st: State) -> PoseSourceState:
    why = switch_refusal(st)
    return PoseSourceState(pose_source=st.cfg.loop.pose_source, choices=list(POSE_SOURCES), switch_allowed=why is None,
                           refusal=why, pose_loss_ms=st.cfg.safety.pose_loss_ms)


@router.post("/pose_source", response_model=PoseSourceSwitched)
async def set_pose_source(st: State, body: PoseSourceRequest, claim: OperatorClaim) -> PoseSourceSwitched:
    return PoseSourceSwitched(**await switch_pose_source(st, body.pose_source, f"operator {claim.name!r}"))


@router.get("/fluoro/frame", response_model=dict[str, Any])
async def fluoro_frame(st: State, after: Annotated[int, Query(ge=0)] = 0) -> dict[str, Any]:
    return await st.fluoro.newer_than(st, after)
