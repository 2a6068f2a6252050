// Trials panel: start a preset (config/trials/) or a pasted/loaded spec, follow progress, open the
// results (metrics table and figure) and download the recording.

import { load as loadYaml } from "../vendor/js-yaml/js-yaml.esm.min.js";

// Spec fields that only shape a batch twin (control/trials.py LIVE_FIXED_FIELDS).
const LIVE_FIXED = ["environment", "tip_distance_m", "tip_position_m", "pose_rate_hz", "pose_source", "estimator_model"];

const $ = (id) => document.getElementById(id);
const POLL_MS = 1000;

function el(tag, props = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v != null) e.setAttribute(k, v);
  }
  e.append(...children.filter((c) => c != null));
  return e;
}

function fmt(v) {
  if (typeof v === "number") {
    if (!Number.isFinite(v)) return String(v);
    const a = Math.abs(v);
    return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(3) : String(Number(v.toPrecision(4)));
  }
  if (Array.isArray(v)) return v.map(fmt).join(", ");
  if (v && typeof v === "object") return Object.entries(v).map(([k, x]) => `${k}: ${fmt(x)}`).join("; ");
  return String(v);
}

/** Parse a spec text as JSON, else YAML; the result must be a mapping. */
export function parseSpec(text) {
  const t = text.trim();
  if (!t) throw new Error("the spec is empty");
  let spec;
  if (t.startsWith("{")) spec = JSON.parse(t);
  else spec = loadYaml(t);
  if (!spec || typeof spec !== "object" || Array.isArray(spec)) throw new Error("the spec must be a mapping");
  return spec;
}

export class Trials {
  constructor(api, { say, fail, isOperator }) {
    this.api = api;
    this.say = say;
    this.fail = fail;
    this.isOperator = isOperator;
    this.presets = [];
    this.selected = null;
    this.rows = new Map();
    this.timer = null;
  }

  async start() {
    $("btn-trial-start").addEventListener("click", () => this.startPreset());
    $("btn-trial-spec").addEventListener("click", () => this.startText());
    $("trial-file").addEventListener("change", async (e) => {
      const f = e.target.files?.[0];
      if (f) $("trial-spec").value = await f.text();
    });
    $("trial-preset").addEventListener("change", () => this.previewPreset());
    await this.loadPresets();
    await this.refresh();
    this.timer = setInterval(() => this.refresh(), POLL_MS);
  }

  /** Presets come from the server if it publishes an endpoint (looked up in /openapi.json). */
  async loadPresets() {
    const sel = $("trial-preset");
    this.presets = [];
    try {
      const paths = Object.keys((await this.api.get("/openapi.json")).paths ?? {});
      const ep = paths.find((p) => /^\/api\/(trials\/)?presets$/.test(p));
      if (ep) {
        const r = await this.api.get(ep);
        this.presets = Array.isArray(r) ? r : (r.presets ?? []);
      }
    } catch { this.presets = []; }
    sel.replaceChildren();
    if (this.presets.length === 0) {
      sel.append(el("option", { value: "" }, "(no presets from the server — paste a spec below)"));
      $("btn-trial-start").disabled = true;
      return;
    }
    $("btn-trial-start").disabled = false;
    for (const p of this.presets) {
      const name = typeof p === "string" ? p : (p.name ?? p.file ?? p.id);
      sel.append(el("option", { value: name }, name + (p.description ? ` — ${p.description}` : "")));
    }
    this.previewPreset();
  }

  presetSpec(name) {
    const p = this.presets.find((x) => (typeof x === "string" ? x : (x.name ?? x.file ?? x.id)) === name);
    return p && typeof p === "object" ? (p.spec ?? null) : null;
  }

  previewPreset() {
    const spec = this.presetSpec($("trial-preset").value);
    if (spec && !$("trial-spec").value.trim()) $("trial-spec").value = JSON.stringify(spec, null, 2);
  }

  async submit(spec) {
    const realtime = $("trial-realtime").checked;
    if (realtime && this.isOperator()) {
      this.say("a live trial takes the system: release the operator seat first", true);
      return;
    }
    try {
      const body = { ...spec, realtime };
      // a live trial runs on the system as it is: what only shapes a batch twin is left out
      const kept = realtime ? LIVE_FIXED.filter((k) => body[k] != null) : [];
      kept.forEach((k) => delete body[k]);
      const r = await this.api.call("POST", "/api/trials", body, { auth: false });
      this.say(`trial ${r.id} started` + (kept.length ? ` on the live system (its own ${kept.join(", ")})` : ""));
      this.selected = r.id;
      await this.refresh();
    } catch (e) { this.fail("trial")(e); }
  }

  async startPreset() {
    const name = $("trial-preset").value;
    const spec = this.presetSpec(name);
    if (!spec) { this.say(`preset ${name}: the server sent no spec`, true); return; }
    await this.submit(spec);
  }

  async startText() {
    let spec;
    try { spec = parseSpec($("trial-spec").value); } catch (e) {
      this.say(`spec: ${e.message}`, true);
      return;
    }
    delete spec.realtime;
    await this.submit(spec);
  }

  async refresh() {
    let list;
    try {
      const r = await this.api.get("/api/trials");
      list = Array.isArray(r) ? r : (r.trials ?? []);
    } catch { return; }
    const tbody = $("trial-rows");
    const seen = new Set();
    for (const t of list.slice(-12).reverse()) {
      seen.add(t.id);
      const progress = Number(t.progress ?? (t.status === "done" ? 1 : 0));
      const key = `${t.status}|${progress.toFixed(2)}`;
      let row = this.rows.get(t.id);
      if (!row) {
        const open = el("button", { type: "button", onclick: () => this.open(t.id) }, "Results");
        const cancel = el("button", { type: "button", onclick: () => this.cancel(t.id) }, "Cancel");
        const tr = el("tr", {}, el("td", {}, t.name ?? t.spec?.name ?? t.id), el("td"), el("td"),
          el("td", {}, open, cancel));
        row = { tr, key: "", open, cancel };
        this.rows.set(t.id, row);
        tbody.prepend(tr);
      }
      if (row.key !== key) {
        row.key = key;
        row.tr.children[1].textContent = t.status ?? "?";
        const bar = el("progress", { max: "1", value: String(progress), "aria-label": `progress ${t.id}` });
        row.tr.children[2].replaceChildren(bar, ` ${Math.round(progress * 100)} %`);
        const running = t.status === "running" || t.status === "queued" || t.status === "pending";
        row.cancel.hidden = !running;
        row.open.disabled = running;
        if (this.selected === t.id && !running && t.status !== row.shown) {
          row.shown = t.status;
          this.open(t.id);
        }
      }
      row.tr.classList.toggle("sel", this.selected === t.id);
    }
    for (const [id, row] of this.rows) if (!seen.has(id)) { row.tr.remove(); this.rows.delete(id); }
  }

  async cancel(id) {
    try { await this.api.post(`/api/trials/${encodeURIComponent(id)}/cancel`); } catch (e) { this.fail("cancel")(e); }
  }

  async open(id) {
    this.selected = id;
    let t;
    try { t = await this.api.get(`/api/trials/${encodeURIComponent(id)}`); } catch (e) { this.fail("trial")(e); return; }
    const box = $("trial-detail");
    box.hidden = false;
    const base = `/api/trials/${encodeURIComponent(id)}`;
    const parts = [el("h2", {}, `Results — ${t.name ?? t.spec?.name ?? id} (${t.status})`)];
    if (t.error) parts.push(el("p", { class: "msg err" }, String(t.error)));
    const metrics = t.metrics ?? {};
    const rows = Object.entries(metrics).map(([k, v]) => el("tr", {}, el("td", {}, k), el("td", {}, fmt(v))));
    if (rows.length) parts.push(el("table", { "aria-label": "trial metrics" }, el("tbody", {}, ...rows)));
    if (t.status === "done" || t.status === "finished" || t.status === "completed") {
      const has = (k) => !t.paths || Boolean(t.paths[k]);
      if (has("figure")) parts.push(el("img", { src: `${base}/figure`, alt: `figure of trial ${t.name ?? id}` }));
      const links = [];
      if (has("recording")) links.push(el("a", { href: `${base}/recording`, download: "" }, "download recording"));
      if (has("timeseries")) links.push(el("a", { href: `${base}/timeseries`, download: "" }, "time series (CSV)"));
      parts.push(el("p", {}, ...links.flatMap((a, i) => (i ? [" · ", a] : [a]))));
    }
    box.replaceChildren(...parts);
    box.scrollIntoView({ block: "nearest" });
  }
}
