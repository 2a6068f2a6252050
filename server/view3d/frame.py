"""The telemetry fields the 3D view reads, in one place (a field rename is a one-line change here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ViewFrame:
    """What the 3D view draws from one telemetry frame (SI units, world frame W)."""

    seq: int | None
    t_s: float
    tip_p_w: np.ndarray | None        # tip position (3,) m, None without a pose
    tip_n_w: np.ndarray | None        # tip direction (3,) unit, None without a pose
    b_w_t: np.ndarray                 # field at the tip (3,) T
    tau_body_nm: np.ndarray           # commanded torque (τx, τy) in the body frame, N m
    currents_a: np.ndarray            # commanded coil currents (n,) A
    limit_a: float                    # per-coil current limit in force, A
    headroom: ViewHeadroom | None = None  # torque headroom at the pose, None without one
    ref_deg: tuple[float, float] | None = None   # attitude setpoint (α, β), deg
    tip_deg: tuple[float, float] | None = None   # estimated tip angles (α, β), deg
    state: str = ""                   # idle, running, hold, fault, estop
    mode: str = ""                    # idle, manual, attitude, field_alignment
    owner: str | None = None          # who owns the currents: operator, trial or None
    enable: bool = False              # the operator's deadman is held (newest command)
    cmd_age_ms: float | None = None   # age of the operator's newest command, ms


@dataclass(frozen=True)
class ViewHeadroom:
    """The telemetry's ``headroom`` (``control/headroom.py``): unit directions ⟂ n in W (D, 3)
    and the largest torque along each (D,) with constrained and with pinv allocation, N m."""

    t_s: float
    directions_w: np.ndarray
    torque_max_nm: np.ndarray
    torque_max_pinv_nm: np.ndarray


def _vec(v: object, n: int | None) -> np.ndarray | None:
    """A finite float array of ``n`` entries (any non-zero number if None), else None."""
    if not isinstance(v, (list, tuple)) or not v or (n is not None and len(v) != n):
        return None
    try:
        a = np.array([float(x) for x in v], dtype=float)
    except (TypeError, ValueError):
        return None
    return a if np.all(np.isfinite(a)) else None


def _headroom(h: object) -> ViewHeadroom | None:
    """The headroom group, or None if absent or malformed (D ≥ 3 unit directions, torques ≥ 0)."""
    if not isinstance(h, dict):
        return None
    d = h.get("directions_w")
    if not isinstance(d, (list, tuple)) or len(d) < 3:
        return None
    rows = [_vec(x, 3) for x in d]
    if any(r is None for r in rows):
        return None
    dirs = np.array(rows)
    t, tp = _vec(h.get("torque_max_nm"), None), _vec(h.get("torque_max_pinv_nm"), None)
    if t is None or tp is None or t.shape != (len(dirs),) or tp.shape != t.shape or (t < 0).any() or (tp < 0).any():
        return None
    if np.abs(np.linalg.norm(dirs, axis=1) - 1.0).max() > 1e-3:
        return None
    ts = h.get("t")
    return ViewHeadroom(float(ts) if isinstance(ts, (int, float)) else 0.0, dirs, t, tp)


def _pair(a: object, b: object) -> tuple[float, float] | None:
    v = _vec([a, b], 2)
    return None if v is None else (float(v[0]), float(v[1]))


def view_frame(frame: dict, default_limit_a: float) -> ViewFrame:
    """Read a telemetry frame (``control.runtime`` layout) into a :class:`ViewFrame`."""
    tip = frame.get("tip") or {}
    cur = frame.get("currents") or {}
    p, n = _vec(tip.get("p"), 3), _vec(tip.get("n"), 3)
    if p is None or n is None or not np.linalg.norm(n) > 0:
        p = n = None
    else:
        n = n / np.linalg.norm(n)
    b = _vec((frame.get("field") or {}).get("b"), 3)
    tau = _vec((frame.get("torque") or {}).get("cmd_body_nm"), 2)
    cmd = cur.get("cmd") or []
    currents = np.array([float(x) if isinstance(x, (int, float)) and math.isfinite(x) else 0.0 for x in cmd])
    limit = cur.get("limit")
    limit_a = float(limit) if isinstance(limit, (int, float)) and limit > 0 else float(default_limit_a)
    ref = frame.get("ref") or {}
    op = frame.get("operator") or {}
    age = op.get("cmd_age_ms")
    owner = frame.get("owner")
    return ViewFrame(seq=frame.get("seq"), t_s=float(frame.get("t") or 0.0), tip_p_w=p, tip_n_w=n,
                     b_w_t=b if b is not None else np.zeros(3), tau_body_nm=tau if tau is not None else np.zeros(2),
                     currents_a=currents, limit_a=limit_a, headroom=_headroom(frame.get("headroom")),
                     ref_deg=_pair(ref.get("alpha_deg"), ref.get("beta_deg")),
                     tip_deg=_pair(tip.get("alpha_deg"), tip.get("beta_deg")) if p is not None else None,
                     state=str(frame.get("state") or ""), mode=str(frame.get("mode") or ""),
                     owner=owner if isinstance(owner, str) else None, enable=op.get("enable") is True,
                     cmd_age_ms=float(age) if isinstance(age, (int, float)) and math.isfinite(age) else None)
