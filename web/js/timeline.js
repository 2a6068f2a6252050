// Session timeline strip (docs/architecture.md §7.6): every event of the server's timeline at its
// time over the last few minutes; constraint-activity episodes as bars from start to end; clicking
// an event shows its details.  Events come from GET /api/events (the backlog, in pages) and then
// /ws/events (pushed; a reconnect asks for those after the last id seen, so none is lost while the
// server's bounded log still holds them).

const WS_BACKOFF_MAX_MS = 4000;
const MAX_EVENTS = 2000;          // kept in the page (the server keeps server.events_max)
const PAGE = 1000;
const LANES = 3;                  // rows of markers in the strip (style.css: .tl-strip height)
const LANE_PX = 9;
const MARK_PX = 10;               // a marker's width plus a gap

/** Colour group of each kind (CSS class `tl-<group>`). */
const GROUP = {
  claim: "seat", release: "seat",
  mode: "mode", repetitive: "mode", gains: "mode", pose_source: "mode",
  fault: "fault", estop: "fault", loop_died: "fault",
  fault_cleared: "ok", reset: "ok", loop_started: "ok", loop_restarted: "ok", pose_reacquired: "ok",
  trial_started: "trial", trial_finished: "trial", trial_cancel: "trial", trial_interrupted: "trial",
  constraint_start: "limit", constraint_end: "limit",
};

const wsUrl = (path) => `${location.protocol === "https:" ? "wss:" : "ws:"}//${location.host}${path}`;

function clock(tUnixS) {
  const d = new Date(tUnixS * 1000);
  const p = (n, w = 2) => String(n).padStart(w, "0");
  return `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}.${p(d.getMilliseconds(), 3)}`;
}

export class Timeline {
  /**
   * @param api    the console's Api (GET /api/events)
   * @param strip  the strip element (markers are absolutely positioned buttons inside it)
   * @param detail the details element (shown on a click)
   * @param windowSel a <select> of the window length in seconds
   */
  constructor(api, { strip, detail, windowSel, axis }) {
    this.api = api;
    this.strip = strip;
    this.detail = detail;
    this.windowSel = windowSel;
    this.axis = axis;
    this.events = [];              // oldest first
    this.byId = new Map();
    this.lastId = 0;
    this.marks = new Map();        // event id → marker element
    this.bars = new Map();         // constraint_start id → bar element
    this.selected = null;
    this.heldNow = null;           // the strip's clock while the pointer is over it (markers hold still)
    this.drawnNow = null;          // the clock of the last render
    this.offsetS = 0;              // server clock − this page's clock (from the telemetry's server_t)
    this.ws = null;
    this.backoffMs = 250;
    this.closed = false;
  }

  /** The server's Unix time of a telemetry message just received (keeps the strip on its clock). */
  serverTime(serverTS) {
    if (Number.isFinite(serverTS)) this.offsetS = serverTS - Date.now() / 1000;
  }

  now() { return Date.now() / 1000 + this.offsetS; }

  get windowS() { return Number(this.windowSel?.value) || 300; }

  async start() {
    this.windowSel?.addEventListener("change", () => this.render());
    this.detail.querySelector("[data-close]")?.addEventListener("click", () => this.select(null));
    // a marker does not slide away under the pointer: the strip stops scrolling while it is hovered
    this.strip.addEventListener("pointerenter", () => { this.heldNow = this.drawnNow ?? this.now(); });
    this.strip.addEventListener("pointerleave", () => { this.heldNow = null; this.render(); });
    await this.backfill();
    this.connect();
    this.render();
    this.timer = setInterval(() => this.render(), 1000);
  }

  async backfill() {
    for (;;) {
      let page;
      try { page = await this.api.get(`/api/events?since=${this.lastId}&limit=${PAGE}`); } catch { return; }
      for (const ev of page.events) this.add(ev);
      if (page.events.length < PAGE) return;
    }
  }

  connect() {
    if (this.closed) return;
    const ws = new WebSocket(wsUrl(`/ws/events?since=${this.lastId}`));
    this.ws = ws;
    ws.onopen = () => { this.backoffMs = 250; };
    ws.onmessage = (m) => {
      let ev;
      try { ev = JSON.parse(m.data); } catch { return; }
      if (ev.type === "event") { this.add(ev); this.render(); }
    };
    ws.onclose = () => {
      this.ws = null;
      if (this.closed) return;
      setTimeout(() => this.connect(), this.backoffMs);
      this.backoffMs = Math.min(WS_BACKOFF_MAX_MS, this.backoffMs * 2);
    };
    ws.onerror = () => {};
  }

  stop() {
    this.closed = true;
    clearInterval(this.timer);
    this.ws?.close();
  }

  add(ev) {
    if (!(ev.id > this.lastId)) return;      // already seen (a reconnect's backlog overlaps)
    this.lastId = ev.id;
    this.events.push(ev);
    this.byId.set(ev.id, ev);
    while (this.events.length > MAX_EVENTS) this.byId.delete(this.events.shift().id);
  }

  /** Left edge (%) of Unix time t in the window ending now. */
  pos(t, now, w) { return Math.max(0, Math.min(100, 100 * (1 - (now - t) / w))); }

  render() {
    const now = this.heldNow ?? this.now();
    this.drawnNow = now;           // the clock the markers stand at (held from here on hover)
    const w = this.windowS;
    const t0 = now - w;
    const keep = new Set();
    const keepBars = new Set();
    const widthPx = this.strip.clientWidth || 1000;
    const laneEnd = new Array(LANES).fill(-Infinity);     // right edge (px) of the last marker per lane
    for (const ev of this.events) {
      if (ev.kind === "constraint_start" || ev.kind === "constraint_end") {
        const startId = ev.kind === "constraint_start" ? ev.id : ev.data?.start_id;
        const start = this.byId.get(startId);
        const tStart = start ? start.t : ev.data?.t_start ?? ev.t;
        const end = ev.kind === "constraint_end" ? ev : this.endOf(ev.id);
        const tEnd = end ? end.t : now;
        if (tEnd >= t0 && (ev.kind === "constraint_start" || !start)) {
          keepBars.add(startId ?? ev.id);
          this.bar(startId ?? ev.id, tStart, tEnd, now, w, end ?? ev);
        }
      }
      if (ev.t < t0) continue;
      keep.add(ev.id);
      let m = this.marks.get(ev.id);
      if (!m) {
        // list items, not buttons: the page's own buttons (Claim, Reset, …) keep their names unique
        m = document.createElement("span");
        m.setAttribute("role", "listitem");
        m.tabIndex = 0;
        m.className = `tl-ev tl-${GROUP[ev.kind] ?? "other"}`;
        m.dataset.kind = ev.kind;
        m.dataset.id = String(ev.id);
        m.title = `${clock(ev.t)} ${ev.kind}: ${ev.message}`;
        m.setAttribute("aria-label", `${ev.kind} at ${clock(ev.t)}`);
        m.addEventListener("click", () => this.select(ev.id));
        m.addEventListener("keydown", (k) => { if (k.key === "Enter") this.select(ev.id); });
        this.strip.append(m);
        this.marks.set(ev.id, m);
      }
      const left = this.pos(ev.t, now, w);
      // markers closer than their width go to the next lane (the newest on top where all are taken)
      const x = (left / 100) * widthPx;
      let lane = laneEnd.findIndex((e) => e <= x - MARK_PX);
      if (lane < 0) lane = LANES - 1;
      laneEnd[lane] = x;
      m.style.left = `${left.toFixed(3)}%`;
      m.style.top = `${1 + lane * LANE_PX}px`;
      m.classList.toggle("sel", this.selected === ev.id);
    }
    for (const [id, m] of this.marks) if (!keep.has(id)) { m.remove(); this.marks.delete(id); }
    for (const [id, b] of this.bars) if (!keepBars.has(id)) { b.remove(); this.bars.delete(id); }
    if (this.axis) {
      const label = w >= 120 ? `−${Math.round(w / 60)} min` : `−${w} s`;
      if (this.axis.textContent !== label) this.axis.textContent = label;
    }
  }

  endOf(startId) {
    for (let k = this.events.length - 1; k >= 0; k--) {
      const e = this.events[k];
      if (e.kind === "constraint_end" && e.data?.start_id === startId) return e;
      if (e.id <= startId) return null;
    }
    return null;
  }

  bar(id, tStart, tEnd, now, w, ev) {
    let b = this.bars.get(id);
    if (!b) {
      b = document.createElement("div");
      b.className = "tl-bar";
      b.addEventListener("click", () => this.select(this.endOf(id)?.id ?? id));
      this.strip.prepend(b);
      this.bars.set(id, b);
    }
    const a = this.pos(tStart, now, w);
    const z = this.pos(tEnd, now, w);
    b.style.left = `${a.toFixed(3)}%`;
    b.style.width = `${Math.max(0.2, z - a).toFixed(3)}%`;
    b.title = ev.kind === "constraint_end" ? ev.message : "current limit active";
  }

  select(id) {
    this.selected = id;
    const ev = id == null ? null : this.byId.get(id);
    for (const [mid, m] of this.marks) m.classList.toggle("sel", mid === id);
    this.detail.hidden = !ev;
    if (!ev) return;
    const rows = [
      ["event", `${ev.kind} (#${ev.id})`],
      ["time", `${clock(ev.t)}${ev.t_loop_s != null ? ` · loop t ${ev.t_loop_s.toFixed(3)} s` : ""}`],
      ["source", ev.source],
      ["message", ev.message],
    ];
    if (ev.duration_s != null) rows.push(["duration", `${ev.duration_s.toFixed(3)} s`]);
    for (const [k, v] of Object.entries(ev.data ?? {})) rows.push([k, typeof v === "object" ? JSON.stringify(v) : String(v)]);
    const dl = this.detail.querySelector("dl");
    dl.replaceChildren();
    for (const [k, v] of rows) {
      const dt = document.createElement("dt");
      dt.textContent = k;
      const dd = document.createElement("dd");
      dd.textContent = v;
      dl.append(dt, dd);
    }
  }
}
