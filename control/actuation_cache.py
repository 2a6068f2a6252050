"""The controller's actuation matrix ``A(p)`` (docs/architecture.md §2, paper Eq. current_to_torque),
evaluated once per pose and extrapolated in between.

``A(p)`` (8, C) stacks the field b (3) and the gradient 5-vector g (5) per ampere of each coil at
the magnet (model frame M, m).  The multipole model costs ~30 µs per evaluation; the pose the
loop allocates at moves ~0.05 mm per period.  ``ActuationCache`` evaluates the model when the
position is more than ``tol_m`` from the cached point, and in between corrects the field rows to
first order with the cached gradient (``∂b/∂p = G`` per ampere, exact to first order), the
gradient rows held.  Error at a displacement d ≤ tol_m: the b rows by ``½ |∇²b| d²`` (an order-n
multipole, n ≤ 3, from its nearest source at r: ``≤ 15 (d/r)²`` relative, 4e-6 at d = 0.25 mm,
r = 0.5 m), the g rows by
``|∇g| d`` (``≤ 6 d / r`` relative, 0.3 % at d = 0.25 mm), so the torque allocation matrix Λ,
where the gradient enters through the force moment ``ℓ n × f``, errs by < 0.05 % at the default
``allocation.model_cache_tol_m`` = 0.25 mm (worst of 3000 random poses: 0.027 %).
``tests/control/test_actuation_cache.py`` checks these bounds against the exact model.

In real time the model's evaluation (~30-70 µs) would land in the period that crosses the
tolerance.  ``refresh`` moves it into slack time: after the period (``Runtime.slack_work``, called
by the real-time runner when the next deadline is far enough), it re-evaluates at the last
position asked once that is more than half the tolerance from the cached point, so that a period
evaluates only when the magnet moved more than ``tol_m / 2`` within it.  The batch runner does
not refresh (its results stay those of the in-period rule).
"""

from __future__ import annotations

import numpy as np

from control.magnetics import MpemModel

_FIVE = np.array([0, 1, 2, 4, 5])  # flat indices of G00, G01, G02, G11, G12 (paper order)


class ActuationCache:
    """``A(p)`` of ``model`` (M frame, m), re-evaluated beyond ``tol_m`` (0: every call)."""

    __slots__ = ("_a0", "_gt", "_p0", "_p_last", "evaluations", "model", "tol_m")

    def __init__(self, model: MpemModel, tol_m: float) -> None:
        if not (np.isfinite(tol_m) and tol_m >= 0.0):
            raise ValueError(f"tol_m must be finite and >= 0, got {tol_m}")
        self.model = model
        self.tol_m = float(tol_m)
        self._p0: np.ndarray | None = None
        self._p_last: np.ndarray | None = None
        self._a0 = np.zeros((8, model.n_coils))
        self._gt = np.zeros((3, model.n_coils, 3))   # G[c, i, j] as (i, c, j): ∂b_i/∂p_j per coil
        self.evaluations = 0

    def _evaluate(self, p: np.ndarray) -> None:
        b, g = self.model.field_gradient_per_amp(p)              # (C, 3), (C, 3, 3)
        self._a0 = np.concatenate([b, g.reshape(-1, 9)[:, _FIVE]], axis=1).T.copy()
        self._gt = np.ascontiguousarray(np.transpose(g, (1, 0, 2)))
        self._p0 = p.copy()
        self.evaluations += 1

    def actuation_matrix(self, p_m: np.ndarray) -> np.ndarray:
        """``A(p)`` (8, C) at ``p_m`` (3,) m in M: a fresh array the caller may keep."""
        p = np.array(p_m, dtype=float)   # a copy: kept for ``refresh``
        self._p_last = p
        p0 = self._p0
        if p0 is None:
            self._evaluate(p)
            return self._a0.copy()
        dx, dy, dz = float(p[0] - p0[0]), float(p[1] - p0[1]), float(p[2] - p0[2])
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > self.tol_m * self.tol_m:
            self._evaluate(p)
            return self._a0.copy()
        out = self._a0.copy()
        if d2 > 0.0:
            out[:3] += self._gt @ np.array([dx, dy, dz])
        return out

    def refresh(self) -> bool:
        """Slack-time work: evaluate the model at the last position ``actuation_matrix`` was
        asked for if that is more than ``tol_m / 2`` from the cached point.  True if it did."""
        p, p0 = self._p_last, self._p0
        if p is None or p0 is None:
            return False
        d = p - p0
        if float(d @ d) <= 0.25 * self.tol_m * self.tol_m:
            return False
        self._evaluate(p)
        return True

    def invalidate(self) -> None:
        """Forget the cached point (the next call evaluates the model)."""
        self._p0 = None
