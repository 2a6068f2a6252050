"""Running a multisine identification experiment, and reading/writing recorded ones.

``run_identification(apply_torque, cfg)`` drives any plant given as a function that applies
a commanded torque sequence (N m, one sample per ``cfg.dt_s``, about ``cfg.axis``) and returns
the measured angle sequence (rad, same length): the batch twin (``control.trials.
make_sysid_plant``), real hardware, or a known plant in the tests.  Recordings (``t_s,
tau_cmd_nm, angle_rad`` CSV, or a trial's ``timeseries.csv``) go through the same estimation,
so hardware data and twin data are analysed by the same code.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from tqdm import tqdm

from control.sysid.estimate import FrfEstimate, estimate_frf
from control.sysid.fit import ModelFit, fit_model
from control.sysid.multisine import SysidConfig, excited_lines, multisine_realisations

TorquePlant = Callable[[np.ndarray], np.ndarray]

# Trial timeseries columns per identified axis: β is driven by τ_x, α by τ_y (body frame).
TRIAL_COLUMNS = {"beta": ("tau_x_nm", "beta_deg"), "alpha": ("tau_y_nm", "alpha_deg")}


def excitation(cfg: SysidConfig) -> np.ndarray:
    """The full commanded torque, (M, periods, N) in N m: each realisation repeated for
    ``cfg.periods`` periods, plus ``cfg.operating_point_nm``."""
    one = multisine_realisations(cfg)
    return np.repeat(one[:, None, :], cfg.periods, axis=1) + cfg.operating_point_nm


def run_experiment(apply_torque: TorquePlant, cfg: SysidConfig, progress: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Apply every realisation (all ``cfg.periods`` periods in one call of ``apply_torque``,
    realisations in order; the plant may carry its state over between calls) and return the
    full commanded torque and measured angle, both (M, periods, N), transients included."""
    u_all = excitation(cfg)
    m, p, n = u_all.shape
    y_all = np.empty_like(u_all)
    for i in tqdm(range(m), desc=f"sysid {cfg.axis}", unit="realisation", disable=not progress):
        u_seq = u_all[i].reshape(p * n)
        y_seq = np.asarray(apply_torque(u_seq.copy()), dtype=float)
        if y_seq.shape != u_seq.shape:
            raise ValueError(f"apply_torque returned shape {y_seq.shape} for an input of shape {u_seq.shape}")
        if not np.all(np.isfinite(y_seq)):
            raise ValueError(f"apply_torque returned non-finite angles in realisation {i}")
        y_all[i] = y_seq.reshape(p, n)
    return u_all, y_all


def drop_transients(x_all: np.ndarray, cfg: SysidConfig) -> np.ndarray:
    """(M, periods, N) → (M, periods − transient_periods, N)."""
    return x_all[:, cfg.transient_periods:, :]


def run_identification(apply_torque: TorquePlant, cfg: SysidConfig, progress: bool = True
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The whole experiment on ``apply_torque``; returns (u, y), each (M, P, N) with the first
    ``cfg.transient_periods`` periods of every realisation dropped (P = kept periods)."""
    u_all, y_all = run_experiment(apply_torque, cfg, progress)
    return drop_transients(u_all, cfg), drop_transients(y_all, cfg)


def identify(u: np.ndarray, y: np.ndarray, cfg: SysidConfig) -> tuple[FrfEstimate, ModelFit]:
    """Estimation (BLA, σ_n, σ_nl) and model fit on steady-state data (M, P, N)."""
    est = estimate_frf(u, y, excited_lines(cfg), cfg.dt_s)
    return est, fit_model(est)


# ---------------------------------------------------------------------------------- recordings


def write_recording(path: Path, u_all: np.ndarray, y_all: np.ndarray, cfg: SysidConfig) -> None:
    """``path`` (CSV ``t_s, tau_cmd_nm, angle_rad``, all samples in order, transients included)
    and the sidecar ``path.with_suffix('.json')`` holding the experiment's ``SysidConfig``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    u_seq, y_seq = np.ravel(u_all), np.ravel(y_all)
    t = np.arange(u_seq.size) * cfg.dt_s
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "tau_cmd_nm", "angle_rad"])
        for row in zip(t, u_seq, y_seq, strict=True):
            w.writerow([f"{row[0]:.6f}", f"{row[1]:.9e}", f"{row[2]:.9e}"])
    path.with_suffix(".json").write_text(json.dumps(cfg.model_dump(), indent=2))


def _header_mapping(path: Path) -> dict[str, Any]:
    """Leading ``#`` comment lines of a CSV, parsed as YAML (e.g. ``# period_s: 10``)."""
    lines = []
    with path.open() as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            lines.append(line[1:])
    if not lines:
        return {}
    data = yaml.safe_load("".join(lines)) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the '#' header must be a YAML mapping of SysidConfig fields")
    return data


def load_recording(path: Path, base: SysidConfig, overrides: dict[str, Any] | None = None,
                   t0_s: float | None = None) -> tuple[np.ndarray, np.ndarray, SysidConfig]:
    """A recorded experiment as (u_all, y_all) of shape (M, periods, N), plus its config.

    The CSV has either ``t_s, tau_cmd_nm, angle_rad`` (angle in rad) or is a trial's
    ``timeseries.csv`` (``t_s``, ``tau_x_nm``/``tau_y_nm``, ``alpha_deg``/``beta_deg``; the
    axis decides: β ← τ_x, α ← τ_y).  The experiment layout (period_s, realisations, periods,
    …) comes from, in increasing priority: ``base``, a ``#`` YAML header in the CSV, the JSON
    sidecar ``path.with_suffix('.json')``, ``overrides``.  The sample period is taken from
    ``t_s``.  Samples before ``t0_s`` (sidecar/header key ``t0_s``; default: the first sample)
    are skipped; the next M × periods × N samples are the experiment."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"recording {path} does not exist")
    layout: dict[str, Any] = base.model_dump()
    layout.update(_header_mapping(path))
    sidecar = path.with_suffix(".json")
    if sidecar.is_file():
        side = json.loads(sidecar.read_text())
        if not isinstance(side, dict):
            raise ValueError(f"{sidecar}: must hold a JSON object of SysidConfig fields")
        layout.update(side.get("sysid", side))
    layout.update(overrides or {})
    t0_layout = layout.pop("t0_s", None)
    t0 = t0_s if t0_s is not None else t0_layout

    with path.open(newline="") as fh:
        rows = csv.reader(line for line in fh if not line.startswith("#"))
        header = [h.strip() for h in next(rows)]
        cols = {name: i for i, name in enumerate(header)}
        if {"t_s", "tau_cmd_nm", "angle_rad"} <= cols.keys():
            names, angle_scale = ("tau_cmd_nm", "angle_rad"), 1.0
        else:
            axis = layout.get("axis", base.axis)
            if axis not in TRIAL_COLUMNS:
                raise ValueError(f"axis must be alpha or beta (got {axis!r})")
            names, angle_scale = TRIAL_COLUMNS[axis], np.pi / 180.0
            missing = [c for c in ("t_s", *names) if c not in cols]
            if missing:
                raise ValueError(f"{path}: neither a sysid recording (t_s, tau_cmd_nm, angle_rad) nor a "
                                 f"trial timeseries for axis {axis} (missing {', '.join(missing)}); "
                                 f"columns: {', '.join(header)}")
        idx = [cols["t_s"], cols[names[0]], cols[names[1]]]
        try:
            data = np.array([[float(r[i]) for i in idx] for r in rows if r], dtype=float)
        except (ValueError, IndexError) as exc:
            raise ValueError(f"{path}: unreadable number in columns t_s, {names[0]}, {names[1]}: {exc}") from exc
    if data.shape[0] < 4:
        raise ValueError(f"{path}: too few samples ({data.shape[0]})")
    t, tau, ang = data[:, 0], data[:, 1], data[:, 2] * angle_scale
    dts = np.diff(t)
    dt = float(np.median(dts))
    if dt <= 0 or np.max(np.abs(dts - dt)) > 0.01 * dt:
        raise ValueError(f"{path}: t_s is not uniformly sampled (median step {dt:g} s, worst deviation "
                         f"{np.max(np.abs(dts - dt)):g} s)")
    layout["dt_s"] = float(np.round(dt, 9))
    cfg = SysidConfig.model_validate(layout)
    start = 0 if t0 is None else int(np.searchsorted(t, float(t0) - 0.5 * dt))
    n_need = cfg.realisations * cfg.periods * cfg.samples_per_period
    if t.size - start < n_need:
        raise ValueError(f"{path}: {t.size - start} samples from t0 = {t[min(start, t.size - 1)]:g} s, but "
                         f"{cfg.realisations} realisations × {cfg.periods} periods × "
                         f"{cfg.samples_per_period} samples = {n_need} are needed")
    if not (np.all(np.isfinite(tau[start:start + n_need])) and np.all(np.isfinite(ang[start:start + n_need]))):
        raise ValueError(f"{path}: NaN in the torque or angle within the experiment window")
    shape = (cfg.realisations, cfg.periods, cfg.samples_per_period)
    u_all = tau[start:start + n_need].reshape(shape)
    y_all = ang[start:start + n_need].reshape(shape)
    _check_excitation(u_all, cfg, path)
    return u_all, y_all, cfg


def _check_excitation(u_all: np.ndarray, cfg: SysidConfig, path: Path) -> None:
    """The recorded torque must carry its power on the configured lines (layout check)."""
    spec = np.abs(np.fft.rfft(drop_transients(u_all, cfg), axis=-1)) ** 2
    spec[..., 0] = 0.0
    frac = spec[..., excited_lines(cfg)].sum() / max(spec.sum(), 1e-300)
    if frac < 0.5:
        raise ValueError(f"{path}: only {100 * frac:.0f} % of the torque's power lies on the configured "
                         f"multisine lines: period_s / realisations / periods / t0_s / line selection "
                         f"do not match the recording")
