"""Trial metrics and outputs (docs/architecture.md §7.2): ``metrics.json``, ``timeseries.csv``,
``figure.png`` from the per-period rows of a trial (``TIMESERIES_COLUMNS``, one row per control
period, built by ``control.trials.frame_to_row``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from control.trials import TrialSpec

TIMESERIES_COLUMNS = [
    "t_s", "alpha_deg", "beta_deg", "alpha_ref_deg", "beta_ref_deg",
    "i0_a", "i1_a", "i2_a", "i0_meas_a", "i1_meas_a", "i2_meas_a", "i0_pinv_a", "i1_pinv_a", "i2_pinv_a",
    "b_x_t", "b_y_t", "b_z_t", "tau_x_nm", "tau_y_nm", "residual_rel", "clip_residual_rel",
    "constraint_active", "pinv_violation", "pose_valid", "state",
    "field_dipole_deg", "force_moment_ratio", "alpha_true_deg", "beta_true_deg", "compute_ms",
    "disturbance_period_s", "compensation_engaged", "cardiac_phase_true", "heart_period_true_s",
    "respiratory_period_s", "respiratory_engaged", "respiratory_phase_true",
]


def _series(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=float)


def compute_metrics(rows: list[dict], spec: TrialSpec, loop: dict) -> dict:
    """The metrics of docs/architecture.md §7.2 (RMSE over the last ``rmse_periods`` reference periods)."""
    if not rows:
        raise ValueError("trial produced no samples")
    t = _series(rows, "t_s")
    period = spec.reference.period_s()
    window = t >= (t[-1] - spec.rmse_periods * period)
    if spec.controller == "manual":
        window = np.ones_like(t, dtype=bool)
    rmse = {}
    rmse_true = {}
    for ax in ("alpha", "beta"):
        e = _series(rows, f"{ax}_deg")[window] - _series(rows, f"{ax}_ref_deg")[window]
        rmse[ax] = float(np.sqrt(np.nanmean(e**2))) if np.isfinite(e).any() else None
        et = _series(rows, f"{ax}_true_deg")[window] - _series(rows, f"{ax}_ref_deg")[window]
        rmse_true[ax] = float(np.sqrt(np.nanmean(et**2))) if np.isfinite(et).any() else None
    i = np.column_stack([_series(rows, f"i{k}_a") for k in range(3)])
    i_pinv = np.column_stack([_series(rows, f"i{k}_pinv_a") for k in range(3)])
    active = _series(rows, "constraint_active") > 0.5
    res = _series(rows, "residual_rel")
    clip = _series(rows, "clip_residual_rel")
    fda = _series(rows, "field_dipole_deg")
    fmr = _series(rows, "force_moment_ratio")
    norm = np.linalg.norm(i, axis=1)
    driving = np.array([r["state"] == "running" for r in rows])

    def stat(fn, a: np.ndarray):
        return float(fn(a)) if a.size else None

    limit = spec.current_limit_a
    return {
        "name": spec.name,
        "controller": spec.controller,
        "allocation": spec.allocation,
        "samples": len(rows),
        "duration_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        "rmse_deg": rmse,
        "rmse_true_deg": rmse_true,
        "max_abs_current_a": float(np.abs(i).max()),
        "mean_current_norm_a": float(norm[window].mean()),
        "constraint_active_fraction": float(active.mean()),
        "torque_residual_rel_max_active": stat(np.max, res[active]),
        "torque_residual_rel_median_active": stat(np.median, res[active]),
        "torque_residual_rel_median_inactive": stat(np.median, res[~active & driving]),
        "clip_residual_rel_median_active": stat(np.median, clip[active]),
        "clip_residual_rel_max_active": stat(np.max, clip[active]),
        "pinv_violation_fraction": float((np.abs(i_pinv).max(axis=1) > limit * (1 + 1e-9))[driving].mean())
        if driving.any() else 0.0,
        "field_dipole_deg_min_active": stat(np.min, fda[active]),
        "field_dipole_deg_median_inactive": stat(np.median, fda[~active & driving]),
        "force_moment_ratio_max": stat(np.max, fmr[driving]),
        "force_moment_ratio_median": stat(np.median, fmr[driving]),
        "pose_valid_fraction": float(_series(rows, "pose_valid").mean()),
        "running_fraction": float(driving.mean()),
        "loop": loop,
    }


def write_outputs(out_dir: Path, spec: TrialSpec, rows: list[dict], metrics: dict) -> dict:
    """metrics.json, timeseries.csv, figure.png in ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"metrics": out_dir / "metrics.json", "timeseries": out_dir / "timeseries.csv",
             "figure": out_dir / "figure.png", "spec": out_dir / "spec.json"}
    paths["metrics"].write_text(json.dumps(metrics, indent=2))
    paths["spec"].write_text(spec.model_dump_json(indent=2))
    with paths["timeseries"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TIMESERIES_COLUMNS)
        w.writerows([r.get(k, "") for k in TIMESERIES_COLUMNS] for r in rows)
    from control.trial_figures import trial_figure

    trial_figure(rows, spec, paths["figure"])
    if (out_dir / "recording.mcap").exists():
        paths["recording"] = out_dir / "recording.mcap"
    return {k: str(v) for k, v in paths.items()}
