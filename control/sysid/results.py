"""The identification's output directory: ``params.json``, ``frf.csv`` (and ``bode.png``, drawn
by ``control.sysid.plots``).

``params.json``: the fitted ``K_rad_per_nm``, ``f0_hz``, ``damping``, ``delay_s`` (effective,
including the ZOH half sample; ``delay_zoh_corrected_s`` without it), ``bandwidth_hz``, each
with its standard error ``*_se``, ``sigma_ratio_median`` (median over lines of σ̂_nl/σ̂_n;
≈ 1 for a linear plant, ≫ 1 under nonlinear distortion), the crest factors, the experiment
config and where the data came from.  ``frf.csv``: ``freq_hz, g_bla_re, g_bla_im, sigma_n,
sigma_nl`` (G in rad/(N m)).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from control.sysid.estimate import FrfEstimate
from control.sysid.fit import ModelFit, zoh_corrected_delay_s
from control.sysid.multisine import SysidConfig, crest_factor

FRF_COLUMNS = ("freq_hz", "g_bla_re", "g_bla_im", "sigma_n", "sigma_nl")


def params_dict(est: FrfEstimate, fit: ModelFit, cfg: SysidConfig, u_period: np.ndarray,
                meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``params.json`` mapping; ``u_period`` is (M, N), one period of each realisation's
    applied torque (for the crest factors)."""
    cf = crest_factor(u_period)
    out: dict[str, Any] = dict(meta or {})
    out.update(fit.as_dict())
    out.update({
        "delay_zoh_corrected_s": zoh_corrected_delay_s(fit.delay_s, cfg.dt_s),
        "sigma_ratio_median": est.sigma_ratio_median,
        "crest_factor": float(np.max(cf)),
        "crest_factors": [float(c) for c in cf],
        "n_lines": int(est.lines.size),
        "n_realisations": est.n_realisations,
        "n_periods_kept": est.n_periods,
        "covariance_k_f0_d_td": fit.covariance.tolist(),
        "config": cfg.model_dump(),
    })
    return out


def write_results(out_dir: Path, est: FrfEstimate, fit: ModelFit, cfg: SysidConfig, u_period: np.ndarray,
                  meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write ``params.json`` and ``frf.csv`` into ``out_dir``; returns the params mapping."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    params = params_dict(est, fit, cfg, u_period, meta)
    (out_dir / "params.json").write_text(json.dumps(params, indent=2))
    with (out_dir / "frf.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(FRF_COLUMNS)
        for f, g, sn, snl in zip(est.freq_hz, est.g_bla, est.sigma_n, est.sigma_nl, strict=True):
            w.writerow([f"{f:.6f}", f"{g.real:.9e}", f"{g.imag:.9e}", f"{sn:.9e}", f"{snl:.9e}"])
    return params


def load_results(out_dir: Path) -> tuple[dict[str, Any], np.ndarray]:
    """``(params, frf)`` of an earlier output directory; ``frf`` is (F, 5) in ``FRF_COLUMNS``
    order."""
    out_dir = Path(out_dir)
    p_json, p_csv = out_dir / "params.json", out_dir / "frf.csv"
    if not (p_json.is_file() and p_csv.is_file()):
        raise ValueError(f"{out_dir} is not an identification output (needs params.json and frf.csv)")
    params = json.loads(p_json.read_text())
    frf = np.loadtxt(p_csv, delimiter=",", skiprows=1, ndmin=2)
    if frf.shape[1] != len(FRF_COLUMNS):
        raise ValueError(f"{p_csv}: expected columns {', '.join(FRF_COLUMNS)}")
    return params, frf


# Largest standard errors a fit may have before gains are designed from it.
MAX_REL_SE = {"K_rad_per_nm": 0.10, "f0_hz": 0.10, "damping": 0.30}
MAX_DELAY_SE_S = 0.005
MAX_SIGMA_RATIO = 10.0


def fit_problems(params: dict[str, Any]) -> list[str]:
    """Why a fit (``params.json`` mapping) is too poor to design gains from; empty when it is fine.

    Relative standard errors above ``MAX_REL_SE``, a delay standard error above 5 ms, or a median
    σ̂_nl/σ̂_n above 10 (the response is dominated by nonlinear distortion, not the linear part)."""
    out = []
    for key, lim in MAX_REL_SE.items():
        v, se = params.get(key), params.get(f"{key}_se")
        if v is None or se is None or not np.isfinite(se) or abs(se) > lim * abs(v):
            out.append(f"poor fit: {key} = {v} ± {se} (more than {100 * lim:.0f} %)")
    se = params.get("delay_s_se")
    if se is None or not np.isfinite(se) or se > MAX_DELAY_SE_S:
        out.append(f"poor fit: delay_s standard error {se} s (more than {1e3 * MAX_DELAY_SE_S:g} ms)")
    ratio = params.get("sigma_ratio_median")
    if ratio is not None and ratio > MAX_SIGMA_RATIO:
        out.append(f"poor fit: median sigma_nl/sigma_n = {ratio:.3g} (nonlinear distortion dominates)")
    return out
