"""The claims table of ``emns report``: each of the paper's claims, in the paper's own words, with
the paper's value, ours and a verdict by a stated rule.

Verdicts: ``holds`` (ours meets the rule), ``differs`` (it does not; the note says why) and
``reported`` (a figure without a claim of the paper).  The rules:

- errors (RMSE, clipping error, the field–dipole excursion): ours within 0.5–1.5× of the paper's
  value, or below the paper's bound where the paper states a bound ("below 0.25 degrees");
- torque residuals: within the paper's own band, "of order 10⁻⁶–10⁻⁵";
- "comparable" (15 Hz against 100 Hz, field alignment against torque): the ratio within 0.5–1.5×;
  "substantially lower current": field alignment needs ≥ 2× the current of torque allocation;
- identified parameters: within ±10 % of the paper's fit (the twin's presets are that fit, so
  this checks the identification chain); the bandwidth: 3.5–4.5 Hz ("approximately 4 Hz").

RMSE is on the TRUE tip angle (the twin's ground truth); the Kalman estimate's RMSE stands beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

ERR_BAND = (0.5, 1.5)

Q_RMSE = ("angular tracking with root-mean-square errors below 0.25 degrees at distances up to 55 cm from the "
          "coil cover")
Q_437 = ("When the pseudoinverse solution exceeds the 45 A current limit, the optimized allocation redistributes "
         "coil loading while maintaining a relative torque residual of approximately 7×10⁻⁶.")
Q_CLIP = "Componentwise clipping of i_pinv would instead produce torque errors of 6 %-8 %."
Q_15 = ("The redistribution preserves accurate setpoint tracking through intervals of active current constraints, "
        "with comparable performance at sampling rates of 100 Hz and 15 Hz for the tested trajectory.")
Q_549 = ("At the largest demonstrated working distance of 549 mm from the coil cover, sinusoidal β-angle tracking "
         "with amplitude 5.5° is maintained despite an active current constraint […], with a relative torque "
         "residual of 1.3×10⁻⁶ and an RMS tracking error of 0.24°.")
Q_RES = ("the computed relative residuals are negligible, of order 10⁻⁶-10⁻⁵, in the experiments reported in "
         "Figs. allocation_limit, max_distance.")
Q_FD = ("During active current constraints (gray bands), nullspace redistribution introduces a field component "
        "parallel to the dipole, reducing the angle to 77°")
Q_FM = "The nearly perpendicular field and force-induced moment below 2 % of the effective torque"
Q_FA = ("Fig. fa_vs_torque_summary_075hz shows comparable angular tracking with substantially lower current demand "
        "under torque-based allocation.")
Q_FA15 = ("pose-dependent torque-based allocation substantially reduces current demand, with the efficiency benefit "
          "retained at a pose-feedback rate of 15 Hz")
Q_RC = "Repetitive control additionally illustrates the potential to compensate disturbances that recur periodically"
Q_SYS = "The identified dynamics, particularly the static gain K, depend on the effective lever arm"
Q_BW = "The combined system exhibits a -3 dB bandwidth of approximately 4 Hz in water."

PAPER_SYSID = {"air": (9.8e5, 4.8, 0.035, 0.048), "water": (8.3e5, 2.9, 0.40, 0.015)}


@dataclass
class Claim:
    """One row: the claim, where the paper makes it, its words, its value, ours, verdict, rule, note."""

    claim: str
    source: str
    quote: str
    paper: str
    ours: str
    verdict: str            # holds | differs | reported
    rule: str = ""
    note: str = ""

    @property
    def holds(self) -> bool | None:
        return None if self.verdict == "reported" else self.verdict == "holds"


def verdict(ok: bool | None) -> str:
    return "reported" if ok is None else ("holds" if ok else "differs")


def within(x: float | None, ref: float, band: tuple[float, float] = ERR_BAND) -> bool:
    return x is not None and band[0] * ref <= x <= band[1] * ref


def fmt(x: float | None, spec: str = ".3g") -> str:
    return "n/a" if x is None else format(x, spec)


def _rmse(m: dict, axis: str) -> tuple[float, float]:
    return m["rmse_true_deg"][axis], m["rmse_deg"][axis]


def _rmse_text(m: dict, axis: str) -> str:
    t, e = _rmse(m, axis)
    return f"{t:.3f}° true (estimate {e:.3f}°)"


def tracking_claims(m: dict) -> list[Claim]:
    """RMSE, residual, clipping, field–dipole and force-moment rows of the vessel trials."""
    out: list[Claim] = []
    a437, a15, b549 = m["alpha_437mm"], m["alpha_437mm_15hz"], m["beta_549mm"]
    t437, _ = _rmse(a437, "alpha")
    out.append(Claim("α tracking RMSE at 437 mm, 45 A, 100 Hz", "Abstract; Fig. allocation_limit", Q_RMSE, "< 0.25°",
                     _rmse_text(a437, "alpha"), verdict(t437 < 0.25), "below the paper's bound",
                     f"constraint active in {100 * a437['constraint_active_fraction']:.1f} % of periods"))
    t15, _ = _rmse(a15, "alpha")
    act15 = a15["constraint_active_fraction"]
    ratio = t15 / max(t437, 1e-12)
    ok15 = within(ratio, 1.0) and act15 > 0.0
    why = [] if ok15 else [s for s, bad in (
        (f"no active constraint (the paper's 15 Hz run has one): {100 * act15:.1f} % of periods", act15 <= 0.0),
        (f"RMSE {ratio:.2f}× the 100 Hz run: the slower, delayed pose supports less loop gain (the gain "
         "rule lowers k_p at 15 Hz to keep 6 dB gain margin on the multirate loop)", not within(ratio, 1.0))) if bad]
    out.append(Claim("α tracking at 437 mm, 15 Hz pose feedback, under active constraints", "Fig. allocation_limit",
                     Q_15, "comparable to 100 Hz", f"{_rmse_text(a15, 'alpha')}, {ratio:.2f}× the 100 Hz run; "
                     f"constraint active {100 * act15:.1f} %", verdict(ok15),
                     "ratio to 100 Hz within 0.5–1.5× and a constraint active", "; ".join(why)))
    t549, _ = _rmse(b549, "beta")
    out.append(Claim("β tracking RMSE at 549 mm, 5.5° amplitude", "Fig. max_distance", Q_549, "0.24°",
                     _rmse_text(b549, "beta"), verdict(within(t549, 0.24)), "0.5–1.5× the paper's value",
                     "" if within(t549, 0.24) else "the twin tracks more tightly than the lab: its camera chain, "
                     "vessel and friction are milder than the real phantom's"))
    for name, paper, where, q in (("alpha_437mm", "≈ 7e-6", "437 mm", Q_437),
                                  ("beta_549mm", "1.3e-6", "549 mm", Q_549)):
        r = m[name]["torque_residual_rel_median_active"]
        ok = r is not None and 1e-6 / 3 <= r <= 3e-5
        out.append(Claim(f"relative torque residual under active constraints, {where}", "Figs. allocation_limit, "
                         "max_distance", q + " / " + Q_RES, paper, fmt(r), verdict(ok if r is not None else False),
                         "of order 1e-6–1e-5 (the paper's words; ε = 1e-6 sets it)",
                         f"max {fmt(m[name]['torque_residual_rel_max_active'])}; constraint active in "
                         f"{100 * m[name]['constraint_active_fraction']:.1f} % of periods"
                         + ("" if r is not None else "; no active constraint, nothing to measure")))
    c = a437["clip_residual_rel_median_active"]
    okc = within(c, 0.07)
    out.append(Claim("componentwise clipping of pinv under active constraints, 437 mm", "Fig. allocation_limit",
                     Q_CLIP, "6–8 %", "n/a" if c is None else f"{100 * c:.2g} %", verdict(okc),
                     "0.5–1.5× of 7 %", "" if okc else "the twin's pinv exceeds 45 A by less than the lab's (the "
                     "vessel preset keeps a feasibility margin under the true field), so clipping loses less torque"))
    fd, fd_in = b549["field_dipole_deg_min_active"], b549["field_dipole_deg_median_inactive"]
    drop = None if fd is None else 90.0 - fd
    okd = within(drop, 13.0)
    out.append(Claim("field–dipole angle under active constraints, 549 mm", "Fig. max_distance", Q_FD,
                     "drops to ≈ 77° (13° from 90°)",
                     "n/a" if fd is None else f"{fd:.1f}° ({drop:.1f}° from 90°; inactive median {fd_in:.1f}°)",
                     verdict(okd), "the drop from 90° within 0.5–1.5× of 13°",
                     "" if okd else "the parallel field component grows with how far the commanded torque exceeds "
                     "what pinv realises within 45 A; the twin's pinv exceeds the limit by less than the lab's "
                     "(clipping error row)"))
    fm = b549["force_moment_ratio_max"]
    out.append(Claim("force-induced moment relative to the torque, 549 mm", "Fig. max_distance", Q_FM, "< 2 %",
                     f"{100 * fm:.2f} % (max)", verdict(fm < 0.02), "below the paper's bound",
                     "with the twin's true lever arm (12 mm), not the controller's 10 mm"))
    return out


def fa_claims(m: dict) -> list[Claim]:
    out: list[Claim] = []
    for rate in ("100hz", "15hz"):
        fa, tq = m.get(f"fa_vessel_{rate}"), m.get(f"torque_vessel_{rate}")
        if fa is None or tq is None:
            continue
        ratio = fa["mean_current_norm_a"] / max(tq["mean_current_norm_a"], 1e-12)
        rf, rt = fa["rmse_true_deg"]["alpha"], tq["rmse_true_deg"]["alpha"]
        comparable = within(rf / max(rt, 1e-12), 1.0)
        ok = ratio >= 2.0 and comparable
        label = "100 Hz" if rate == "100hz" else "15 Hz"
        out.append(Claim(f"field alignment vs torque allocation in the vessel, {label}", "Fig. fa_vs_torque",
                         Q_FA if rate == "100hz" else Q_FA15, "comparable tracking, substantially lower current",
                         f"current {ratio:.1f}× ({fa['mean_current_norm_a']:.2f} A vs "
                         f"{tq['mean_current_norm_a']:.2f} A); "
                         f"RMSE FA {rf:.3f}°, torque {rt:.3f}° (true)", verdict(ok),
                         "current ratio ≥ 2 and RMSE ratio within 0.5–1.5×",
                         "" if ok else ("tracking not comparable: " if not comparable else "current ratio < 2: ")
                         + f"RMSE ratio {rf / max(rt, 1e-12):.2f}"))
    return out


def sysid_claims(sysid: dict, closed_loop: dict) -> list[Claim]:
    out: list[Claim] = []
    for env, p in sysid.items():
        ref = PAPER_SYSID[env]
        vals = (p["K_rad_per_nm"], p["f0_hz"], p["damping"], p["delay_s"])
        rel = [abs(v - r) / r for v, r in zip(vals, ref, strict=True)]
        ok = max(rel) <= 0.10
        out.append(Claim(f"identified β dynamics in {env}: K, f0, D, T_d", "Fig. sysid_beta", Q_SYS,
                         f"{ref[0]:.2g}, {ref[1]} Hz, {ref[2]}, {ref[3] * 1e3:.0f} ms",
                         f"{vals[0]:.3g}, {vals[1]:.2f} Hz, {vals[2]:.3f}, {vals[3] * 1e3:.1f} ms", verdict(ok),
                         "each within ±10 % of the paper's fit",
                         f"σ_nl/σ_n median {p['sigma_ratio_median']:.2f}; the presets are the paper's fit, so this "
                         "checks the identification chain" + ("" if ok else "; the largest error comes from the true "
                         "field and lever arm differing from the controller's (K scales with the torque the "
                         "allocation really produces)")))
    if "water" in sysid:
        bw_id = sysid["water"]["bandwidth_hz"]
        out.append(Claim("−3 dB bandwidth of the combined eMNS–guidewire response in water", "Sec. Identification",
                         Q_BW, "≈ 4 Hz", f"{bw_id:.2f} Hz", verdict(3.5 <= bw_id <= 4.5), "3.5–4.5 Hz",
                         "relative to the static gain of the identified G(s) (commanded torque → angle)"))
    bw = closed_loop.get("bandwidth_hz")
    out.append(Claim("closed-loop −3 dB bandwidth in water (reference → angle)", "Sec. Identification", "—",
                     "— (the paper's 4 Hz is the open-loop response, row above)", fmt(bw, ".2f") + " Hz", "reported",
                     "a figure, not a claim", "reduced attitude at k_p = |m|·3 mT without repetitive control, 1° β "
                     "references"))
    return out


def rc_claim(cycles: list[float], quick: bool) -> Claim:
    if len(cycles) > 10:
        factor = cycles[0] / max(cycles[10], 1e-12)
        return Claim("repetitive control compensates repeatable errors", "Sec. repetitive_control", Q_RC,
                     "error reduced over cycles", f"{factor:.1f}× lower RMS (true) after 10 cycles",
                     verdict(factor >= 2),
                     "≥ 2× lower RMS after 10 cycles", "the rest is the non-repeatable part (friction, noise)")
    factor = cycles[0] / max(cycles[-1], 1e-12) if cycles else 0.0
    return Claim("repetitive control compensates repeatable errors", "Sec. repetitive_control", Q_RC,
                 "error reduced over cycles", f"{factor:.1f}× over {len(cycles)} cycles", verdict(factor >= 2),
                 "≥ 2× lower RMS over the run", "run shorter than 10 cycles" + (" (quick mode)" if quick else ""))


def robustness_rows(m_real: dict, m_ideal: dict) -> list[tuple[str, str, str, str]]:
    """(quantity, paper, ideal twin, realistic twin) for the robustness table."""
    def g(m: dict, name: str, key: str, sub: str | None = None, scale: float = 1.0, spec: str = ".3g") -> str:
        v = m.get(name, {}).get(key) if name in m else None
        if isinstance(v, dict):
            v = v.get(sub)
        return "n/a" if v is None else format(v * scale, spec)

    rows = []
    for name, axis, paper_rmse in (("alpha_437mm", "alpha", "< 0.25°"), ("alpha_437mm_15hz", "alpha", "comparable"),
                                   ("beta_549mm", "beta", "0.24°")):
        rows.append((f"{name}: RMSE true (°)", paper_rmse, g(m_ideal, name, "rmse_true_deg", axis),
                     g(m_real, name, "rmse_true_deg", axis)))
        rows.append((f"{name}: constraint active (% of periods)", "active (gray bands)",
                     g(m_ideal, name, "constraint_active_fraction", scale=100, spec=".1f"),
                     g(m_real, name, "constraint_active_fraction", scale=100, spec=".1f")))
        paper_res = {"alpha_437mm": "≈ 7e-6", "beta_549mm": "1.3e-6"}.get(name, "—")
        rows.append((f"{name}: residual under constraint (median)", paper_res,
                     g(m_ideal, name, "torque_residual_rel_median_active"),
                     g(m_real, name, "torque_residual_rel_median_active")))
    rows.append(("alpha_437mm: clipping error (median, %)", "6–8",
                 g(m_ideal, "alpha_437mm", "clip_residual_rel_median_active", scale=100, spec=".2g"),
                 g(m_real, "alpha_437mm", "clip_residual_rel_median_active", scale=100, spec=".2g")))
    rows.append(("beta_549mm: field–dipole angle, min under constraint (°)", "77",
                 g(m_ideal, "beta_549mm", "field_dipole_deg_min_active", spec=".1f"),
                 g(m_real, "beta_549mm", "field_dipole_deg_min_active", spec=".1f")))
    rows.append(("beta_549mm: force-induced moment, max (%)", "< 2",
                 g(m_ideal, "beta_549mm", "force_moment_ratio_max", scale=100, spec=".2f"),
                 g(m_real, "beta_549mm", "force_moment_ratio_max", scale=100, spec=".2f")))
    return rows
