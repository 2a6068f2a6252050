"""The MPEM calibration fit as a least-squares problem: sources ↔ scaled parameters, the
residuals of the measured readings and their analytic Jacobians, with the sensor axes either fitted
jointly or projected out in closed form (variable projection).  The fit procedures that use them
are in ``control.magnetics.calibration``.

Parameterisation (scaled so that every entry is O(1) for ``least_squares``): per source its position in
cm, its dipole moment vector ``m = B_1 z`` in units of ``MOMENT_SCALE`` (direction ``z = m/|m|``,
``B_1 = |m|``) and, for order > 1, ``B_n`` in units of ``MOMENT_SCALE · (0.1 m)^(n−1)``; then the uniform
offset field in mT.  The ``Offset`` coil is written as a single dipole source far behind the coils
(``OFFSET_SOURCE_POSITION_M``, y = 1 km) whose field at the workspace is the fitted uniform field to
about 1e-3 relative; ``load_mpem`` reads it as the ``Offset`` coil.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.magnetics.measurements import (
    COVER_Y_M,
    Measurements,
    SensorRotations,
)
from control.magnetics.mpem import MAX_ORDER, OFFSET_COIL, CoilSources, MpemModel

MOMENT_SCALE = 1.0e-5  # T m^3 / A, a typical Navion source dipole
LENGTH_SCALE_M = 0.1  # scale of B_n for n > 1: MOMENT_SCALE · LENGTH_SCALE^(n−1)
POSITION_SCALE_M = 0.01  # positions in cm
OFFSET_SCALE_T = 1.0e-3  # the uniform offset in mT
OFFSET_SOURCE_POSITION_M = np.array([0.0, 1000.0, 0.0])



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
