"""``emns report``, section "Beyond the paper" (issue #19, the paper's outlook): physiological
disturbance rejection and fluoroscopy pose feedback on the batch twin.

- Physiological motion (``config/trials/physio_*.yaml``; ``control/twin/physiology.py``): each
  spec with repetitive control off (feedback alone), with the cardiac learner only, and with
  the cardiac and respiratory learners (each learning over the period it estimates,
  ``control/controllers/adaptive_repetitive.py``), seed and disturbance identical.  The
  attenuation at each cardiac harmonic k is the amplitude of the TRUE tip-angle error's line at
  k times the twin's TRUE cardiac phase (synchronous demodulation, so a drifting heart rate is
  followed exactly; Hann-weighted, so that one line does not leak into another), α and β
  combined, over the last ``ANALYSIS_S`` of the run; the respiratory harmonics likewise by the
  twin's true respiratory phase.
- Fluoroscopy: the dose–accuracy table (``control/fluoroscopy/accuracy.py``) and the α trial at
  437 mm closed through the fluoroscopy pose (``config/trials/fluoro_alpha_437mm.yaml``).
"""

from __future__ import annotations

import math
import shutil
import time
from typing import TYPE_CHECKING

import numpy as np

from control.config import CONFIG_DIR
from control.trials import TrialSpec, load_spec, run_trial

if TYPE_CHECKING:
    from control.report import ReportRun

PHYSIO_CASES = {  # label: spec
    "constant heart rate": "physio_cerebral",
    "drifting heart rate (walk + HRV)": "physio_cerebral_drift",
    "heart rate ramp 70 → 100 bpm": "physio_tachycardia_ramp",
    "drifting breathing rate (15 ± 2 /min)": "physio_breathing_drift",
}
PHYSIO_VARIANTS = {  # key: (label, repetitive on, respiratory learner on)
    "fb": ("feedback alone", False, False),
    "c": ("cardiac learner", True, False),
    "cr": ("cardiac + respiratory learners", True, True),
}
ANALYSIS_S = 30.0
HARMONICS = (1, 2, 3)
RESP_HARMONICS = (1, 2)
FLUORO_SPEC = "fluoro_alpha_437mm"


def _physio_spec(name: str, variant: str, quick: bool) -> TrialSpec:
    spec = load_spec(CONFIG_DIR / "trials" / f"{name}.yaml")
    _, rc, resp = PHYSIO_VARIANTS[variant]
    # every variant on the P(D) feedback the learners run on (with repetitive control off a spec
    # would get integral action: the baseline would then not be what the learners add to)
    upd: dict = {"name": f"{name}_{variant}",
                 "repetitive": spec.repetitive.model_copy(update={"enabled": rc, "respiratory": resp}),
                 "integral": spec.integral.model_copy(update={"enabled": False})}
    if quick:
        upd["duration_s"] = 8.0   # the cardiac estimator locks after ≈ 6.5 s: a smoke test of the pipeline
    return spec.model_copy(update=upd)


def _col(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=float)


def _resp_phase(rows: list[dict], respiration_hz: float) -> np.ndarray:
    """The twin's true respiratory phase (cycles) where the rows carry it (the first row, before
    the twin's first sample, does not), else ``f_r t``."""
    ph = np.array([r.get("respiratory_phase_true", np.nan) for r in rows], dtype=float)
    if np.isfinite(ph).any():
        return ph
    return respiration_hz * _col(rows, "t_s")


def harmonic_lines(rows: list[dict], analysis_s: float, respiration_hz: float) -> dict[str, float]:
    """Amplitudes (deg) of the true-angle error at the cardiac harmonics (``h1``, ``h2``, …, by the
    twin's true cardiac phase) and at the respiratory ones (``r1``, ``r2``, by the twin's true
    respiratory phase; rows without it: ``respiration_hz`` t), α and β combined, and the RMS, over
    the last ``analysis_s`` of the rows (module docstring)."""
    t = _col(rows, "t_s")
    keep = t >= t[-1] - analysis_s
    ph = _col(rows, "cardiac_phase_true")[keep]
    out: dict[str, float] = {}
    errs = [(_col(rows, f"{ax}_true_deg") - _col(rows, f"{ax}_ref_deg"))[keep] for ax in ("alpha", "beta")]
    errs = [e - e.mean() for e in errs]
    ph_r = _resp_phase(rows, respiration_hz)[keep]
    phases = [(f"h{k}", k * ph) for k in HARMONICS] + [(f"r{k}", k * ph_r) for k in RESP_HARMONICS]
    w = np.hanning(int(keep.sum()))      # Hann-weighted: a drifting line leaks < 0.1 % into the others
    for key, phase in phases:
        z = w * np.exp(-2j * math.pi * phase)
        out[key] = float(math.hypot(*(abs(2.0 * np.sum(e * z)) / w.sum() for e in errs)))
    out["rms"] = float(math.sqrt(sum(float(np.mean(e * e)) for e in errs)))
    return out


def lock_figures(rows: list[dict], respiration_hz: float | None = None) -> dict[str, float | None]:
    """Lock time (s), fraction of the time after it with compensation engaged, and the median
    and largest |T̂ / T_true − 1| while engaged (T_true the twin's heart period then); with
    ``respiration_hz`` the same for the respiratory learner (keys prefixed ``resp_``, T_true
    the twin's breathing period, from its true respiratory phase where the rows carry it)."""
    t = _col(rows, "t_s")
    out: dict[str, float | None] = {}
    chans = [("", "compensation_engaged", "disturbance_period_s", _col(rows, "heart_period_true_s"))]
    if respiration_hz is not None:
        true_r = 1.0 / np.maximum(np.gradient(_resp_phase(rows, respiration_hz), t), 1e-6)
        chans.append(("resp_", "respiratory_engaged", "respiratory_period_s", true_r))
    for pre, eng_key, est_key, true_s in chans:
        eng = _col(rows, eng_key) > 0.5
        if not eng.any():
            out |= {f"{pre}lock_s": None, f"{pre}engaged_frac": 0.0, f"{pre}period_err_median": None,
                    f"{pre}period_err_max": None}
            continue
        i0 = int(np.argmax(eng))
        rel = np.abs(_col(rows, est_key)[eng] / true_s[eng] - 1.0)
        rel = rel[np.isfinite(rel)]          # rows without the twin's truth (the first) compare nothing
        if rel.size == 0:
            rel = np.array([np.nan])
        out |= {f"{pre}lock_s": float(t[i0]), f"{pre}engaged_frac": float(eng[i0:].mean()),
                f"{pre}period_err_median": float(np.median(rel)), f"{pre}period_err_max": float(np.max(rel))}
    return out


def physio_design(run: ReportRun) -> dict:
    """The learners' parameters and the combined loop's figures on the design's loop model
    (``control.controllers.learning_loop``) for the physiology specs' configuration."""
    from control.controllers.learning_loop import Learner, combined_contraction, respiratory_learning
    from control.controllers.resolve import design_for, loop_of, plant_of
    from control.trials import spec_config

    spec = load_spec(CONFIG_DIR / "trials" / f"{next(iter(PHYSIO_CASES.values()))}.yaml")
    cfg = spec_config(spec, run.overlays)
    d = design_for(cfg, spec.environment)
    a, rc = d.attitude, cfg.controllers.repetitive
    gain = rc.gain if rc.gain is not None else d.repetitive.gain
    lead_ms = rc.lead_ms if rc.lead_ms is not None else d.repetitive.lead_ms
    window = rc.window if rc.window is not None else d.repetitive.window
    cardiac = Learner(gain, lead_ms * 1e-3, window, rc.estimate.period_min_s, rc.estimate.period_max_s)
    plant, loop = plant_of(cfg, spec.environment), loop_of(cfg)
    resp = respiratory_learning(plant, loop, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model, cardiac,
                                rc.respiratory)
    out = {"cardiac": {"gain": gain, "lead_ms": lead_ms, "window": window}, "respiratory": None, "combined": None}
    if resp is not None:
        second = Learner(resp.gain, resp.lead_s, resp.window, resp.estimate.period_min_s, resp.estimate.period_max_s,
                         resp.passes)
        c = combined_contraction(plant, loop, a.kp_nm_per_rad, a.kd_nms_per_rad, a.estimator_model, cardiac, second)
        out["respiratory"] = {"gain": resp.gain, "lead_ms": 1e3 * resp.lead_s, "window": resp.window}
        out["combined"] = {"rho_cardiac": c.rho_first, "rho_respiratory": c.rho_second,
                           "learning_gain_margin_db": c.learning_gain_margin_db}
    return out


def run_physio(run: ReportRun) -> None:
    cases = dict(list(PHYSIO_CASES.items())[:1]) if run.quick else PHYSIO_CASES
    res: dict = {}
    for label, name in cases.items():
        for variant in PHYSIO_VARIANTS:
            spec = _physio_spec(name, variant, run.quick)
            run._tick(f"physiology {spec.name}", 0.0)
            key = spec.name
            t0 = time.perf_counter()
            r = run_trial(spec, run.overlays, run.out_dir / "trials" / key, keep_rows=True)
            run.timings_s[key] = round(time.perf_counter() - t0, 2)
            resp_hz = spec.physiology.respiration_per_min / 60.0 if spec.physiology is not None else 0.25
            analysis = min(ANALYSIS_S, spec.duration_s / 2)
            res.setdefault(label, {})[variant] = {
                "rows": r["rows"], "lines": harmonic_lines(r["rows"], analysis, resp_hz),
                "lock": lock_figures(r["rows"], resp_hz), "spec": name}
    run.beyond["physio"] = res
    run.beyond["physio_design"] = physio_design(run)
    _plot_physio(run)


def _db(fb: float, rc: float) -> str:
    return f"{20 * math.log10(fb / rc):.1f}" if rc > 0 and fb > 0 else "n/a"


def _lock_row(label: str, lk: dict, pre: str) -> str:
    if lk.get(f"{pre}lock_s") is None:
        return f"| {label} | never | – | – | – |"
    return (f"| {label} | {lk[f'{pre}lock_s']:.1f} | {100 * lk[f'{pre}engaged_frac']:.0f} % | "
            f"{100 * lk[f'{pre}period_err_median']:.2f} % | {100 * lk[f'{pre}period_err_max']:.2f} % |")


def physio_lines(run: ReportRun) -> list[str]:
    res = run.beyond.get("physio", {})
    lines = ["| case | line | feedback alone (°) | cardiac learner (°) | cardiac + respiratory (°) | "
             "attenuation, cardiac learner (dB) | attenuation, both (dB) |", "|---|---|---|---|---|---|---|"]
    names = ([(f"h{k}", f"cardiac ×{k}") for k in HARMONICS] + [(f"r{k}", f"respiratory ×{k}") for k in RESP_HARMONICS]
             + [("rms", "RMS (all)")])
    for label, r in res.items():
        fb, c, cr = r["fb"]["lines"], r["c"]["lines"], r["cr"]["lines"]
        for key, what in names:
            lines.append(f"| {label} | {what} | {fb[key]:.4f} | {c[key]:.4f} | {cr[key]:.4f} | "
                         f"{_db(fb[key], c[key])} | {_db(fb[key], cr[key])} |")
    lines += ["", "Lock of the estimators (both learners on):", "",
              "| rhythm, case | locked after (s) | engaged after lock | period error, median | period error, max |",
              "|---|---|---|---|---|"]
    for pre, rhythm in (("", "cardiac"), ("resp_", "respiratory")):
        for label, r in res.items():
            lines.append(_lock_row(f"{rhythm}, {label}", r["cr"]["lock"], pre))
    dz = run.beyond.get("physio_design") or {}
    if dz.get("combined"):
        c, rs, cb = dz["cardiac"], dz["respiratory"], dz["combined"]
        lines += ["", f"The learners (`control/controllers/learning_loop.py`): cardiac gain {c['gain']:.3g} × k_p, "
                  f"lead {c['lead_ms']:.0f} ms, N_q {c['window']} (the design rule); respiratory gain "
                  f"{rs['gain']:.3g} × k_p, the same lead, N_q {rs['window']} applied twice, designed on the loop "
                  "the cardiac learner closes. Worst per-cycle contraction on the design's loop model, plant gain "
                  f"×0.5–1.5 and every heart period in the estimator's range: cardiac {cb['rho_cardiac']:.3f}, "
                  f"respiratory {cb['rho_respiratory']:.3f} (both < 1: the combined loop is stable); both still "
                  f"contract up to {cb['learning_gain_margin_db']:.1f} dB more plant gain."]
    return lines


def _plot_physio(run: ReportRun) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = run.beyond["physio"]
    label = list(res)[min(1, len(res) - 1)]
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), constrained_layout=True)
    for key, style in (("fb", "C3"), ("c", "C1"), ("cr", "C0")):
        rows = res[label][key]["rows"]
        t = _col(rows, "t_s")
        axes[0].plot(t, _col(rows, "alpha_true_deg") - _col(rows, "alpha_ref_deg"), style, lw=0.6,
                     label=PHYSIO_VARIANTS[key][0])
    rows = res[label]["cr"]["rows"]
    t = _col(rows, "t_s")
    axes[1].plot(t, _col(rows, "heart_period_true_s"), "k", lw=1, label="true heart period (twin)")
    axes[1].plot(t, _col(rows, "disturbance_period_s"), "C0", lw=1, label="estimated cardiac (locked)")
    axes[1].plot(t, _col(rows, "respiratory_period_s") / 4.0, "C2", lw=1, label="estimated respiratory / 4")
    axes[0].set_ylabel("α − α_SP, true (°)")
    axes[0].set_title(f"held setpoint at 437 mm in the vessel, physiological motion: {label}")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].set_ylabel("period (s)")
    axes[1].set_xlabel("time (s)")
    axes[1].legend(fontsize=7, loc="upper right")
    keys = [f"h{k}" for k in HARMONICS] + [f"r{k}" for k in RESP_HARMONICS]
    width = 0.8 / max(1, len(res))
    x = np.arange(len(keys))
    for j, (lab, r) in enumerate(res.items()):
        fb, cr = r["fb"]["lines"], r["cr"]["lines"]
        att = [20 * math.log10(fb[k] / cr[k]) if cr[k] > 0 else 0.0 for k in keys]
        axes[2].bar(x + (j - (len(res) - 1) / 2) * width, att, width, label=lab)
    axes[2].set_xticks(x, [f"cardiac ×{k}" for k in HARMONICS] + [f"respiratory ×{k}" for k in RESP_HARMONICS])
    axes[2].set_ylabel("both learners vs feedback alone (dB)")
    axes[2].legend(fontsize=7)
    path = run.out_dir / "figures" / "physio_rejection.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_fluoroscopy(run: ReportRun) -> None:
    from control.fluoroscopy.accuracy import dose_table

    run._tick("fluoroscopy dose table", 0.0)
    run.beyond["dose"] = dose_table((10.0, 30.0), n_poses=3, seed=0) if run.quick else dose_table()
    spec = load_spec(CONFIG_DIR / "trials" / f"{FLUORO_SPEC}.yaml")
    if run.quick:
        spec = spec.model_copy(update={"duration_s": 2.0, "rmse_periods": 1})
    run._tick(f"trial {FLUORO_SPEC}", 0.0)
    out = run.out_dir / "trials" / FLUORO_SPEC
    t0 = time.perf_counter()
    r = run_trial(spec, run.overlays, out)
    run.timings_s[FLUORO_SPEC] = round(time.perf_counter() - t0, 2)
    run.beyond["fluoro"] = r["metrics"]
    src = out / "figure.png"
    if src.exists():
        (run.out_dir / "figures").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, run.out_dir / "figures" / f"trial_{FLUORO_SPEC}.png")


def _metric(m: dict, key: str, axis: str) -> str:
    v = (m.get(key) or {}).get(axis)
    return f"{v:.3f}" if isinstance(v, (int, float)) and math.isfinite(v) else "n/a"


def estimate_bias_of(spec_name: str, overlays: list | None) -> dict[str, float]:
    """What the gain design says of a spec's loop: the closed-loop estimate's relative error over
    the references' band (``control.controllers.design.estimate_bias``: repetitive control drives
    the ESTIMATE to the reference, so this share of the reference stays on the true angle), the
    pose latency (ms), the filter's measurement noise (deg), its model and the learner's lag (ms)."""
    from control.controllers.design import estimate_bias, lifted
    from control.controllers.resolve import design_for
    from control.trials import spec_config

    spec = load_spec(CONFIG_DIR / "trials" / f"{spec_name}.yaml")
    d = design_for(spec_config(spec, overlays), spec.environment)
    a = d.attitude
    return {"estimate_bias": estimate_bias(lifted(d.plant, d.loop, a.estimator_model), a.kp_nm_per_rad,
                                           a.kd_nms_per_rad),
            "latency_ms": 1e3 * d.plant.pose_latency_s, "noise_deg": math.degrees(d.loop.measurement_noise_rad),
            "model": a.estimator_model, "lag_ms": d.repetitive.lag_ms}


def fluoro_vs_stereo(run: ReportRun, m: dict) -> str:
    """The fluoroscopy closed loop against the 15 Hz stereo run (target: α RMSE within 1.5×), with
    its verdict and, when it differs, what the design says of the two loops."""
    stereo = ((run.trials.get("alpha_437mm_15hz") or {}).get("metrics") or {}).get("rmse_true_deg", {}).get("alpha")
    fluoro = (m.get("rmse_true_deg") or {}).get("alpha")
    if not (isinstance(stereo, (int, float)) and isinstance(fluoro, (int, float)) and stereo > 0):
        return "The 15 Hz stereo run is the comparison (target: within 1.5×); not available in this run."
    ratio = fluoro / stereo
    f, s = estimate_bias_of(FLUORO_SPEC, run.overlays), estimate_bias_of("alpha_437mm_15hz", run.overlays)
    # what each learner learns from: the prediction across the latency (lag 0) or the smoothed estimate
    learns = (f"Both learners learn the error {f['lag_ms']:.0f} / {s['lag_ms']:.0f} ms before the tick on the "
              f"filter's smoothed estimate, not on its prediction across {f['latency_ms']:.0f} / "
              f"{s['latency_ms']:.0f} ms, which is {100 * f['estimate_bias']:.1f} / {100 * s['estimate_bias']:.1f} % "
              "off the true angle over 0.1–0.75 Hz (the design's closed-loop estimate bias; docs/fluoroscopy.md)."
              if f["lag_ms"] > 0.0 and s["lag_ms"] > 0.0 else "")
    if ratio <= 1.5:
        return (f"That is {ratio:.2f}× the 15 Hz stereo run ({stereo:.3f}°): *holds* (target: within 1.5×). "
                + learns).strip()
    if learns:
        return (f"That is {ratio:.2f}× the 15 Hz stereo run ({stereo:.3f}°): *differs* (target: within 1.5×). "
                f"The rate is the same and the noise is what the filter assumes ({f['noise_deg']:.3f}° per axis). "
                + learns)
    return (f"That is {ratio:.2f}× the 15 Hz stereo run ({stereo:.3f}°): *differs* (target: within 1.5×). "
            "The rate is the same and the noise is not the cause (the fluoroscopy pose's measured noise, "
            f"{f['noise_deg']:.3f}° per axis, is what its filter assumes). The latency is: repetitive control "
            f"drives the filter's estimate to the reference, and predicted across {f['latency_ms']:.0f} ms "
            f"(the cameras': {s['latency_ms']:.0f} ms) the estimate is {100 * f['estimate_bias']:.1f} % off the "
            f"true angle over 0.1–0.75 Hz against {100 * s['estimate_bias']:.1f} % (the design's closed-loop "
            "estimate bias), which no learning on the estimate removes (docs/fluoroscopy.md).")


def beyond_lines(run: ReportRun) -> list[str]:
    """The section's markdown."""
    lines = ["## Beyond the paper", "",
             "The paper's outlook (issue #19): automatic rejection of physiological disturbances by repetitive "
             "control, and fluoroscopy-rate pose feedback. Neither is a claim of the paper; these are the twin's "
             "figures, computed by this run.", "",
             "### Physiological disturbance rejection", "",
             "Held setpoint (α 2°) at 437 mm in the vessel; the twin moves the vessel and the holder with a "
             "72 bpm heartbeat (three harmonics) and 15 /min breathing and adds the pulsatile flow torque "
             "(cerebral figures, `control/twin/physiology.py`). Repetitive control learns over the periods it "
             "estimates from the measured motion of the tip's centre of rotation "
             "(`control/controllers/adaptive_repetitive.py`): a cardiac learner (0.4–1.5 s, 6 s window) and a "
             "respiratory one (2.5–7.5 s, 20 s window), their corrections added. The cardiac learner is kept on "
             "the measured rhythm by a phase-locked loop between estimates; the respiratory learner's memory is "
             "indexed by the breath's phase tracked sample by sample from the same motion "
             "(`control/controllers/phase_tracker.py`), so a drifting breathing rate does not slip it. Feedback "
             "alone is the same run with both off (table and argument: docs/physiology.md). Lines of the "
             f"true-angle error (α, β combined) over the last {ANALYSIS_S:g} s (half the run when shorter), "
             "cardiac harmonics by the twin's true cardiac phase, respiratory ones by its true respiratory "
             "phase:", "",
             *physio_lines(run), ""]
    if "physio" in run.beyond:
        lines += ["![physio_rejection](figures/physio_rejection.png)", ""]
    lines += ["### Fluoroscopy pose feedback", "",
              "Dose–accuracy of the biplane reconstruction against the rendered pose "
              "(`control/fluoroscopy/accuracy.py`), and the per-axis noise the Kalman filter and the gain design "
              "assume at that dose (measured the same way):", "",
              "| dose (nGy/frame) | position median (mm) | position p95 (mm) | direction median (°) | "
              "direction p95 (°) | filter noise (°/axis) |", "|---|---|---|---|---|---|"]
    for d in run.beyond.get("dose", []):
        lines.append(f"| {d['dose_ngy_per_frame']:g} | {d['position_mm_median']:.3f} | {d['position_mm_p95']:.3f} | "
                     f"{d['direction_deg_median']:.3f} | {d['direction_deg_p95']:.3f} | "
                     f"{d.get('filter_noise_deg', math.nan):.3f} |")
    m = run.beyond.get("fluoro", {})
    lines += ["", f"Closed loop through the fluoroscopy pose (`config/trials/{FLUORO_SPEC}.yaml`: α 5° at 0.75 Hz, "
              f"437 mm, 15 frames/s, designed gains): RMSE α {_metric(m, 'rmse_true_deg', 'alpha')}°, "
              f"β {_metric(m, 'rmse_true_deg', 'beta')}° (true angle). {fluoro_vs_stereo(run, m)}", ""]
    if (run.out_dir / "figures" / f"trial_{FLUORO_SPEC}.png").exists():
        lines += [f"![{FLUORO_SPEC}](figures/trial_{FLUORO_SPEC}.png)", ""]
    return lines


__all__ = ["beyond_lines", "estimate_bias_of", "harmonic_lines", "lock_figures", "physio_design", "physio_lines",
           "run_fluoroscopy", "run_physio"]
