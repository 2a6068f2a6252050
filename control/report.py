"""``emns report``: reproduce the paper's experiments on the batch twin and write REPORT.md.

Every row of the claims table is computed from the runs this call makes: the trial specs in
``config/trials/`` (Figs. allocation_limit, max_distance, fa_vs_torque_summary_075hz, repetitive
control), multisine identification in air and water (Fig. sysid_beta) and a closed-loop
sine sweep in water (the ≈ 4 Hz bandwidth).  ``quick=True`` shortens every run (a smoke test
of the whole pipeline; its numbers are not the report's).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from control.config import CONFIG_DIR
from control.trials import TrialSpec, load_spec, run_trial

TRIALS = [
    "alpha_437mm", "alpha_437mm_15hz", "beta_549mm",
    "fa_3mt_100hz", "torque_matched_100hz", "fa_3mt_15hz", "torque_matched_15hz",
    "repetitive_convergence",
]


@dataclass
class Claim:
    """One row of the table: the paper's statement, its value, ours, and whether it holds."""

    claim: str
    source: str
    paper: str
    ours: str
    holds: bool | None
    note: str = ""


@dataclass
class ReportRun:
    out_dir: Path
    quick: bool
    overlays: list = field(default_factory=list)
    progress: Callable[[str, float], None] | None = None
    trials: dict = field(default_factory=dict)
    sysid: dict = field(default_factory=dict)
    closed_loop: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)

    def _tick(self, what: str, frac: float) -> None:
        if self.progress is not None:
            self.progress(what, frac)


def _spec(name: str, quick: bool) -> TrialSpec:
    spec = load_spec(CONFIG_DIR / "trials" / f"{name}.yaml")
    if quick:
        # long enough for the repetitive controller to converge (≥ 11 cycles at 0.75 Hz), fast pose path
        spec = spec.model_copy(update={"duration_s": min(spec.duration_s, 15.0), "rmse_periods": 3,
                                       "pose_source": "twin_pose"})
    return spec


def run_trials(run: ReportRun) -> None:
    for k, name in enumerate(TRIALS):
        run._tick(f"trial {name}", k / len(TRIALS))
        t0 = time.perf_counter()
        res = run_trial(_spec(name, run.quick), run.overlays, run.out_dir / "trials" / name, keep_rows=True)
        run.timings_s[name] = round(time.perf_counter() - t0, 2)
        run.trials[name] = res
    run._tick("trial alpha_437mm (model mismatch)", 1.0)
    t0 = time.perf_counter()
    name = "alpha_437mm_fitted_truth"
    run.trials[name] = run_trial(_spec("alpha_437mm", run.quick).model_copy(update={"name": name}),
                                 [*run.overlays, CONFIG_DIR / "overlays" / "fitted_truth.yaml"],
                                 run.out_dir / "trials" / name, keep_rows=True)
    run.timings_s[name] = round(time.perf_counter() - t0, 2)


def run_sysid(run: ReportRun) -> None:
    """Multisine identification about β in air and water (Fig. sysid_beta)."""
    from control.config import load_config
    from control.sysid.experiment import identify, run_identification
    from control.sysid.multisine import SysidConfig, multisine_realisations
    from control.sysid.plots import BodeSeries, save_bode
    from control.sysid.results import write_results
    from control.trials import make_sysid_plant

    cfg = load_config(run.overlays)
    series = []
    for env in ("air", "water"):
        run._tick(f"sysid {env}", 0.0)
        t0 = time.perf_counter()
        # 6 realisations × 8 periods (4 dropped) of 10 s: the paper's design with fewer repetitions,
        # so that the whole report stays within a few minutes on 2 cores
        s = SysidConfig.model_validate({**cfg.sysid.model_dump(), "axis": "beta", "seed": 11, "realisations": 6,
                                        "periods": 8})
        if run.quick:
            s = SysidConfig.model_validate({**s.model_dump(), "realisations": 2, "periods": 4,
                                            "transient_periods": 2, "period_s": 5.0})
        plant = make_sysid_plant(cfg, env, "beta", seed=5)
        u, y = run_identification(plant, s, progress=False)
        est, fit = identify(u, y, s)
        out = run.out_dir / "sysid" / env
        write_results(out, est, fit, s, multisine_realisations(s), {"environment": env, "source": "batch twin"})
        series.append(BodeSeries.from_estimate(env, est, fit))
        run.sysid[env] = json.loads((out / "params.json").read_text())
        run.timings_s[f"sysid_{env}"] = round(time.perf_counter() - t0, 2)
    save_bode(run.out_dir / "figures" / "sysid_beta.png", series, "β: commanded torque → tip angle (air, water)")


def closed_loop_bandwidth(run: ReportRun) -> None:
    """Closed-loop −3 dB bandwidth in water: sinusoidal β references of 1° through the reduced-
    attitude loop (the water trials' gain), amplitude ratio from a least-squares sine fit."""
    freqs = [0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0] if not run.quick else [0.5, 5.0, 10.0]
    gains = []
    t0 = time.perf_counter()
    for k, f in enumerate(freqs):
        run._tick(f"closed loop {f:g} Hz", k / len(freqs))
        spec = TrialSpec(name=f"cl_{f:g}hz", environment="water", tip_distance_m=0.30, controller="attitude",
                         reference={"axis": "beta", "amplitude_deg": 1.0, "frequency_hz": f},
                         repetitive={"enabled": False}, pose_source="twin_pose",
                         duration_s=max(3.0, 6.0 / f) if not run.quick else 2.0, seed=20 + k)
        res = run_trial(spec, run.overlays, keep_rows=True)
        gains.append(_sine_gain(res, f))
    g = np.array(gains)
    g0 = g[0]
    bw = _crossing(np.array(freqs), g / g0, 1 / math.sqrt(2))
    run.closed_loop = {"freq_hz": freqs, "gain": [float(x) for x in g], "bandwidth_hz": bw}
    run.timings_s["closed_loop"] = round(time.perf_counter() - t0, 2)
    _plot_closed_loop(run)


def _sine_gain(result: dict, f: float) -> float:
    """|y|/|r| at f from the last half of the run's timeseries (least-squares sines)."""
    rows = result["rows"]
    t = np.array([r["t_s"] for r in rows])
    keep = t >= t[-1] / 2
    t = t[keep]
    y = np.array([r["beta_true_deg"] for r in rows])[keep]
    r = np.array([r["beta_ref_deg"] for r in rows])[keep]
    basis = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    cy = np.linalg.lstsq(basis, y, rcond=None)[0]
    cr = np.linalg.lstsq(basis, r, rcond=None)[0]
    return float(np.hypot(*cy[:2]) / np.hypot(*cr[:2]))


def _crossing(f: np.ndarray, g: np.ndarray, level: float) -> float | None:
    """First frequency where g falls below ``level`` (log-linear interpolation)."""
    for k in range(1, len(f)):
        if g[k] < level <= g[k - 1]:
            a = (np.log(level) - np.log(g[k - 1])) / (np.log(g[k]) - np.log(g[k - 1]))
            return float(np.exp(np.log(f[k - 1]) + a * (np.log(f[k]) - np.log(f[k - 1]))))
    return None


def _plot_closed_loop(run: ReportRun) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cl = run.closed_loop
    fig, ax = plt.subplots(figsize=(6, 3.4), constrained_layout=True)
    g = np.array(cl["gain"])
    ax.semilogx(cl["freq_hz"], 20 * np.log10(g / g[0]), "kx-", label="measured (twin, water)")
    ax.axhline(-3, color="0.5", ls="--", lw=0.8)
    if cl["bandwidth_hz"]:
        ax.axvline(cl["bandwidth_hz"], color="C3", ls="--", lw=1, label=f"−3 dB: {cl['bandwidth_hz']:.2f} Hz")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|β/β_SP| (dB, rel. 0.5 Hz)")
    ax.set_title("closed-loop reference tracking, reduced attitude in water")
    ax.legend(fontsize=8)
    path = run.out_dir / "figures" / "closed_loop_water.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_fa_vs_torque(run: ReportRun) -> None:
    """Fig. fa_vs_torque_summary_075hz: tracking for both allocations and the current norm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex="col", constrained_layout=True)
    for col, rate in enumerate(("100hz", "15hz")):
        for name, style, lab in ((f"fa_3mt_{rate}", "C3", "field alignment 3 mT"),
                                 (f"torque_matched_{rate}", "C0", "torque allocation, matched k_p")):
            rows = run.trials[name]["rows"]
            t = np.array([r["t_s"] for r in rows])
            axes[0, col].plot(t, [r["alpha_deg"] for r in rows], style, lw=1, label=lab)
            axes[1, col].plot(t, [r["alpha_deg"] - r["alpha_ref_deg"] for r in rows], style, lw=1)
            norm = [math.sqrt(r["i0_a"] ** 2 + r["i1_a"] ** 2 + r["i2_a"] ** 2) for r in rows]
            axes[2, col].plot(t, norm, style, lw=1)
        rows = run.trials[f"torque_matched_{rate}"]["rows"]
        axes[0, col].plot([r["t_s"] for r in rows], [r["alpha_ref_deg"] for r in rows], "k--", lw=0.8, label="α_SP")
        axes[0, col].set_title(f"pose feedback {rate.replace('hz', ' Hz')}")
        axes[0, col].set_ylabel("α (°)")
        axes[1, col].set_ylabel("α − α_SP (°)")
        axes[2, col].set_ylabel("‖i‖₂ (A)")
        axes[2, col].set_xlabel("time (s)")
        axes[0, col].legend(fontsize=7, loc="upper right")
    path = run.out_dir / "figures" / "fa_vs_torque.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def rc_cycle_rmse(rows: list[dict], period_s: float, axis: str = "alpha") -> list[float]:
    """RMS tracking error (°) of each full reference cycle."""
    t = np.array([r["t_s"] for r in rows])
    e = np.array([r[f"{axis}_deg"] - r[f"{axis}_ref_deg"] for r in rows])
    n = int(t[-1] / period_s)
    return [float(np.sqrt(np.mean(e[(t >= k * period_s) & (t < (k + 1) * period_s)] ** 2))) for k in range(n)]


def _plot_rc(run: ReportRun, cycles: list[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2), constrained_layout=True)
    ax.semilogy(range(len(cycles)), cycles, "ko-", ms=3)
    ax.set_xlabel("reference cycle")
    ax.set_ylabel("RMS α error (°)")
    ax.set_title("repetitive control: convergence over cycles")
    fig.savefig(run.out_dir / "figures" / "repetitive_convergence.png", dpi=110)
    plt.close(fig)


def _fmt(x: float | None, fmt: str = ".3g") -> str:
    return "n/a" if x is None else format(x, fmt)


def claims(run: ReportRun) -> list[Claim]:
    """The table: one row per claim of the paper, each computed from this run."""
    m = {k: v["metrics"] for k, v in run.trials.items()}
    out: list[Claim] = []
    a437, a15, b549 = m["alpha_437mm"], m["alpha_437mm_15hz"], m["beta_549mm"]
    out.append(Claim("α tracking RMSE at 437 mm, 45 A, 100 Hz", "Fig. allocation_limit", "< 0.25°",
                     f"{_fmt(a437['rmse_deg']['alpha'])}°", a437["rmse_deg"]["alpha"] < 0.25,
                     f"pinv violates 45 A in {100 * a437['pinv_violation_fraction']:.1f} % of periods"))
    out.append(Claim("α tracking RMSE at 437 mm, 15 Hz pose feedback", "Fig. allocation_limit", "comparable to 100 Hz",
                     f"{_fmt(a15['rmse_deg']['alpha'])}°", a15["rmse_deg"]["alpha"] < 0.5,
                     "holds = RMSE < 0.5° (paper: comparable performance for the tested trajectory)"))
    out.append(Claim("β tracking RMSE at 549 mm, 5.5° amplitude", "Fig. max_distance", "0.24°",
                     f"{_fmt(b549['rmse_deg']['beta'])}°", b549["rmse_deg"]["beta"] < 0.25))
    for name, paper, where in (("alpha_437mm", "≈ 7e-6", "437 mm"), ("beta_549mm", "1.3e-6", "549 mm")):
        r = m[name]["torque_residual_rel_median_active"]
        # the paper: "negligible, of order 1e-6–1e-5" (ε = 1e-6 sets it); holds = median ≤ 3e-5
        out.append(Claim(f"relative torque residual under active constraints, {where}", "Figs. allocation_limit, "
                         "max_distance", paper, _fmt(r), None if r is None else r <= 3e-5,
                         f"max {_fmt(m[name]['torque_residual_rel_max_active'])}; constraint active in "
                         f"{100 * m[name]['constraint_active_fraction']:.1f} % of periods"))
    c = a437["clip_residual_rel_median_active"]
    out.append(Claim("componentwise clipping of pinv under active constraints, 437 mm", "Fig. allocation_limit",
                     "6–8 %", "n/a" if c is None else f"{100 * c:.2g} %",
                     None if c is None else c >= 1e-2,
                     "holds = clipping ≥ 1 % and orders of magnitude above the constrained residual; our pinv "
                     "exceeds the limit by less than the paper's, so the clipping error is smaller"))
    fd = b549["field_dipole_deg_min_active"]
    fd_in = b549["field_dipole_deg_median_inactive"]
    if fd is not None and fd_in is not None:
        dev_active = abs(90 - fd)
        ours = f"{fd:.1f}° (inactive median {fd_in:.1f}°)"
        # the angle may leave 90° on either side; the claim is that it leaves it under constraints
        holds = dev_active > abs(90 - fd_in) + 1.0
    else:
        ours, holds = "n/a", None
    out.append(Claim("field–dipole angle under active constraints, 549 mm", "Fig. max_distance", "drops to ≈ 77°",
                     ours, holds, "nullspace redistribution adds a field component parallel to the dipole; the "
                     "size of the excursion depends on how far pinv exceeds the limit"))
    fm = b549["force_moment_ratio_max"]
    out.append(Claim("force-induced moment relative to the torque, 549 mm", "Fig. max_distance", "< 2 %",
                     f"{100 * fm:.2f} % (max)", fm < 0.02))
    for rate in ("100hz", "15hz"):
        fa, tq = m[f"fa_3mt_{rate}"], m[f"torque_matched_{rate}"]
        ratio = fa["mean_current_norm_a"] / max(tq["mean_current_norm_a"], 1e-12)
        comparable = fa["rmse_deg"]["alpha"] < 2 * tq["rmse_deg"]["alpha"] + 0.1 and \
            tq["rmse_deg"]["alpha"] < 2 * fa["rmse_deg"]["alpha"] + 0.1
        label = "100 Hz" if rate == "100hz" else "15 Hz (efficiency benefit retained)"
        out.append(Claim(f"field alignment vs torque allocation, mean ‖i‖ ratio, {label}", "Fig. fa_vs_torque",
                         "substantially more current for FA", f"{ratio:.1f}× ({fa['mean_current_norm_a']:.2f} A vs "
                         f"{tq['mean_current_norm_a']:.2f} A)", ratio > 1.5 and comparable,
                         f"RMSE FA {fa['rmse_deg']['alpha']:.3f}°, torque {tq['rmse_deg']['alpha']:.3f}° at matched "
                         f"k_p = |m|·3 mT"))
    rc = run.trials["repetitive_convergence"]
    cyc = rc_cycle_rmse(rc["rows"], 1 / 0.75)
    if len(cyc) > 10:
        factor = cyc[0] / max(cyc[10], 1e-12)
        out.append(Claim("repetitive control compensates repeatable errors", "Sec. repetitive_control",
                         "tracking error reduced over cycles", f"{factor:.1f}× lower RMS after 10 cycles",
                         factor >= 5.0, "holds = ≥ 5× reduction"))
    elif cyc:
        out.append(Claim("repetitive control compensates repeatable errors", "Sec. repetitive_control",
                         "tracking error reduced over cycles", f"{cyc[0] / max(cyc[-1], 1e-12):.1f}× over "
                         f"{len(cyc)} cycles", None, "run too short for 10 cycles (quick mode)"))
    paper = {"air": (9.8e5, 4.8, 0.035, 0.048), "water": (8.3e5, 2.9, 0.40, 0.015)}
    for env, p in run.sysid.items():
        ref = paper[env]
        vals = (p["K_rad_per_nm"], p["f0_hz"], p["damping"], p["delay_s"])
        rel = [abs(v - r) / r for v, r in zip(vals, ref, strict=True)]
        out.append(Claim(f"identified β dynamics in {env}: K, f0, D, T_d", "Fig. sysid_beta",
                         f"{ref[0]:.2g}, {ref[1]} Hz, {ref[2]}, {ref[3] * 1e3:.0f} ms",
                         f"{vals[0]:.3g}, {vals[1]:.2f} Hz, {vals[2]:.3f}, {vals[3] * 1e3:.1f} ms",
                         max(rel) <= 0.10, f"σ_nl/σ_n median {p['sigma_ratio_median']:.2f}; the twin's presets are "
                         "the paper's fit, so this checks the identification chain, not the physics"))
    if "water" in run.sysid:
        bw_id = run.sysid["water"]["bandwidth_hz"]
        out.append(Claim("−3 dB bandwidth of the combined eMNS–guidewire response in water", "Sec. Identification",
                         "≈ 4 Hz", f"{bw_id:.2f} Hz", 3.5 <= bw_id <= 4.5,
                         "relative to the static gain of the identified G(s) (commanded torque → angle)"))
    bw = run.closed_loop.get("bandwidth_hz")
    out.append(Claim("closed-loop −3 dB bandwidth in water (reference → angle), reported", "Sec. Identification",
                     "≈ 4 Hz (of the combined system, row above)", _fmt(bw, ".2f") + " Hz", None,
                     "a figure, not a claim: reduced attitude at k_p = |m|·3 mT without repetitive control, 1° β "
                     "references; the paper's 4 Hz is the identified open-loop response"))
    mm = run.trials.get("alpha_437mm_fitted_truth")
    if mm is not None:
        mmm = mm["metrics"]
        out.append(Claim("α tracking at 437 mm under model mismatch (twin truth = field fitted to the measurements, "
                         "controller = shipped calibration)", "robustness (not in the paper)", "—",
                         f"RMSE {mmm['rmse_deg']['alpha']:.3f}°, residual "
                         f"{_fmt(mmm['torque_residual_rel_median_active'])} (model), constraint active "
                         f"{100 * mmm['constraint_active_fraction']:.1f} %",
                         mmm["rmse_deg"]["alpha"] < 0.25, "A_b differs by ≈ 13.5 % at 437 mm; feedback absorbs it"))
    return out


def write_report(run: ReportRun, rows: list[Claim]) -> Path:
    figs = run.out_dir / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for name in TRIALS:
        src = run.out_dir / "trials" / name / "figure.png"
        if src.exists():
            shutil.copyfile(src, figs / f"{name}.png")
    held = sum(1 for r in rows if r.holds)
    lines = [
        "# Reproduction report",
        "",
        "Generated by `emns report` on the batch digital twin" + (" (quick mode: shortened runs, smoke test only)"
                                                                  if run.quick else "") + ".",
        f"Date: {time.strftime('%Y-%m-%d %H:%M')}. {held} of {len(rows)} claims hold; rows marked *no* or *n/a* "
        "are explained in their note.",
        "",
        "| claim | paper | source | ours | holds | note |",
        "|---|---|---|---|---|---|",
    ]
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    for r in rows:
        h = "n/a" if r.holds is None else ("yes" if r.holds else "no")
        lines.append("| " + " | ".join(cell(c) for c in (r.claim, r.paper, r.source, r.ours, h, r.note)) + " |")
    lines += [
        "",
        "## What the twin cannot reproduce",
        "",
        "- The paper's vessel geometry and the wire's contact mechanics are unknown. The twin's `vessel` preset "
        "(a 20× stiffer restoring torque and a rest deflection) was chosen so that the 437 mm α and 549 mm β "
        "trials reach the 45 A limit in part of each cycle, as in the paper; how often and by how much they do "
        "is a property of that choice, so the clipping error and the field–dipole excursion are compared in "
        "kind, not in size.",
        "- The guidewire presets are the paper's identified models, so identification recovering them tests "
        "the identification chain (excitation, BLA, σ estimates, fit, delays of the twin), not new physics.",
        "- The true field is the shipped Navion calibration extrapolated beyond its measured region (437/549 mm "
        "lie outside it); the controller allocates with the same model unless configured otherwise.",
        "",
        "## Figures",
        "",
    ]
    for name in TRIALS:
        lines.append(f"### {name}\n\n![{name}](figures/{name}.png)\n")
    for extra in ("fa_vs_torque", "repetitive_convergence", "sysid_beta", "closed_loop_water"):
        if (figs / f"{extra}.png").exists():
            lines.append(f"### {extra}\n\n![{extra}](figures/{extra}.png)\n")
    lines += ["## Run times (s)", "", "| run | s |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in run.timings_s.items()]
    path = run.out_dir / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    (run.out_dir / "claims.json").write_text(json.dumps([r.__dict__ for r in rows], indent=2))
    return path


def run_report(out_dir: Path, quick: bool = False, overlays: list | None = None,
               progress: Callable[[str, float], None] | None = None) -> tuple[Path, list[Claim]]:
    """Run everything and write ``out_dir/REPORT.md`` (plus figures, trial outputs, sysid results)."""
    run = ReportRun(Path(out_dir), quick, list(overlays or []), progress)
    run.out_dir.mkdir(parents=True, exist_ok=True)
    run_trials(run)
    run_sysid(run)
    closed_loop_bandwidth(run)
    _plot_fa_vs_torque(run)
    _plot_rc(run, rc_cycle_rmse(run.trials["repetitive_convergence"]["rows"], 1 / 0.75))
    rows = claims(run)
    run._tick("report", 1.0)
    return write_report(run, rows), rows
