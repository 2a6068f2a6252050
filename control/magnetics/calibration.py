"""Fitting an MPEM field model to Hall-sensor field measurements (``emns calibrate``).

The measured reading of sensor ``s`` at position ``p`` (MPEM frame, m) for coil currents ``i`` (A) is
modelled as

    b_meas = R_s (Σ_c A_c(p) i_c + b_off(p)),

with ``A_c`` the MPEM field per ampere of coil ``c`` (paper Eq. current_to_field, docs/architecture.md §2), ``b_off``
the current-independent ``Offset`` coil and ``R_s`` an optional small rotation of each sensor's axes
(``--sensor-axes``).  Units: positions m, fields T, currents A; errors are reported in mT as the RMS of
the vector error norm over rows.

Parameterisation (scaled so that every entry is O(1) for ``least_squares``): per source its position in
cm, its dipole moment vector ``m = B_1 z`` in units of ``MOMENT_SCALE`` (direction ``z = m/|m|``,
``B_1 = |m|``) and, for order > 1, ``B_n`` in units of ``MOMENT_SCALE · (0.1 m)^(n−1)``; then the uniform
offset field in mT.  The ``Offset`` coil is written as a single dipole source far behind the coils
(``OFFSET_SOURCE_POSITION_M``, y = 1 km) whose field at the workspace is the fitted uniform field to
about 1e-3 relative; ``load_mpem`` reads it as the ``Offset`` coil.

Fitted models live in the frame of the measurement file (= the MPEM frame of the start calibration,
per the data README).  An optional rigid correction of the measurement frame (the plates'
placement) is fitted first with the start sources held fixed and is then folded into the sources
(``s' = Rᵀ(s − t)``, ``m' = Rᵀ m``), so the written model keeps that frame's meaning.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.special import expit

from control.frames import RigidTransform, default_mpem_to_world
from control.magnetics.mpem import MAX_ORDER, OFFSET_COIL, CoilSources, MpemModel

MOMENT_SCALE = 1.0e-5  # T m^3 / A, a typical Navion source dipole
LENGTH_SCALE_M = 0.1  # scale of B_n for n > 1: MOMENT_SCALE · LENGTH_SCALE^(n−1)
POSITION_SCALE_M = 0.01  # positions in cm
OFFSET_SCALE_T = 1.0e-3  # the uniform offset in mT
OFFSET_SOURCE_POSITION_M = np.array([0.0, 1000.0, 0.0])
COVER_Y_M = 0.20  # MPEM y of the coil cover (data README)
ZERO_CURRENT_A = 1e-9

ProgressFn = Callable[[int, float], None]


# --------------------------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Measurements:
    """Hall-sensor rows: positions (N, 3) m MPEM frame, currents (N, C) A, fields (N, 3) T (model axes)."""

    positions_m: np.ndarray
    currents_a: np.ndarray
    fields_t: np.ndarray
    sensor_ids: np.ndarray
    plate_heights_mm: np.ndarray

    def __post_init__(self) -> None:
        n = self.positions_m.shape[0]
        shapes = {
            "positions_m": (self.positions_m, (n, 3)),
            "fields_t": (self.fields_t, (n, 3)),
            "sensor_ids": (self.sensor_ids, (n,)),
            "plate_heights_mm": (self.plate_heights_mm, (n,)),
        }
        for name, (arr, shape) in shapes.items():
            if arr.shape != shape:
                raise ValueError(f"Measurements.{name}: shape {arr.shape}, expected {shape}")
        if self.currents_a.ndim != 2 or self.currents_a.shape[0] != n:
            raise ValueError(f"Measurements.currents_a: shape {self.currents_a.shape}, expected ({n}, C)")
        for name in ("positions_m", "currents_a", "fields_t"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"Measurements.{name}: contains NaN or inf")

    @property
    def n_rows(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def n_coils(self) -> int:
        return int(self.currents_a.shape[1])

    @property
    def plates_mm(self) -> np.ndarray:
        return np.unique(self.plate_heights_mm)

    @property
    def zero_current(self) -> np.ndarray:
        """Rows (N,) bool recorded with all currents zero."""
        return np.all(np.abs(self.currents_a) < ZERO_CURRENT_A, axis=1)

    def select(self, mask: np.ndarray) -> Measurements:
        m = np.asarray(mask)
        return Measurements(
            self.positions_m[m], self.currents_a[m], self.fields_t[m], self.sensor_ids[m], self.plate_heights_mm[m]
        )

    def plate(self, height_mm: float) -> np.ndarray:
        """Rows (N,) bool of the plate at ``height_mm`` (ValueError if there is none)."""
        m = np.isclose(self.plate_heights_mm, height_mm, atol=0.05)
        if not m.any():
            raise ValueError(f"no measurement plate at {height_mm} mm (plates: {self.plates_mm.tolist()})")
        return m


def load_measurements(path: str | Path) -> Measurements:
    """Read the field-measurement CSV (config/navion/README.md layout; sensor negation already applied)."""
    path = Path(path)
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        cols = reader.fieldnames or []
        need = ["plate_height_mm", "sensor", "x", "y", "z", "bx", "by", "bz"]
        missing = [c for c in need if c not in cols]
        cur_cols = sorted((c for c in cols if c.startswith("i") and c[1:].isdigit()), key=lambda c: int(c[1:]))
        if missing or not cur_cols:
            raise ValueError(f"{path}: missing columns {missing or ['i0, i1, ...']} (have {cols})")
        rows = list(reader)
    if not rows:
        raise ValueError(f"{path}: no measurement rows")
    try:
        arr = {c: np.array([float(r[c]) for r in rows]) for c in [*need, *cur_cols]}
    except ValueError as exc:
        raise ValueError(f"{path}: non-numeric value ({exc})") from exc
    return Measurements(
        positions_m=np.c_[arr["x"], arr["y"], arr["z"]],
        currents_a=np.stack([arr[c] for c in cur_cols], axis=1),
        fields_t=np.c_[arr["bx"], arr["by"], arr["bz"]],
        sensor_ids=arr["sensor"].astype(int),
        plate_heights_mm=arr["plate_height_mm"],
    )


# ------------------------------------------------------------------------------------ field model


def source_fields(p_m: np.ndarray, pos_m: np.ndarray, dirs: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """Field (N, S, 3) T/A of S axisymmetric multipole sources at N points (no gradient).

    ``b = Σ_n B_n r^-(n+2) [((n+1) P_n(u) + u P_n'(u)) r̂ − P_n'(u) z]`` (mpem.py; field-only and so
    about 3× cheaper than ``source_field_gradient``).
    """
    r = p_m[:, None, :] - pos_m[None, :, :]
    rn = np.sqrt(np.einsum("nsi,nsi->ns", r, r))
    rh = r / rn[..., None]
    u = np.einsum("nsi,si->ns", rh, dirs)
    k = coeffs.shape[1]
    c_rad = 2.0 * u * coeffs[:, 0] / rn**3 + u * coeffs[:, 0] / rn**3  # n = 1: 3u
    c_ax = np.broadcast_to(coeffs[:, 0], u.shape) / rn**3  # n = 1: P_1' = 1
    if k >= 2:
        s2 = coeffs[:, 1] / rn**4
        c_rad = c_rad + s2 * (3 * 0.5 * (3 * u**2 - 1) + u * 3 * u)
        c_ax = c_ax + s2 * 3 * u
    if k >= 3:
        s3 = coeffs[:, 2] / rn**5
        dp3 = 0.5 * (15 * u**2 - 3)
        c_rad = c_rad + s3 * (4 * 0.5 * (5 * u**3 - 3 * u) + u * dp3)
        c_ax = c_ax + s3 * dp3
    return c_rad[..., None] * rh - c_ax[..., None] * dirs[None]


def offset_source(b0_t: np.ndarray) -> CoilSources:
    """The ``Offset`` coil: one dipole at ``OFFSET_SOURCE_POSITION_M`` whose field at the origin is ``b0``.

    With ``r̂`` the unit vector from the source to the origin, ``b = (3 r̂ r̂ᵀ − I) m / R³`` inverts to
    ``m = R³ (r̂ r̂ᵀ / 2 − (I − r̂ r̂ᵀ)) b0``; over ±0.3 m the field is uniform to ≈ 1e-3 relative.
    """
    m = OFFSET_SOURCE_POSITION_M.copy()
    big_r = float(np.linalg.norm(m))
    rh = -m / big_r
    proj = np.outer(rh, rh)
    moment = big_r**3 * (0.5 * proj - (np.eye(3) - proj)) @ np.asarray(b0_t, dtype=float)
    b1 = float(np.linalg.norm(moment))
    z = moment / b1 if b1 > 0 else np.array([0.0, -1.0, 0.0])
    return CoilSources(OFFSET_COIL, m[None], z[None], np.array([[b1]]), ("Src_0",))


def offset_uniform_t(model: MpemModel) -> np.ndarray:
    """The offset field (3,) T of a model at the origin (zero without an Offset coil)."""
    return model.offset_field(np.zeros(3))[0]


@dataclass(frozen=True)
class SourceSet:
    """Current-driven sources, packed: positions (S, 3) m, moments ``B_1 z`` (S, 3) T m³/A, ``B_n``
    n ≥ 2 (S, K−1), owning coil (S,), coil names and source names."""

    positions_m: np.ndarray
    moments: np.ndarray
    higher: np.ndarray
    coil_index: np.ndarray
    coil_names: tuple[str, ...]
    source_names: tuple[tuple[str, ...], ...]

    @property
    def order(self) -> int:
        return int(self.higher.shape[1] + 1)

    def coeffs_dirs(self) -> tuple[np.ndarray, np.ndarray]:
        b1 = np.linalg.norm(self.moments, axis=1)
        dirs = self.moments / np.maximum(b1, 1e-300)[:, None]
        return np.c_[b1, self.higher], dirs

    def transformed(self, rotation: np.ndarray, translation_m: np.ndarray) -> SourceSet:
        """Sources seen from a frame ``p' = Rᵀ (p − t)`` (fold a measurement-frame correction in)."""
        r = np.asarray(rotation)
        return SourceSet(
            (self.positions_m - translation_m) @ r,
            self.moments @ r,
            self.higher.copy(),
            self.coil_index,
            self.coil_names,
            self.source_names,
        )


def sources_from_model(model: MpemModel, order: int, sources_per_coil: int | None = None) -> SourceSet:
    """Pack a model's coils as moments (``B_1 < 0`` flips the axis and ``B_n → (−1)^n B_n``).

    Higher orders missing from the model start at zero, extra ones are dropped.  With
    ``sources_per_coil`` the strongest sources are kept, or new weak ones are added 1 cm beside the
    strongest (1 % of its moment) until each coil has that many.
    """
    if not 1 <= order <= MAX_ORDER:
        raise ValueError(f"order must be 1..{MAX_ORDER}, got {order}")
    pos, mom, hi, owner, names = [], [], [], [], []
    for ci, c in enumerate(model.coils):
        co = np.pad(c.coeffs, ((0, 0), (0, max(0, order - c.order))))[:, :order]
        sign = np.where(co[:, 0] < 0, -1.0, 1.0)
        m = np.abs(co[:, 0])[:, None] * c.directions * sign[:, None]
        parity = np.array([(-1.0) ** n for n in range(2, order + 1)])
        h = co[:, 1:] * np.where(sign[:, None] < 0, parity[None, :], 1.0)
        p = c.positions_m.copy()
        nm = list(c.source_names)
        if sources_per_coil is not None:
            if sources_per_coil < 1:
                raise ValueError(f"sources_per_coil must be ≥ 1, got {sources_per_coil}")
            keep = np.argsort(-np.linalg.norm(m, axis=1))[:sources_per_coil]
            keep.sort()
            p, m, h, nm = p[keep], m[keep], h[keep], [nm[k] for k in keep]
            k0 = int(np.argmax(np.linalg.norm(m, axis=1)))
            while len(nm) < sources_per_coil:
                step = np.zeros(3)
                step[len(nm) % 3] = 0.01
                p = np.vstack([p, p[k0] + step])
                m = np.vstack([m, 0.01 * m[k0]])
                h = np.vstack([h, np.zeros((1, order - 1))])
                nm.append(f"Src_{len(nm)}")
        pos.append(p)
        mom.append(m)
        hi.append(h)
        owner += [ci] * p.shape[0]
        names.append(tuple(nm))
    return SourceSet(
        np.vstack(pos), np.vstack(mom), np.vstack(hi), np.asarray(owner),
        model.coil_names, tuple(names),
    )


def model_from_sources(
    sources: SourceSet, b0_t: np.ndarray, system_name: str = "eMNS",
    workspace_m: tuple[tuple[float, float], ...] | None = None,
) -> MpemModel:
    """An ``MpemModel`` (with the ``Offset`` coil of the uniform field ``b0``) from packed sources."""
    coeffs, dirs = sources.coeffs_dirs()
    coils = []
    for ci, name in enumerate(sources.coil_names):
        k = sources.coil_index == ci
        coils.append(CoilSources(name, sources.positions_m[k], dirs[k], coeffs[k], sources.source_names[ci]))
    return MpemModel(tuple(coils), offset_source(b0_t), system_name, workspace_m)


# ----------------------------------------------------------------------------------- the problem
#
# Exact reduction of the row residuals.  Every row at one measurement point p has the regressor
# x = [i_1 … i_C, 1] and the prediction M_p x, with M_p = [A_1(p) … A_C(p) b_off(p)] (3, C+1).  With
# G_p = Σ x xᵀ = V diag(w) Vᵀ and H_p = Σ b xᵀ over the point's rows,
#     Σ_rows ‖M_p x − b‖² = ‖M_p L_p − H_p L_p^{+T}‖_F² + (Σ ‖b‖² − ‖H_p L_p^{+T}‖_F²),
# L_p = V diag(√w) (rank-deficient directions dropped).  The fit then works on (C+1)·3 residuals per
# point instead of 3 per row (12 vs 27 for the Navion data), with the same minimiser and cost.


@dataclass(frozen=True)
class FitProblem:
    """A fit's fixed inputs: the unique measurement points (P, 3) m, the reduced regressors
    ``l_mat`` (P, C+1, C+1) A, the reduced targets (P, 3, C+1) T·A, the cost constant (T²) so that
    ``‖residuals‖² · 1e-6 + const_t2`` is the sum of squared row errors, the row count and the layout."""

    points_m: np.ndarray
    l_mat: np.ndarray
    target: np.ndarray
    const_t2: float
    n_rows: int
    template: SourceSet
    min_source_y_m: float = COVER_Y_M
    point_sensor: np.ndarray | None = None  # (P,) index into sensor_ids of each point's one sensor
    sensor_ids: np.ndarray | None = None

    @property
    def n_source_params(self) -> int:
        return 5 + self.template.order

    @property
    def n_params(self) -> int:
        return self.template.positions_m.shape[0] * self.n_source_params + 3

    def rms_mt(self, res_mt: np.ndarray) -> float:
        """RMS error (mT, all rows incl. zero current) of a residual vector of this problem."""
        sse = float(res_mt @ res_mt) + self.const_t2 * 1e6
        return float(np.sqrt(max(sse, 0.0) / self.n_rows))


def make_problem(
    data: Measurements, template: SourceSet, sensor_rotations: SensorRotations | None = None,
    min_source_y_m: float = COVER_Y_M,
) -> FitProblem:
    """Assemble a ``FitProblem`` from measurements (readings de-rotated by ``sensor_rotations``;
    sensors without one keep identity axes)."""
    n_coils = len(template.coil_names)
    if data.n_coils != n_coils:
        raise ValueError(f"measurements have {data.n_coils} currents, the model {n_coils} coils")
    if data.n_rows == 0:
        raise ValueError("no measurement rows to fit")
    pts, idx = np.unique(np.round(data.positions_m, 9), axis=0, return_inverse=True)
    idx = idx.reshape(-1)
    fields = data.fields_t if sensor_rotations is None else sensor_rotations.derotate(data.sensor_ids, data.fields_t)
    x = np.c_[data.currents_a, np.ones(data.n_rows)]
    n_p, k = pts.shape[0], n_coils + 1
    g = np.zeros((n_p, k, k))
    h = np.zeros((n_p, 3, k))
    np.add.at(g, idx, x[:, :, None] * x[:, None, :])
    np.add.at(h, idx, fields[:, :, None] * x[:, None, :])
    w, v = np.linalg.eigh(g)
    keep = w > 1e-12 * np.maximum(w.max(axis=1, keepdims=True), 1e-300)
    sw = np.sqrt(np.where(keep, w, 0.0))
    l_mat = v * sw[:, None, :]
    target = np.einsum("pik,pkj->pij", h, v * np.where(keep, 1.0 / np.where(keep, sw, 1.0), 0.0)[:, None, :])
    const = float(np.sum(fields**2) - np.sum(target**2))
    sensor_ids, row_sensor = np.unique(data.sensor_ids, return_inverse=True)
    point_sensor = np.full(n_p, -1)
    point_sensor[idx] = row_sensor
    if np.any(point_sensor[idx] != row_sensor):  # two sensors at one point: no per-sensor axes
        point_sensor = None
    return FitProblem(pts, l_mat, target, const, data.n_rows, template, min_source_y_m, point_sensor, sensor_ids)


def params_from_sources(sources: SourceSet, b0_t: np.ndarray) -> np.ndarray:
    """Scaled parameter vector: per source [pos/cm (3), moment/MOMENT_SCALE (3), B_n scaled], then b0/mT."""
    k = sources.order
    hscale = MOMENT_SCALE * LENGTH_SCALE_M ** np.arange(1, k)
    blocks = np.c_[sources.positions_m / POSITION_SCALE_M, sources.moments / MOMENT_SCALE, sources.higher / hscale]
    return np.r_[blocks.ravel(), np.asarray(b0_t) / OFFSET_SCALE_T]


def sources_from_params(params: np.ndarray, template: SourceSet) -> tuple[SourceSet, np.ndarray]:
    """Inverse of ``params_from_sources``: (sources, b0 (3,) T)."""
    k = template.order
    s = template.positions_m.shape[0]
    blocks = np.asarray(params[: s * (5 + k)]).reshape(s, 5 + k)
    hscale = MOMENT_SCALE * LENGTH_SCALE_M ** np.arange(1, k)
    src = SourceSet(
        blocks[:, :3] * POSITION_SCALE_M, blocks[:, 3:6] * MOMENT_SCALE, blocks[:, 6:] * hscale,
        template.coil_index, template.coil_names, template.source_names,
    )
    return src, np.asarray(params[s * (5 + k):]) * OFFSET_SCALE_T


def _offset_fields(points_m: np.ndarray, b0_t: np.ndarray) -> np.ndarray:
    o = offset_source(b0_t)
    return source_fields(points_m, o.positions_m, o.directions, o.coeffs)[:, 0]


def point_matrices(params: np.ndarray, problem: FitProblem) -> np.ndarray:
    """``M_p = [A_1(p) … A_C(p) b_off(p)]`` (P, 3, C+1) at every measurement point (T/A, last column T)."""
    src, b0 = sources_from_params(params, problem.template)
    coeffs, dirs = src.coeffs_dirs()
    per_src = source_fields(problem.points_m, src.positions_m, dirs, coeffs)  # (P, S, 3)
    n_coils = len(src.coil_names)
    onehot = np.eye(n_coils)[src.coil_index]  # (S, C)
    coil = np.einsum("psi,sc->pic", per_src, onehot)
    return np.concatenate([coil, _offset_fields(problem.points_m, b0)[:, :, None]], axis=2)


def residuals(params: np.ndarray, problem: FitProblem) -> np.ndarray:
    """Reduced residual vector (P·3·(C+1),) in mT; ‖·‖² + const is the sum of squared row errors."""
    m = point_matrices(params, problem)
    return ((np.einsum("pik,pkj->pij", m, problem.l_mat) - problem.target) / 1e-3).ravel()


def jacobian(params: np.ndarray, problem: FitProblem) -> np.ndarray:
    """∂residuals/∂params: central differences source by source (a parameter moves only its own
    source's column of M_p), exact columns for the linear offset."""
    tpl = problem.template
    k = tpl.order
    n_src = tpl.positions_m.shape[0]
    npp = problem.n_source_params
    jac = np.empty((problem.target.size, problem.n_params))
    blocks = np.asarray(params[: n_src * npp]).reshape(n_src, npp)
    hscale = MOMENT_SCALE * LENGTH_SCALE_M ** np.arange(1, k)
    n_coils = len(tpl.coil_names)
    for j in range(n_src):
        lrow = problem.l_mat[:, tpl.coil_index[j], :]  # (P, C+1)
        pert = np.repeat(blocks[j][None], 2 * npp, axis=0)
        steps = np.where(np.arange(npp) < 3, 1e-4, 1e-5 * max(1.0, float(np.linalg.norm(blocks[j, 3:6]))))
        pert[np.arange(npp), np.arange(npp)] += steps
        pert[npp + np.arange(npp), np.arange(npp)] -= steps
        mom = pert[:, 3:6] * MOMENT_SCALE
        b1 = np.linalg.norm(mom, axis=1)
        coeffs = np.c_[b1, pert[:, 6:] * hscale[None, :]]
        dirs = mom / np.maximum(b1, 1e-300)[:, None]
        f = source_fields(problem.points_m, pert[:, :3] * POSITION_SCALE_M, dirs, coeffs)
        d = (f[:, :npp] - f[:, npp:]) / (2 * steps)[None, :, None]  # (P, npp, 3)
        jac[:, j * npp:(j + 1) * npp] = (np.einsum("pqi,pk->pikq", d, lrow) / 1e-3).reshape(-1, npp)
    lrow = problem.l_mat[:, n_coils, :]
    for q in range(3):
        e = np.zeros(3)
        e[q] = OFFSET_SCALE_T
        jac[:, n_src * npp + q] = (np.einsum("pi,pk->pik", _offset_fields(problem.points_m, e), lrow) / 1e-3).ravel()
    return jac


def param_bounds(problem: FitProblem) -> tuple[np.ndarray, np.ndarray]:
    """Source y ≥ ``min_source_y_m`` (behind the coil cover); everything else free."""
    lo = np.full(problem.n_params, -np.inf)
    hi = np.full(problem.n_params, np.inf)
    npp = problem.n_source_params
    n_src = problem.template.positions_m.shape[0]
    lo[np.arange(n_src) * npp + 1] = problem.min_source_y_m / POSITION_SCALE_M
    return lo, hi


# ------------------------------------------------------------- sensor axes by variable projection
#
# With a rotation R_s per sensor the reduced residual of a point p of sensor s is
# ``M_p L_p − R_sᵀ T_p``.  For given model parameters the best R_s is closed form (Kabsch on the
# columns), so the fit runs over the model parameters only, with the rotations projected out
# (Kaufman's variable projection): the Jacobian is ``(I − P_s) J`` with P_s the projector onto the
# three rotation directions of sensor s, ``∂r_p/∂δ = −[q_k]×`` per column ``q_k`` of ``R_sᵀ T_p``.


def projected_rotations(params: np.ndarray, problem: FitProblem) -> np.ndarray:
    """The optimal rotation (S, 3, 3) of every sensor for the model ``params`` (reading = R b_true)."""
    if problem.point_sensor is None or problem.sensor_ids is None:
        raise ValueError("sensor axes need exactly one sensor per measurement point")
    a = np.einsum("pik,pkj->pij", point_matrices(params, problem), problem.l_mat)
    h = np.zeros((problem.sensor_ids.size, 3, 3))
    np.add.at(h, problem.point_sensor, np.einsum("pik,pjk->pij", a, problem.target))
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("sji,skj->sik", vt, u)))  # det(V Uᵀ)
    fix = np.ones((d.size, 3))
    fix[:, 2] = d
    return np.einsum("sji,sj,skj->sik", vt, fix, u)


def residuals_varpro(params: np.ndarray, problem: FitProblem) -> np.ndarray:
    """Reduced residuals (mT) with every sensor's rotation at its optimum for ``params``."""
    rots = projected_rotations(params, problem)
    a = np.einsum("pik,pkj->pij", point_matrices(params, problem), problem.l_mat)
    q = np.einsum("pji,pjk->pik", rots[problem.point_sensor], problem.target)  # R_sᵀ T_p
    return ((a - q) / 1e-3).ravel()


def jacobian_varpro(params: np.ndarray, problem: FitProblem) -> np.ndarray:
    """Kaufman's variable-projection Jacobian: the model Jacobian with each sensor's rotation
    directions projected out."""
    assert problem.point_sensor is not None and problem.sensor_ids is not None
    jac = jacobian(params, problem)
    rots = projected_rotations(params, problem)
    q = np.einsum("pji,pjk->pki", rots[problem.point_sensor], problem.target) / 1e-3  # (P, K, 3) columns
    # −[q]× as (P, 3 comps, K, 3 dirs): entry [i, k, d] = −skew(q_k)[i, d]
    jw = np.zeros((*q.shape[:1], 3, q.shape[1], 3))
    qx, qy, qz = q[..., 0], q[..., 1], q[..., 2]
    jw[:, 0, :, 1], jw[:, 0, :, 2] = qz, -qy
    jw[:, 1, :, 0], jw[:, 1, :, 2] = -qz, qx
    jw[:, 2, :, 0], jw[:, 2, :, 1] = qy, -qx
    n_k = q.shape[1]
    jw = jw.reshape(q.shape[0], 3 * n_k, 3)
    jx = jac.reshape(q.shape[0], 3 * n_k, -1)
    n_s = problem.sensor_ids.size
    gram = np.zeros((n_s, 3, 3))
    proj = np.zeros((n_s, 3, jac.shape[1]))
    np.add.at(gram, problem.point_sensor, np.einsum("prd,pre->pde", jw, jw))
    np.add.at(proj, problem.point_sensor, np.einsum("prd,prn->pdn", jw, jx))
    coef = np.linalg.solve(gram + 1e-12 * np.eye(3), proj)  # (S, 3, n)
    jx = jx - np.einsum("prd,pdn->prn", jw, coef[problem.point_sensor])
    return jx.reshape(jac.shape)


# ----------------------------------------------------------------------------- sensor rotations


@dataclass(frozen=True)
class SensorRotations:
    """Per-sensor rotation vectors (S, 3) rad: ``reading = R(rv) b_true`` for the sensor ``ids`` (S,)."""

    ids: np.ndarray
    rotvecs: np.ndarray

    def matrices(self, sensor_ids: np.ndarray) -> np.ndarray:
        """Rotation matrices (N, 3, 3) for rows' sensor ids (identity for unknown sensors)."""
        lut = {int(s): k for k, s in enumerate(self.ids)}
        rv = np.zeros((len(sensor_ids), 3))
        for n, s in enumerate(sensor_ids):
            k = lut.get(int(s))
            if k is not None:
                rv[n] = self.rotvecs[k]
        return Rotation.from_rotvec(rv).as_matrix()

    def derotate(self, sensor_ids: np.ndarray, readings_t: np.ndarray) -> np.ndarray:
        """``Rᵀ b_meas`` (N, 3): readings brought back to the model's axes."""
        return np.einsum("nji,nj->ni", self.matrices(sensor_ids), readings_t)

    def rms_angle_deg(self) -> float:
        return float(np.degrees(np.sqrt(np.mean(np.sum(self.rotvecs**2, axis=1)))))


def kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation R (3, 3) minimising Σ ‖R a_k − b_k‖² over vectors a, b (K, 3) (Kabsch/Procrustes)."""
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def fit_sensor_rotations(model: MpemModel, data: Measurements, zero_mean: bool = False) -> SensorRotations:
    """Closed-form per-sensor rotation given the model: ``R_s = argmin Σ_rows ‖R b_model − b_meas‖²``.

    ``zero_mean`` removes the mean rotation vector over the sensors afterwards: a rotation common to
    all sensors is nearly interchangeable with a rotation of the field model (a gauge freedom), and
    the joint fit uses it to keep that part in the model."""
    b_model, _ = model.field(data.positions_m, data.currents_a)
    ids = np.unique(data.sensor_ids)
    rv = np.zeros((ids.size, 3))
    for k, s in enumerate(ids):
        m = data.sensor_ids == s
        rv[k] = Rotation.from_matrix(kabsch(b_model[m], data.fields_t[m])).as_rotvec()
    if zero_mean:
        rv = rv - rv.mean(axis=0)
    return SensorRotations(ids, rv)


def save_sensor_rotations(rot: SensorRotations, path: str | Path) -> None:
    """Write ``sensor, rx, ry, rz`` (rotation vector, rad, true field → reading)."""
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sensor", "rx", "ry", "rz"])
        for s, r in zip(rot.ids, rot.rotvecs, strict=True):
            w.writerow([int(s), *(f"{x:.9g}" for x in r)])


def load_sensor_rotations(path: str | Path) -> SensorRotations:
    """Read a ``sensor, rx, ry, rz`` file written by ``save_sensor_rotations``."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or set(rows[0]) != {"sensor", "rx", "ry", "rz"}:
        raise ValueError(f"{path}: expected columns sensor, rx, ry, rz")
    return SensorRotations(
        np.array([int(r["sensor"]) for r in rows]),
        np.array([[float(r[c]) for c in ("rx", "ry", "rz")] for r in rows]),
    )


# ------------------------------------------------------------------------------------ evaluation


def row_errors_t(model: MpemModel, data: Measurements, sensor_rotations: SensorRotations | None = None) -> np.ndarray:
    """Error vectors (N, 3) T: de-rotated reading minus model field (sensor axes applied if given)."""
    b_model, _ = model.field(data.positions_m, data.currents_a)
    meas = data.fields_t if sensor_rotations is None else sensor_rotations.derotate(data.sensor_ids, data.fields_t)
    return meas - b_model


def rms_error_mt(
    model: MpemModel, data: Measurements, sensor_rotations: SensorRotations | None = None,
    include_zero_current: bool = False,
) -> float:
    """RMS of the error vector norm (mT) over the rows with nonzero currents (all rows if asked)."""
    rows = np.ones(data.n_rows, bool) if include_zero_current else ~data.zero_current
    if not rows.any():
        raise ValueError("no measurement rows to evaluate")
    e = row_errors_t(model, data.select(rows), sensor_rotations)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))) * 1e3)


def rms_by_plate_mt(
    model: MpemModel, data: Measurements, sensor_rotations: SensorRotations | None = None
) -> dict[str, float]:
    """``rms_error_mt`` per plate, keyed by the plate height in mm (``"-28.8"``, ...)."""
    return {f"{h:g}": rms_error_mt(model, data.select(data.plate(h)), sensor_rotations) for h in data.plates_mm}


def field_disagreement(
    model: MpemModel, reference: MpemModel, distances_m: tuple[float, ...] = (0.437, 0.549),
    mpem_to_world: RigidTransform | None = None, grid_half_m: float = 0.03, grid_n: int = 5,
) -> dict[str, dict[str, float]]:
    """Relative difference ``‖A_model − A_ref‖_F / ‖A_ref‖_F`` of the field (b, 3×C) and gradient
    (g, 5×C) rows of the actuation matrix at world points ``z_W = d`` (distance from the coil cover;
    default frame ``z_W = 0.20 − y``): on the axis ``x_W = y_W = 0`` and mean / max over a
    grid_n × grid_n grid of ±grid_half_m in x_W, y_W."""
    w2m = (mpem_to_world or default_mpem_to_world(COVER_Y_M)).inverse()
    out: dict[str, dict[str, float]] = {}
    g = np.linspace(-grid_half_m, grid_half_m, grid_n)
    for d in distances_m:
        pts_w = np.vstack([[0.0, 0.0, d], [[x, y, d] for x in g for y in g]])
        pts = w2m.apply(pts_w)
        a, r = model.actuation_matrix(pts), reference.actuation_matrix(pts)
        rel_b = np.linalg.norm(a[:, :3] - r[:, :3], axis=(1, 2)) / np.linalg.norm(r[:, :3], axis=(1, 2))
        rel_g = np.linalg.norm(a[:, 3:] - r[:, 3:], axis=(1, 2)) / np.linalg.norm(r[:, 3:], axis=(1, 2))
        out[f"{d * 1000:.0f}mm"] = {
            "mpem_axis_point_m": [float(v) for v in pts[0]],
            "axis_rel_b": float(rel_b[0]), "axis_rel_g": float(rel_g[0]),
            "grid_mean_rel_b": float(rel_b[1:].mean()), "grid_max_rel_b": float(rel_b[1:].max()),
            "grid_mean_rel_g": float(rel_g[1:].mean()), "grid_max_rel_g": float(rel_g[1:].max()),
        }
    return out


# ----------------------------------------------------------------------------------------- fitting


@dataclass(frozen=True)
class FitResult:
    """A fitted model and how it was obtained."""

    model: MpemModel
    sensor_rotations: SensorRotations | None
    frame_translation_m: np.ndarray  # fitted plate-stack shift (folded into the sources)
    frame_rotvec: np.ndarray  # fitted plate-stack rotation, rad (folded into the sources)
    train_rms_mt: float
    n_evaluations: int
    time_s: float
    message: str
    history_rms_mt: list[float] = field(default_factory=list)  # all-row RMS at every evaluation
    plain_model: MpemModel | None = None  # with sensor_axes: the fit before any sensor rotation


def fit_frame(
    start: MpemModel, data: Measurements, b0_t: np.ndarray | None = None, max_shift_m: float = 0.03,
    max_rotation_rad: float = np.radians(5.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid correction of the measurement frame for fixed sources: (translation m, rotvec rad, b0 T)
    minimising ``Σ ‖Rᵀ b(R p + t) − b_meas‖²`` (the true position of a row is ``R p + t``), with the
    shift bounded to ±max_shift_m and the rotation vector to ±max_rotation_rad per axis."""
    b0 = offset_uniform_t(start) if b0_t is None else np.asarray(b0_t, dtype=float)
    start_nooff = MpemModel(start.coils, None, start.system_name, start.workspace_m)

    def res(x: np.ndarray) -> np.ndarray:
        r = Rotation.from_rotvec(x[3:6] * 0.01).as_matrix()
        p = data.positions_m @ r.T + x[:3] * POSITION_SCALE_M
        b, _ = start_nooff.field(p, data.currents_a)
        return ((b @ r + x[6:9] * OFFSET_SCALE_T - data.fields_t) / 1e-3).ravel()

    lim = np.r_[np.full(3, max_shift_m / POSITION_SCALE_M), np.full(3, max_rotation_rad / 0.01), np.full(3, np.inf)]
    x = least_squares(res, np.r_[np.zeros(6), b0 / OFFSET_SCALE_T], bounds=(-lim, lim), method="trf").x
    return x[:3] * POSITION_SCALE_M, x[3:6] * 0.01, x[6:9] * OFFSET_SCALE_T


def fold_frame(model: MpemModel, translation_m: np.ndarray, rotvec: np.ndarray, b0_t: np.ndarray) -> MpemModel:
    """The model seen from measurement coordinates ``p`` whose true position is ``R p + t``:
    sources ``s' = Rᵀ (s − t)``, moments ``m' = Rᵀ m``, with the uniform Offset ``b0`` (plate axes)."""
    order = max(c.order for c in model.coils)
    src = sources_from_model(model, order).transformed(Rotation.from_rotvec(rotvec).as_matrix(), translation_m)
    return model_from_sources(src, b0_t, model.system_name, model.workspace_m)


def _softplus(z: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, z)


def _softplus_inv(x: np.ndarray) -> np.ndarray:
    x = np.maximum(x, 1e-6)
    return np.where(x > 30.0, x, np.log(np.expm1(np.minimum(x, 30.0))))


def _fit_sources(
    problem: FitProblem, x0: np.ndarray, max_nfev: int, progress: ProgressFn | None, counter: list[int],
    history: list[float], solver: str = "lm", varpro: bool = False,
) -> tuple[np.ndarray, str]:
    """Minimise ‖residuals‖² over the source parameters.

    ``solver="lm"``: Levenberg–Marquardt (MINPACK) with the bounded coordinates (source y) mapped
    through ``x = lo + softplus(z)`` (unbounded z, x > lo); ``"trf"``: trust-region reflective with the
    bounds as such (uses a dense SVD per iteration).  ``varpro``: with the sensor rotations projected out.
    """
    res_fn = residuals_varpro if varpro else residuals
    jac_fn = jacobian_varpro if varpro else jacobian
    lo, hi = param_bounds(problem)
    x0 = np.clip(x0, lo + 1e-6, hi)
    bnd = np.isfinite(lo)

    def to_x(z: np.ndarray) -> np.ndarray:
        if solver != "lm":
            return z
        x = z.copy()
        x[bnd] = lo[bnd] + _softplus(z[bnd])
        return x

    def fun(z: np.ndarray) -> np.ndarray:
        r = res_fn(to_x(z), problem)
        counter[0] += 1
        history.append(problem.rms_mt(r))
        if progress is not None:
            progress(counter[0], history[-1])
        return r

    if solver == "lm":
        z0 = x0.copy()
        z0[bnd] = _softplus_inv(x0[bnd] - lo[bnd])

        def jac(z: np.ndarray) -> np.ndarray:
            j = jac_fn(to_x(z), problem)
            j[:, bnd] *= expit(z[bnd])  # d softplus / dz
            return j

        sol = least_squares(fun, z0, jac=jac, method="lm", x_scale="jac", max_nfev=max_nfev,
                            xtol=1e-8, ftol=1e-8, gtol=1e-8)
    elif solver in ("trf", "trf-lsmr"):
        sol = least_squares(
            fun, x0, jac=lambda x: jac_fn(x, problem), bounds=(lo, hi), method="trf", x_scale="jac",
            max_nfev=max_nfev, xtol=1e-8, ftol=1e-8, gtol=1e-8,
            tr_solver="lsmr" if solver == "trf-lsmr" else "exact",
        )
    else:
        raise ValueError(f"solver must be 'lm' or 'trf', got {solver!r}")
    return to_x(sol.x), str(sol.message)


def fit_mpem(
    data: Measurements, start_model: MpemModel, order: int = 1, sources_per_coil: int | None = 3,
    sensor_axes: bool = False, fit_frame_correction: bool = False, max_nfev: int = 100,
    min_source_y_m: float = COVER_Y_M, solver: str = "trf-lsmr", progress: ProgressFn | None = None,
) -> FitResult:
    """Fit an MPEM model of ``order`` (1 dipole … 3 octopole) to ``data``, starting from ``start_model``.

    1. (``fit_frame_correction``, off by default) rigid plate-stack correction with the start sources
       fixed (``fit_frame``), folded into the sources so the result stays in the measurement file's
       frame.  Once all positions are free it is redundant (same held-out error on the Navion data),
       and from a start far from the data it can lead the fit into a worse basin;
    2. all source positions (y ≥ ``min_source_y_m``), moments, ``B_n`` and the uniform ``Offset``
       field: bounded trust-region reflective least squares on the mT residuals (``"trf-lsmr"``,
       default: iterative sub-problem, no dense SVD; ``"trf"``: exact sub-problem) or
       Levenberg–Marquardt (``"lm"``, the y bound through a softplus map; it stops early on the
       variable-projection stage);
    3. (``sensor_axes``) from the step-2 result, the same fit with one rotation per sensor jointly,
       the rotations projected out (closed-form Kabsch inside the residual, Kaufman's variable
       projection Jacobian); another ``max_nfev`` evaluations.  (Alternating Kabsch and model fits
       converges far more slowly: block-coordinate descent on strongly coupled blocks.)
    """
    if data.n_rows == 0:
        raise ValueError("no measurement rows to fit")
    t0 = time.perf_counter()
    tpl = sources_from_model(start_model, order, sources_per_coil)
    b0 = offset_uniform_t(start_model)
    t_m, rv = np.zeros(3), np.zeros(3)
    if fit_frame_correction:
        start_packed = model_from_sources(tpl, b0, start_model.system_name)
        t_m, rv, b0 = fit_frame(start_packed, data, b0)
        tpl = tpl.transformed(Rotation.from_rotvec(rv).as_matrix(), t_m)  # b0 is already in plate axes
    x = params_from_sources(tpl, b0)
    counter, history = [0], []
    rot: SensorRotations | None = None
    problem = make_problem(data, tpl, None, min_source_y_m)
    x, msg = _fit_sources(problem, x, max_nfev, progress, counter, history, solver)
    lo_m, hi_m = data.positions_m.min(axis=0), data.positions_m.max(axis=0)
    workspace = tuple((float(a), float(b)) for a, b in zip(lo_m, hi_m, strict=True))
    plain = None
    if sensor_axes:
        plain = model_from_sources(*sources_from_params(x, tpl), start_model.system_name, workspace)
        if problem.point_sensor is None or problem.sensor_ids is None:
            raise ValueError("sensor axes need exactly one sensor per measurement point")
        x, msg = _fit_sources(problem, x, max_nfev, progress, counter, history, solver, varpro=True)
        rot = SensorRotations(problem.sensor_ids, Rotation.from_matrix(projected_rotations(x, problem)).as_rotvec())
    src, b0 = sources_from_params(x, tpl)
    model = model_from_sources(src, b0, start_model.system_name, workspace)
    return FitResult(
        model, rot, t_m, rv, rms_error_mt(model, data, rot), counter[0], time.perf_counter() - t0, msg, history,
        plain,
    )
