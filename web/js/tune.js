// "Identify & tune" panel (docs/architecture.md §7.3): a multisine identification at the present
// pose on the live loop, its fit (Bode plot of the BLA with σ_n and σ_nl bands and the fitted model;
// K, f0, D, T_d ± SE), the gains the rule proposes with their margins, and Apply (only after the
// confirm dialog: the server applies nothing unconfirmed) / Revert.

const $ = (id) => document.getElementById(id);
const POLL_MS = 400;
const GAINS_MS = 2000;

function el(tag, props = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (v != null) e.setAttribute(k, v);
  }
  e.append(...children.filter((c) => c != null));
  return e;
}

const num = (v, p = 3) => (v == null || !Number.isFinite(v) ? "—" : Math.abs(v) !== 0 && (Math.abs(v) < 1e-3 || Math.abs(v) >= 1e4)
  ? v.toExponential(p - 1) : String(Number(v.toPrecision(p))));

/** Magnitude (dB) and unwrapped phase (deg) of complex samples given as re/im arrays. */
// integral action: 0 / null is off (the loop runs the repetitive learner instead, or the config turned it off)
const integralText = (ki) => (ki ? `${num(ki, 4)} N m/(rad s)` : "off");
function proposalIntegral(pr) {
  const i = pr.integral;
  return i ? `${integralText(i.ki_nm_per_rad_s)}, T_i ${num(i.integral_time_s)} s, error decays in ${num(i.time_constant_s)} s` : "off";
}

export function bode(re, im) {
  const mag = re.map((r, i) => 20 * Math.log10(Math.max(Math.hypot(r, im[i]), 1e-300)));
  const ph = [];
  let prev = null;
  for (let i = 0; i < re.length; i++) {
    let p = Math.atan2(im[i], re[i]) * 180 / Math.PI;
    if (prev != null) p -= 360 * Math.round((p - prev) / 360);
    ph.push(p);
    prev = p;
  }
  return { mag, ph };
}

/** Band of |G| ± σ in dB (lower edge floored at 40 dB below |G|) and of the phase ± asin(σ/|G|). */
function bands(re, im, sigma) {
  const lo = [], hi = [], dp = [];
  for (let i = 0; i < re.length; i++) {
    const g = Math.hypot(re[i], im[i]);
    hi.push(20 * Math.log10(g + sigma[i]));
    lo.push(20 * Math.log10(Math.max(g - sigma[i], g * 0.01)));
    dp.push(Math.asin(Math.min(sigma[i] / Math.max(g, 1e-300), 1)) * 180 / Math.PI);
  }
  return { lo, hi, dp };
}

/** Draw the Bode plot of a fit (`frf` of GET /api/tune/identify/{id}) on `canvas`. */
export function drawBode(canvas, frf) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 320, h = canvas.clientHeight || 240;
  canvas.width = w * dpr;
  canvas.height = h * dpr;
  const c = canvas.getContext("2d");
  c.setTransform(dpr, 0, 0, dpr, 0, 0);
  c.clearRect(0, 0, w, h);
  const f = frf.freq_hz;
  if (!f?.length) return;
  const g = bode(frf.g_re, frf.g_im), m = bode(frf.fit_re, frf.fit_im);
  const bn = bands(frf.g_re, frf.g_im, frf.sigma_n), bnl = bands(frf.g_re, frf.g_im, frf.sigma_nl);
  const left = 44, right = 8, gap = 18;
  const hMag = (h - gap - 34) * 0.55, hPh = (h - gap - 34) * 0.45;
  const x0 = Math.log10(f[0]), x1 = Math.log10(f[f.length - 1]);
  const X = (fr) => left + (Math.log10(fr) - x0) / Math.max(x1 - x0, 1e-9) * (w - left - right);
  const panel = (top, height, series, unit) => {
    const all = series.flat().filter(Number.isFinite);
    let lo = Math.min(...all), hi = Math.max(...all);
    if (hi - lo < 1) { lo -= 0.5; hi += 0.5; }
    const pad = 0.05 * (hi - lo);
    lo -= pad; hi += pad;
    const Y = (v) => top + (hi - v) / (hi - lo) * height;
    c.strokeStyle = "#3a4a5c";
    c.strokeRect(left, top, w - left - right, height);
    c.fillStyle = "#8fa3b8";
    c.font = "10px system-ui, sans-serif";
    c.textAlign = "right";
    for (const v of [hi - pad, (hi + lo) / 2, lo + pad]) c.fillText(`${v.toFixed(0)}`, left - 3, Y(v) + 3);
    c.save();
    c.translate(10, top + height / 2);
    c.rotate(-Math.PI / 2);
    c.textAlign = "center";
    c.fillText(unit, 0, 0);
    c.restore();
    return Y;
  };
  const area = (Y, lo, hi, color) => {
    c.fillStyle = color;
    c.beginPath();
    f.forEach((fr, i) => (i ? c.lineTo(X(fr), Y(hi[i])) : c.moveTo(X(fr), Y(hi[i]))));
    for (let i = f.length - 1; i >= 0; i--) c.lineTo(X(f[i]), Y(lo[i]));
    c.closePath();
    c.fill();
  };
  const line = (Y, ys, color, dash = [], dots = false) => {
    c.strokeStyle = color;
    c.fillStyle = color;
    c.setLineDash(dash);
    c.lineWidth = 1.5;
    c.beginPath();
    f.forEach((fr, i) => (i ? c.lineTo(X(fr), Y(ys[i])) : c.moveTo(X(fr), Y(ys[i]))));
    c.stroke();
    c.setLineDash([]);
    if (dots) for (let i = 0; i < f.length; i++) c.fillRect(X(f[i]) - 1.5, Y(ys[i]) - 1.5, 3, 3);
  };
  const top1 = 14, top2 = top1 + hMag + gap;
  const Ym = panel(top1, hMag, [bnl.lo, bnl.hi, m.mag], "|G| dB");
  area(Ym, bnl.lo, bnl.hi, "rgba(255,170,60,0.25)");
  area(Ym, bn.lo, bn.hi, "rgba(90,200,250,0.35)");
  line(Ym, m.mag, "#e8eef5", [5, 3]);
  line(Ym, g.mag, "#5ac8fa", [], true);
  const phLo = g.ph.map((p, i) => p - bnl.dp[i]), phHi = g.ph.map((p, i) => p + bnl.dp[i]);
  const Yp = panel(top2, hPh, [phLo, phHi, m.ph], "∠G °");
  area(Yp, phLo, phHi, "rgba(255,170,60,0.25)");
  area(Yp, g.ph.map((p, i) => p - bn.dp[i]), g.ph.map((p, i) => p + bn.dp[i]), "rgba(90,200,250,0.35)");
  line(Yp, m.ph, "#e8eef5", [5, 3]);
  line(Yp, g.ph, "#5ac8fa", [], true);
  c.fillStyle = "#8fa3b8";
  c.textAlign = "center";
  for (const d of [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50]) {
    if (d >= f[0] * 0.999 && d <= f[f.length - 1] * 1.001) c.fillText(`${d}`, X(d), top2 + hPh + 12);
  }
  c.textAlign = "right";
  c.fillText("Hz", left - 12, top2 + hPh + 12);
  c.textAlign = "left";
  const legend = [["#5ac8fa", "BLA"], ["#e8eef5", "fit"], ["rgba(90,200,250,0.7)", "±σ_n"], ["rgba(255,170,60,0.7)", "±σ_nl"]];
  legend.forEach(([col, t], i) => { c.fillStyle = col; c.fillRect(left + 4 + i * 62, 3, 10, 8); c.fillStyle = "#c8d4e0"; c.fillText(t, left + 17 + i * 62, 11); });
}

export class Tune {
  constructor(api, { say, fail, isOperator, loopLive = null }) {
    this.api = api;
    this.say = say;
    this.fail = fail;
    this.isOperator = isOperator;
    this.loopLive = loopLive;   // () => true while the loop's telemetry flows
    this.job = null;
    this.proposal = null;
    this.gains = null;
    this.gainsAsked = 0;     // GET /api/tune/gains sent, and the newest of them whose answer is shown:
    this.gainsShown = 0;     // the 2 s poll's and Apply's can be in flight at once and answer out of order
    this.timer = null;
  }

  start() {
    const root = $("tune");
    root.append(
      el("h2", { text: "Identify & tune" }),
      el("p", { class: "hint", text: "Multisine identification at the present pose on the live loop; the gain rule's proposal is applied only after you confirm it." }),
      el("div", { class: "row tune-exp" },
        el("label", {}, "axis ", el("select", { id: "tune-axis", "aria-label": "identified axis" },
          el("option", { value: "alpha", text: "α" }), el("option", { value: "beta", text: "β" }))),
        el("label", {}, "period ", el("input", { id: "tune-period", type: "number", min: "0.5", max: "20", step: "0.5", value: "2", "aria-label": "multisine period (s)" }), " s"),
        el("label", {}, "M ", el("input", { id: "tune-real", type: "number", min: "2", max: "20", step: "1", value: "4", "aria-label": "realisations" })),
        el("label", {}, "P ", el("input", { id: "tune-periods", type: "number", min: "2", max: "20", step: "1", value: "4", "aria-label": "periods per realisation" }))),
      el("div", { class: "row" },
        el("button", { id: "btn-identify", type: "button" }, "Identify"),
        el("progress", { id: "tune-progress", max: "1", value: "0", "aria-label": "identification progress" }),
        el("span", { id: "tune-status", class: "hint", role: "status", text: "—" })),
      el("canvas", { id: "tune-bode", class: "tune-bode", role: "img", "aria-label": "Bode plot of the identified plant" }),
      el("table", { id: "tune-fit", class: "tune-table", "aria-label": "fitted plant" }),
      el("table", { id: "tune-prop", class: "tune-table", "aria-label": "proposed gains" }),
      el("p", { id: "tune-problems", class: "hint warn", role: "status" }),
      el("div", { class: "row" },
        el("button", { id: "btn-tune-apply", type: "button", disabled: "" }, "Apply gains…"),
        el("button", { id: "btn-tune-revert", type: "button", disabled: "" }, "Revert gains")),
      el("p", { id: "tune-gains", class: "hint", role: "status", text: "gains in effect: —" }),
      el("dialog", { id: "tune-confirm", "aria-label": "confirm the new gains" },
        el("p", { text: "Apply these gains to the live loop? They take effect at the next control period." }),
        el("dl", { id: "tune-confirm-body" }),
        el("div", { class: "row" },
          el("button", { id: "btn-tune-confirm", type: "button" }, "Apply now"),
          el("button", { id: "btn-tune-cancel", type: "button" }, "Cancel"))),
    );
    $("btn-identify").addEventListener("click", () => this.identify());
    $("btn-tune-apply").addEventListener("click", () => this.askApply());
    $("btn-tune-confirm").addEventListener("click", () => this.apply());
    $("btn-tune-cancel").addEventListener("click", () => { $("tune-confirm").close(); this.say("gains not applied"); });
    $("btn-tune-revert").addEventListener("click", () => this.revert());
    this.refreshGains();
    setInterval(() => this.refreshGains(), GAINS_MS);
    setInterval(() => this.updateButtons(), 500);
  }

  updateButtons() {
    const op = this.isOperator();
    const running = this.job && ["running", "analysing"].includes(this.job.state);
    $("btn-identify").disabled = !op || running;
    $("btn-identify").title = op ? "identify the plant at the present pose" : "claim the operator seat first";
    $("btn-tune-apply").disabled = !(op && this.proposal?.acceptable && !this.proposal.applied);
    $("btn-tune-revert").disabled = !(op && this.gains?.previous);
  }

  async refreshGains() {
    // the loop answers for its gains; while it restarts (a pose-source switch) there is nobody to ask,
    // and a refused request would be logged in the page: wait for telemetry to flow again
    if (this.loopLive && !this.loopLive()) { this.updateButtons(); return; }
    const asked = ++this.gainsAsked;
    try {
      const gains = await this.api.get("/api/tune/gains");
      if (asked < this.gainsShown) return;   // older than the gains shown (the buttons follow those)
      this.gainsShown = asked;
      this.gains = gains;
      const g = this.gains.in_effect;
      $("tune-gains").textContent = `gains in effect (${g.source}): k_p ${num(g.kp_nm_per_rad, 4)} N m/rad, k_d ${num(g.kd_nms_per_rad)} N m s/rad, ` +
        `k_i ${integralText(g.ki_nm_per_rad_s)}, ` +
        `repetitive ${num(g.repetitive_gain)} / ${num(g.repetitive_lead_ms)} ms / ${g.repetitive_window}, ${g.estimator_model}`;
      $("tune-gains").dataset.source = g.source;
    } catch { /* the loop restarting: next time */ }
    this.updateButtons();
  }

  async identify() {
    const body = {
      axis: $("tune-axis").value, period_s: Number($("tune-period").value),
      realisations: Number($("tune-real").value), periods: Number($("tune-periods").value),
    };
    try {
      this.job = await this.api.post("/api/tune/identify", body);
    } catch (e) { this.fail("identify")(e); return; }
    this.proposal = null;
    for (const id of ["tune-fit", "tune-prop"]) $(id).replaceChildren();
    $("tune-problems").textContent = "";
    this.say(`identification ${this.job.id}: ${this.job.duration_s} s at α, β = ${this.job.hold_deg.map((v) => v.toFixed(2)).join(", ")}°`);
    this.updateButtons();
    clearInterval(this.timer);
    this.timer = setInterval(() => this.poll(), POLL_MS);
  }

  async poll() {
    let job;
    try { job = await this.api.get(`/api/tune/identify/${this.job.id}`); } catch { return; }
    this.job = job;
    $("tune-progress").value = job.progress ?? 0;
    $("tune-status").textContent = `${job.state} ${Math.round(100 * (job.progress ?? 0))} %`;
    $("tune-status").dataset.state = job.state;
    $("tune-status").dataset.job = job.id;
    if (!["done", "failed", "cancelled"].includes(job.state)) return;
    clearInterval(this.timer);
    if (job.state !== "done") { this.say(`identification ${job.state}: ${job.error ?? ""}`, true); this.updateButtons(); return; }
    this.showFit(job.fit);
    try { this.proposal = await this.api.get(`/api/tune/proposals/${job.proposal_id}`); } catch (e) { this.fail("proposal")(e); return; }
    this.showProposal(this.proposal);
    this.updateButtons();
  }

  showFit(fit) {
    drawBode($("tune-bode"), fit.frf);
    const p = fit.params;
    const rows = [["K", "K_rad_per_nm", "rad/(N m)"], ["f0", "f0_hz", "Hz"], ["D", "damping", ""], ["T_d", "delay_s", "s"]];
    $("tune-fit").replaceChildren(
      el("thead", {}, el("tr", {}, el("th", { text: "fit" }), el("th", { text: "value" }), el("th", { text: "± SE" }), el("th", { text: "" }))),
      el("tbody", {}, ...rows.map(([n, k, u]) => el("tr", { "data-key": k }, el("td", { text: n }), el("td", { text: num(p[k], 4) }),
        el("td", { text: num(p[`${k}_se`], 2) }), el("td", { text: u }))),
      el("tr", {}, el("td", { text: "σ_nl/σ_n" }), el("td", { text: num(p.sigma_ratio_median) }), el("td", { text: "median" }), el("td", { text: `${p.n_lines} lines` }))));
  }

  showProposal(pr) {
    const r = pr.repetitive ?? {};
    const rows = pr.kp_nm_per_rad == null ? [] : [
      ["k_p", `${num(pr.kp_nm_per_rad, 4)} N m/rad`], ["k_d", `${num(pr.kd_nms_per_rad)} N m s/rad`],
      ["k_i", proposalIntegral(pr)], ["estimator", pr.estimator_model],
      ["repetitive", `gain ${num(r.gain)}, lead ${num(r.lead_ms)} ms, Q ${r.window}`],
      ["GM / PM", `${pr.gain_margin_db == null ? "∞" : num(pr.gain_margin_db)} dB / ${pr.phase_margin_deg == null ? "∞ (no crossover)" : `${num(pr.phase_margin_deg)}°`}`],
      ["bandwidth", `${num(pr.closed_loop_bandwidth_hz)} Hz closed loop`]];
    $("tune-prop").replaceChildren(
      el("thead", {}, el("tr", {}, el("th", { text: `proposal ${pr.id}` }), el("th", { text: pr.acceptable ? "acceptable" : "refused" }))),
      el("tbody", {}, ...rows.map(([k, v]) => el("tr", {}, el("td", { text: k }), el("td", { text: v })))));
    $("tune-prop").dataset.proposal = pr.id;
    $("tune-problems").textContent = pr.acceptable ? "" : `refused: ${pr.problems.join("; ")}`;
  }

  askApply() {
    const pr = this.proposal;
    if (!pr?.acceptable) return;
    const r = pr.repetitive;
    $("tune-confirm-body").replaceChildren(...[["k_p", `${num(pr.kp_nm_per_rad, 4)} N m/rad`], ["k_d", `${num(pr.kd_nms_per_rad)} N m s/rad`],
      ["k_i", proposalIntegral(pr)], ["estimator", pr.estimator_model], ["repetitive", `${num(r.gain)} / ${num(r.lead_ms)} ms / ${r.window}`]]
      .flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { text: v })]));
    $("tune-confirm").showModal();
  }

  async apply() {
    $("tune-confirm").close();
    try {
      const g = await this.api.post(`/api/tune/proposals/${this.proposal.id}/apply`);
      this.proposal.applied = true;
      this.say(`gains of proposal ${g.in_effect.source} in effect`);
    } catch (e) { this.fail("apply")(e); }
    await this.refreshGains();
  }

  async revert() {
    try {
      const g = await this.api.post("/api/tune/revert");
      this.say(`gains reverted to ${g.in_effect.source}`);
    } catch (e) { this.fail("revert")(e); }
    await this.refreshGains();
  }
}
