"""Fitting an MPEM field model to Hall-sensor field measurements (``emns calibrate``).

The measured reading of sensor ``s`` at position ``p`` (MPEM frame, m) for coil currents ``i`` (A) is
modelled as

    b_meas = R_s (Σ_c A_c(p) i_c + b_off(p)),

with ``A_c`` the MPEM field per ampere of coil ``c`` (paper Eq. current_to_field, docs/architecture.md §2), ``b_off``
the current-independent ``Offset`` coil and ``R_s`` an optional small rotation of each sensor's axes
(``--sensor-axes``).  Units: positions m, fields T, currents A; errors are reported in mT as the RMS of
the vector error norm over rows.

Fitted models live in the frame of the measurement file (= the MPEM frame of the start calibration,
per the data README).  An optional rigid correction of the measurement frame (the plates'
placement) is fitted first with the start sources held fixed and is then folded into the sources
(``s' = Rᵀ(s − t)``, ``m' = Rᵀ m``), so the written model keeps that frame's meaning.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.special import expit

from control.magnetics.fit_problem import (
    OFFSET_SCALE_T,
    POSITION_SCALE_M,
    FitProblem,
    jacobian,
    jacobian_varpro,
    make_problem,
    model_from_sources,
    offset_uniform_t,
    param_bounds,
    params_from_sources,
    projected_rotations,
    residuals,
    residuals_varpro,
    sources_from_model,
    sources_from_params,
)
from control.magnetics.measurements import (
    COVER_Y_M,
    Measurements,
    SensorRotations,
    rms_error_mt,
)
from control.magnetics.mpem import MpemModel

ProgressFn = Callable[[int, float], None]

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
