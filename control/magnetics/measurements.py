"""Hall-sensor field measurements of an eMNS and how well a field model explains them.

``Measurements`` holds the rows of a measurement file (sensor id, position in the MPEM frame (m),
coil currents (A), reading (T)); ``SensorRotations`` the optional small rotation of each sensor's
axes (``reading = R_s b_true``); the evaluation functions give error vectors and RMS errors (mT) of
a model, per plate, and the relative disagreement of two models' actuation matrices at distances
from the coil cover.  Used by the fit (``control.magnetics.calibration``) and ``emns calibrate``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from control.frames import RigidTransform, default_mpem_to_world
from control.magnetics.mpem import MpemModel

COVER_Y_M = 0.20  # MPEM y of the coil cover (data README)
ZERO_CURRENT_A = 1e-9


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
