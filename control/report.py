"""``emns report``: reproduce the paper's experiments on the batch twin and write REPORT.md.

Every row of the claims table (``control.report_claims``: the paper's words, its value, ours and a
verdict by a stated rule) is computed from the runs this call makes: the trial specs in
``config/trials/`` (Figs. allocation_limit, max_distance, repetitive control) on the default,
realistic twin; field alignment against torque allocation in the vessel (Fig.
fa_vs_torque_summary_075hz, whose camera artefacts the paper attributes to "optical refraction
through the vascular model"); the vessel trials again on the ideal twin
(``config/overlays/ideal_twin.yaml``) for the robustness table; multisine identification in air
and water (Fig. sysid_beta) and a closed-loop sine sweep in water; and the section "Beyond
the paper" (``control.report_beyond``: physiological disturbance rejection, fluoroscopy pose
feedback).  ``quick=True`` shortens every
run (a smoke test of the whole pipeline; its numbers are not the report's).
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
from control.report_beyond import beyond_lines, run_fluoroscopy, run_physio
from control.report_claims import Claim, fa_claims, rc_claim, robustness_rows, sysid_claims, tracking_claims
from control.trials import TrialSpec, load_spec, run_trial

TRIALS = [
    "alpha_437mm", "alpha_437mm_15hz", "beta_549mm", "repetitive_convergence",
]
# The vessel trials rerun on the ideal twin (truth = what the controller assumes).
IDEAL_TRIALS = ["alpha_437mm", "alpha_437mm_15hz", "beta_549mm"]
IDEAL_OVERLAY = CONFIG_DIR / "overlays" / "ideal_twin.yaml"
# Field alignment against torque allocation in the vessel: the fa_3mt/torque_matched specs moved
# into the phantom.  The in-vessel wire is ~19x stiffer than the free one, so 3 mT (k_p = |m| 3 mT)
# cannot hold 5 deg there; 8 mT, within the paper's "typically remains below 10 mT", can.
FA_FIELD_MT = 8.0
FA_RUNS = {  # name: (spec, pose rate)
    "fa_vessel_100hz": "fa_3mt_100hz", "torque_vessel_100hz": "torque_matched_100hz",
    "fa_vessel_15hz": "fa_3mt_15hz", "torque_vessel_15hz": "torque_matched_15hz",
}


@dataclass
class ReportRun:
    out_dir: Path
    quick: bool
    overlays: list = field(default_factory=list)
    progress: Callable[[str, float], None] | None = None
    trials: dict = field(default_factory=dict)
    ideal: dict = field(default_factory=dict)
    sysid: dict = field(default_factory=dict)
    closed_loop: dict = field(default_factory=dict)
    beyond: dict = field(default_factory=dict)   # "Beyond the paper" (control.report_beyond)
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


def _fa_spec(name: str, quick: bool) -> TrialSpec:
    from control.trials import FieldAlignmentSpec, GainsSpec

    spec = _spec(FA_RUNS[name], quick)
    upd: dict = {"name": name, "environment": "vessel",
                 "duration_s": min(spec.duration_s, 8.0) if quick else spec.duration_s,
                 "repetitive": spec.repetitive.model_copy(update={"gain": 1.0})}
    if spec.controller == "field_alignment":
        upd["field_alignment"] = FieldAlignmentSpec(field_mt=FA_FIELD_MT)
    else:
        upd["gains"] = GainsSpec(kp_match_field_mt=FA_FIELD_MT)
        upd["estimator_model"] = "constant_acceleration"   # the vessel trials' estimator (stiff wire)
    return spec.model_copy(update=upd)


def _timed(run: ReportRun, key: str, fn: Callable[[], dict]) -> dict:
    t0 = time.perf_counter()
    res = fn()
    run.timings_s[key] = round(time.perf_counter() - t0, 2)
    return res


def run_trials(run: ReportRun) -> None:
    jobs: list[tuple[str, Callable[[], dict]]] = []
    for name in TRIALS:
        jobs.append((name, lambda n=name: run_trial(_spec(n, run.quick), run.overlays,
                                                    run.out_dir / "trials" / n, keep_rows=True)))
    for name in FA_RUNS:
        jobs.append((name, lambda n=name: run_trial(_fa_spec(n, run.quick), run.overlays,
                                                    run.out_dir / "trials" / n, keep_rows=True)))
    for name in IDEAL_TRIALS[:1] if run.quick else IDEAL_TRIALS:
        jobs.append((f"ideal:{name}", lambda n=name: run_trial(
            _spec(n, run.quick).model_copy(update={"name": f"{n}_ideal"}), [*run.overlays, IDEAL_OVERLAY],
            run.out_dir / "trials" / f"{n}_ideal")))
    for k, (key, fn) in enumerate(jobs):
        run._tick(f"trial {key}", k / len(jobs))
        res = _timed(run, key, fn)
        if key.startswith("ideal:"):
            run.ideal[key.split(":", 1)[1]] = res
        else:
            run.trials[key] = res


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
        for name, style, lab in ((f"fa_vessel_{rate}", "C3", f"field alignment {FA_FIELD_MT:g} mT"),
                                 (f"torque_vessel_{rate}", "C0", "torque allocation, matched k_p")):
            rows = run.trials[name]["rows"]
            t = np.array([r["t_s"] for r in rows])
            axes[0, col].plot(t, [r["alpha_true_deg"] for r in rows], style, lw=1, label=lab)
            axes[1, col].plot(t, [r["alpha_true_deg"] - r["alpha_ref_deg"] for r in rows], style, lw=1)
            norm = [math.sqrt(r["i0_a"] ** 2 + r["i1_a"] ** 2 + r["i2_a"] ** 2) for r in rows]
            axes[2, col].plot(t, norm, style, lw=1)
        rows = run.trials[f"torque_vessel_{rate}"]["rows"]
        axes[0, col].plot([r["t_s"] for r in rows], [r["alpha_ref_deg"] for r in rows], "k--", lw=0.8, label="α_SP")
        axes[0, col].set_title(f"in the vessel, pose feedback {rate.replace('hz', ' Hz')}")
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
    """RMS tracking error (°, TRUE angle) of each full reference cycle."""
    t = np.array([r["t_s"] for r in rows])
    e = np.array([r[f"{axis}_true_deg"] - r[f"{axis}_ref_deg"] for r in rows])
    n = int(t[-1] / period_s)
    return [float(np.sqrt(np.mean(e[(t >= k * period_s) & (t < (k + 1) * period_s)] ** 2))) for k in range(n)]


def _plot_rc(run: ReportRun, cycles: list[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2), constrained_layout=True)
    ax.semilogy(range(len(cycles)), cycles, "ko-", ms=3)
    ax.set_xlabel("reference cycle")
    ax.set_ylabel("RMS α error, true angle (°)")
    ax.set_title("repetitive control: convergence over cycles")
    path = run.out_dir / "figures" / "repetitive_cycles.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def claims(run: ReportRun) -> list[Claim]:
    """The table: one row per claim of the paper, each computed from this run."""
    m = {k: v["metrics"] for k, v in run.trials.items()}
    rows = tracking_claims(m) + fa_claims(m)
    rows.append(rc_claim(rc_cycle_rmse(run.trials["repetitive_convergence"]["rows"], 1 / 0.75), run.quick))
    rows += sysid_claims(run.sysid, run.closed_loop)
    return rows


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def robustness_lines(run: ReportRun) -> list[str]:
    """The robustness table: the paper's figure, the ideal twin's and the realistic twin's."""
    m_real = {k: v["metrics"] for k, v in run.trials.items()}
    m_ideal = {k: v["metrics"] for k, v in run.ideal.items()}
    lines = [
        "| quantity | paper | ideal twin | realistic twin (default) |",
        "|---|---|---|---|",
    ]
    lines += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in robustness_rows(m_real, m_ideal)]
    return lines


TWIN_NOTE = [
    "The **ideal twin** (`config/overlays/ideal_twin.yaml`) is what the controller assumes: the true field is its "
    "own model (the shipped 2020 calibration), its lever arm (10 mm), no friction or wall, no error on the "
    "delivered current. The **realistic twin** is the default: the true field is the model fitted to the real "
    "Navion measurements (A_b differs from the calibration by ≈ 13.5 % at 437 mm, ≈ 18 % at 549 mm), a true "
    "lever arm of 12 mm, Coulomb friction with stick-slip and a drifting level in the vessel (μ = 0.02 of the "
    "restoring torque, breakaway 1.5×, ±30 %), the vessel wall, 0.01 A noise and a 0.05 A (σ) per-coil offset "
    "on the delivered current that the readback does not show, and the camera realism of `control/twin/cameras.py` "
    "(calibration error, refraction, artefacts over the magnet). Both keep the paper's identified plant per "
    "environment (K, f0, D, T_d) and the field gain saturation above 40 A.",
]


def write_report(run: ReportRun, rows: list[Claim]) -> Path:
    figs = run.out_dir / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    trial_figs = []
    for name in [*TRIALS, *FA_RUNS]:
        src = run.out_dir / "trials" / name / "figure.png"
        if src.exists():
            shutil.copyfile(src, figs / f"trial_{name}.png")
            trial_figs.append(name)
    paper_rows = [r for r in rows if r.verdict != "reported"]
    held = sum(1 for r in paper_rows if r.verdict == "holds")
    lines = [
        "# Reproduction report",
        "",
        "Generated by `emns report` on the batch digital twin (the realistic, default twin)"
        + (" (quick mode: shortened runs, smoke test only)" if run.quick else "") + ".",
        f"Date: {time.strftime('%Y-%m-%d %H:%M')}. **{held} of {len(paper_rows)} of the paper's claims hold** by the "
        "paper's own words under the rules below; rows marked *differs* say why. Rows marked *reported* are figures "
        "the paper makes no claim about and are not counted.",
        "",
        "Rules (`control/report_claims.py`): errors within 0.5–1.5× of the paper's value, or below its bound where "
        "it states one; torque residuals within the paper's \"of order 10⁻⁶–10⁻⁵\"; \"comparable\" = a ratio "
        "within 0.5–1.5×; \"substantially lower current\" = at least 2×; identified parameters within ±10 %. "
        "RMSE is on the TRUE tip angle (the twin's ground truth), the Kalman estimate's beside it.",
        "",
        "| claim | paper's words | paper | ours | verdict | rule | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append("| " + " | ".join(_cell(c) for c in (f"{r.claim} ({r.source})", f"“{r.quote}”", r.paper,
                                                             r.ours, f"*{r.verdict}*", r.rule, r.note)) + " |")
    lines += ["", "## Robustness: paper, ideal twin, realistic twin", "", *TWIN_NOTE, "", *robustness_lines(run), "",
              *beyond_lines(run),
              "## What the twin cannot reproduce", "",
              "- The paper's vessel geometry and the wire's contact mechanics are unknown. The `vessel` preset "
              "(a 19× stiffer restoring torque and a 2.3° rest deflection) was chosen against the realistic twin's "
              "true field so that the 437 mm α and 549 mm β trials reach the 45 A limit in part of each cycle with "
              "a ≥ 5 % current margin for an exact allocation; how often and by how much pinv exceeds the limit is "
              "a property of that choice, so the clipping error and the field–dipole excursion are compared with "
              "that in mind.",
              "- The guidewire presets are the paper's identified models, so identification recovering them tests "
              "the identification chain and the mismatch between true and modelled field, not new physics.",
              "- Friction, offsets and lever arm have no figure in the paper; their defaults are stated in "
              "`control/twin/config.py` and can be changed per run.",
              "", "## Figures", ""]
    for name in trial_figs:
        lines.append(f"### trial {name}\n\n![{name}](figures/trial_{name}.png)\n")
    for extra in ("fa_vs_torque", "repetitive_cycles", "sysid_beta", "closed_loop_water"):
        if (figs / f"{extra}.png").exists():
            lines.append(f"### {extra}\n\n![{extra}](figures/{extra}.png)\n")
    lines += ["## Run times (s)", "", "| run | s |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in run.timings_s.items()]
    path = run.out_dir / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    rob = ["# Robustness table", "", f"Generated by `emns report` on {time.strftime('%Y-%m-%d %H:%M')}"
           + (" (quick mode)" if run.quick else "") + "; see REPORT.md for the claims.", "", *TWIN_NOTE, "",
           *robustness_lines(run)]
    (run.out_dir / "ROBUSTNESS.md").write_text("\n".join(rob) + "\n")
    (run.out_dir / "claims.json").write_text(json.dumps([{**r.__dict__, "holds": r.holds} for r in rows], indent=2))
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
    run_physio(run)
    run_fluoroscopy(run)
    rows = claims(run)
    run._tick("report", 1.0)
    return write_report(run, rows), rows
