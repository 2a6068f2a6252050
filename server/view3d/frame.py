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


def _vec(v: object, n: int) -> np.ndarray | None:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        return None
    try:
        a = np.array([float(x) for x in v], dtype=float)
    except (TypeError, ValueError):
        return None
    return a if np.all(np.isfinite(a)) else None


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
    return ViewFrame(seq=frame.get("seq"), t_s=float(frame.get("t") or 0.0), tip_p_w=p, tip_n_w=n,
                     b_w_t=b if b is not None else np.zeros(3), tau_body_nm=tau if tau is not None else np.zeros(2),
                     currents_a=currents, limit_a=limit_a)
