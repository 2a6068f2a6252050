// Live plots (uPlot, vendored in web/vendor/uplot): tip angles, coil currents with limits and the
// pinv solution, torque residual (log), field magnitude and field–dipole angle.  Telemetry frames
// go into ring buffers; the charts redraw from requestAnimationFrame, at most once per frame.

import { RingColumns } from "./ring.js";

const uPlot = window.uPlot;

export const COLUMNS = [
  "t", "alpha", "beta", "alpha_ref", "beta_ref",
  "i0", "i1", "i2", "p0", "p1", "p2", "lim_hi", "lim_lo",
  "residual", "b_mt", "angle_deg", "active",
];

const C = {
  // solid lines only: dashed strokes are expensive to rasterise on machines without a GPU
  alpha: "#4fc3f7", beta: "#ffb74d", alphaRef: "rgba(79, 195, 247, 0.45)", betaRef: "rgba(255, 183, 77, 0.45)",
  pinv: ["rgba(239, 83, 80, 0.55)", "rgba(102, 187, 106, 0.55)", "rgba(66, 165, 245, 0.55)"],
  coil: ["#ef5350", "#66bb6a", "#42a5f5"], limit: "#ff1744", residual: "#ce93d8",
  field: "#80cbc4", angle: "#fff176", axis: "#b0bec5", grid: "rgba(255,255,255,0.08)",
  band: "rgba(255, 82, 82, 0.16)",
};

/** Angle between the field b and the dipole direction n, degrees (NaN if |b| = 0). */
export function fieldDipoleAngleDeg(b, n) {
  if (!b || !n) return NaN;
  const bb = Math.hypot(b[0], b[1], b[2]);
  const nn = Math.hypot(n[0], n[1], n[2]);
  if (!(bb > 0) || !(nn > 0)) return NaN;
  const c = (b[0] * n[0] + b[1] * n[1] + b[2] * n[2]) / (bb * nn);
  return (Math.acos(Math.max(-1, Math.min(1, c))) * 180) / Math.PI;
}

/** One telemetry frame → one ring row (COLUMNS order). */
export function frameToRow(f) {
  const cur = f.currents ?? {};
  const cmd = cur.cmd ?? [];
  const pinv = cur.pinv ?? [];
  const lim = cur.limit ?? 45;
  const b = f.field?.b;
  const bmt = b ? Math.hypot(b[0], b[1], b[2]) * 1e3 : NaN;
  const res = f.torque?.residual_rel;
  return [
    f.t, f.tip?.alpha_deg, f.tip?.beta_deg, f.ref?.alpha_deg, f.ref?.beta_deg,
    cmd[0], cmd[1], cmd[2], pinv[0], pinv[1], pinv[2], lim, -lim,
    // log10, clamped at 1e-9 (the floor of the axis) so an exact solve stays on the plot
    res == null ? NaN : Math.log10(Math.max(res, 1e-9)),
    bmt, f.field?.field_dipole_deg ?? fieldDipoleAngleDeg(b, f.tip?.n),
    f.allocation?.active_constraint ? 1 : 0,
  ];
}

function axis(label, extra = {}) {
  return {
    label, stroke: C.axis, size: 46, labelSize: 16,
    grid: { stroke: C.grid, width: 1 }, ticks: { stroke: C.grid, width: 1 },
    font: "11px system-ui, sans-serif", labelFont: "11px system-ui, sans-serif", ...extra,
  };
}

const xAxis = () => axis("t (s)", { size: 30, labelSize: 0, label: null });
// 1 px lines: wider (anti-aliased) strokes cost ~4x more to rasterise without a GPU (noisy data)
const line = (label, stroke, extra = {}) => ({ label, stroke, width: 1, points: { show: false }, ...extra });

// Shades the x intervals where `active` is 1 behind the series (constraint active).
function bandsPlugin(ring) {
  return {
    hooks: {
      drawClear: [(u) => {
        const n = ring.length;
        if (n === 0) return;
        const act = ring.view("active");
        const t = ring.view("t");
        const { ctx } = u;
        const { top, height } = u.bbox;
        const { left, width } = u.bbox;
        ctx.save();
        ctx.beginPath();
        ctx.rect(left, top, width, height);
        ctx.clip();
        ctx.fillStyle = C.band;
        let i = 0;
        while (i < n) {
          if (act[i] !== 1) { i++; continue; }
          let j = i;
          while (j + 1 < n && act[j + 1] === 1) j++;
          const x0 = u.valToPos(t[i], "x", true);
          const x1 = u.valToPos(t[Math.min(j + 1, n - 1)], "x", true);
          ctx.fillRect(x0, top, Math.max(1, x1 - x0), height);
          i = j + 1;
        }
        ctx.restore();
      }],
    },
  };
}

export class LivePlots {
  /**
   * @param {Object<string, HTMLElement>} els containers: angles, currents, residual, field
   * @param {number} windowS seconds shown; @param {number} rateHz expected telemetry rate
   */
  constructor(els, { windowS = 20, rateHz = 60 } = {}) {
    this.ring = new RingColumns(Math.ceil(windowS * rateHz * 1.25), COLUMNS);
    this.windowS = windowS;
    this.dirty = false;
    this.renders = 0;         // chart redraws that drew new data
    this.drawMs = 0;          // time spent in them (ms, for the diagnostics)
    this.lastT = -Infinity;
    this.els = els;
    const opts = (title, series, scales, axes, plugins = []) => ({
      title, width: 400, height: 150, series: [{ label: "t (s)" }, ...series],
      scales: { x: { time: false }, ...scales }, axes: [xAxis(), ...axes], plugins,
      legend: { show: true, live: false }, cursor: { show: false }, pxAlign: 0,
    });
    const mk = (el, o, cols) => ({ u: new uPlot(o, cols.map(() => []), el), cols, el });
    this.charts = [
      mk(els.angles, opts("Tip angles (°)", [
        line("α", C.alpha), line("β", C.beta),
        line("α ref", C.alphaRef, { width: 1 }), line("β ref", C.betaRef, { width: 1 }),
      ], {}, [axis("deg")]), ["t", "alpha", "beta", "alpha_ref", "beta_ref"]),
      mk(els.currents, opts("Coil currents (A)", [
        line("i0", C.coil[0]), line("i1", C.coil[1]), line("i2", C.coil[2]),
        line("i0 pinv", C.pinv[0], { width: 1 }),
        line("i1 pinv", C.pinv[1], { width: 1 }),
        line("i2 pinv", C.pinv[2], { width: 1 }),
        line("+limit", C.limit, { width: 1 }), line("−limit", C.limit, { width: 1 }),
      ], {}, [axis("A")], [bandsPlugin(this.ring)]),
      ["t", "i0", "i1", "i2", "p0", "p1", "p2", "lim_hi", "lim_lo"]),
      // log scale drawn as log10 on a linear axis (robust ticks): 1e-9 … 1e0
      mk(els.residual, opts("Torque residual ‖Λi − τ‖/‖τ‖ (log)", [line("residual", C.residual)],
        { y: { range: [-9, 0] } },
        [axis("rel", {
          splits: () => [-9, -8, -7, -6, -5, -4, -3, -2, -1, 0],
          values: (u, vals) => vals.map((v) => (v % 3 === 0 ? `1e${v}` : "")),
        })]), ["t", "residual"]),
      mk(els.field, opts("Field |b| (mT) and field–dipole angle (°)", [
        line("|b| mT", C.field), line("∠(b, n) °", C.angle, { scale: "deg" }),
      ], { y: { range: (u, lo, hi) => [0, Math.max(1, (hi || 0) * 1.1)] }, deg: { range: [0, 180] } }, [axis("mT"), axis("deg", { scale: "deg", side: 1, grid: { show: false } })]),
      ["t", "b_mt", "angle_deg"]),
    ];
    let pending = false;
    this._resize = new ResizeObserver(() => {
      if (pending) return;
      pending = true;
      requestAnimationFrame(() => { pending = false; this.resize(); });
    });
    for (const c of this.charts) this._resize.observe(c.el);
    this.resize();
  }

  resize() {
    for (const c of this.charts) {
      const root = c.u.root;
      const extra = (root.querySelector(".u-title")?.offsetHeight ?? 0) + (root.querySelector(".u-legend")?.offsetHeight ?? 0);
      const w = Math.max(200, Math.floor(c.el.clientWidth - 8));
      const h = Math.max(80, Math.floor((c.el.clientHeight || 150) - extra - 6));
      if (c.u.width !== w || c.u.height !== h) c.u.setSize({ width: w, height: h });
    }
  }

  /** Add a telemetry frame (drops frames that go back in time, e.g. after a loop restart: clears). */
  push(frame) {
    if (typeof frame.t !== "number" || !Number.isFinite(frame.t)) return;
    if (frame.t < this.lastT) this.ring.clear();
    this.lastT = frame.t;
    this.ring.push(frameToRow(frame));
    this.dirty = true;
  }

  /** Redraw if new data arrived since the last call (call from requestAnimationFrame). */
  draw() {
    if (!this.dirty) return false;
    this.dirty = false;
    const t0 = performance.now();
    const r = this.ring;
    // only the last windowS seconds
    const t = r.view("t");
    const tEnd = t[t.length - 1];
    let i0 = 0;
    while (i0 < t.length - 1 && t[i0] < tEnd - this.windowS) i0++;
    for (const c of this.charts) {
      c.u.setData(c.cols.map((name) => r.view(name).subarray(i0)));
    }
    this.renders++;
    this.drawMs += performance.now() - t0;
    return true;
  }

  /** Number of samples currently held (for tests and the status line). */
  get length() { return this.ring.length; }
}
