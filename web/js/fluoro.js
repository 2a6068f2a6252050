// Pose feedback panel: the pose-source choice (GET/POST /api/pose_source, docs/architecture.md §7.7)
// and, with fluoroscopy, the two simulated X-ray views (AP and lateral) with the detected magnet
// drawn over them, at the exposures' frame rate.  Frames come from GET /api/fluoro/frame?after=k,
// which answers once an exposure newer than k exists, so one request per frame; the images are PNGs
// the server encoded (the loop only copied the pixels); the overlay is drawn here from the
// detected magnet's ends in the image's pixels.

const $ = (id) => document.getElementById(id);
const OVERLAY = "#00e676";

function loadImage(src) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error("undecodable fluoroscopy image"));
    img.src = src;
  });
}

/** Draw one view: the ROI image scaled to the canvas, the magnet back → tip and a ring at the tip. */
function drawView(canvas, img, view) {
  const ctx = canvas.getContext("2d");
  const size = view.roi.size;
  const s = canvas.width / size;
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(img, 0, 0, canvas.width, canvas.height);
  const ov = view.overlay;
  if (!ov) {
    canvas.dataset.tip = "";
    return;
  }
  const [bu, bv] = ov.back_px.map((x) => (x + 0.5) * s);
  const [tu, tv] = ov.tip_px.map((x) => (x + 0.5) * s);
  ctx.strokeStyle = OVERLAY;
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(bu, bv);
  ctx.lineTo(tu, tv);
  ctx.stroke();
  ctx.beginPath();
  ctx.arc(tu, tv, 6, 0, 2 * Math.PI);
  ctx.stroke();
  canvas.dataset.tip = `${tu.toFixed(1)},${tv.toFixed(1)}`;   // canvas pixels (tests read it)
}

export class FluoroPanel {
  constructor(api, { say, fail, isOperator, mode, state }) {
    this.api = api;
    this.say = say;
    this.fail = fail;
    this.isOperator = isOperator;
    this.mode = mode;                // () => the loop's mode from the newest telemetry frame
    this.state = state;              // () => its state (a latched fault or e-stop is not idle)
    this.source = null;
    this.after = 0;
    this.running = false;
    this.pumping = Promise.resolve();
    this.halt = false;
    this.shown = 0;
    this.rateT0 = performance.now();
    this.rateN = 0;
  }

  async start() {
    $("btn-pose-source").addEventListener("click", () => this.switchTo($("pose-source").value));
    document.addEventListener("visibilitychange", () => { if (!document.hidden) this.pump(); });
    await this.refresh();
    setInterval(() => this.renderControls(), 500);
  }

  async refresh() {
    try {
      const st = await this.api.get("/api/pose_source");
      this.setSource(st.pose_source);
    } catch (e) { this.fail("pose source")(e); }
  }

  setSource(src) {
    this.source = src;
    if (document.activeElement !== $("pose-source")) $("pose-source").value = src;
    $("pose-source-now").textContent = src.replace("_", " ");
    $("fluoro-views").hidden = src !== "fluoroscopy";
    if (src === "fluoroscopy") this.pump();
  }

  /** The switch button: the seat held, mode and state idle (the server's rule), a different source chosen. */
  renderControls() {
    const sel = $("pose-source").value;
    const latched = ["fault", "estop"].includes(this.state());
    const ok = this.isOperator() && this.mode() === "idle" && !latched && sel !== this.source && !this.switching;
    $("btn-pose-source").disabled = !ok;
    $("pose-source").disabled = !this.isOperator() || Boolean(this.switching);
    let hint = "Switching restarts the control loop: only in mode Idle, with the seat held.";
    if (this.switching) hint = `switching to ${this.switching.replace("_", " ")}… (the loop restarts)`;
    else if (!this.isOperator()) hint = "Claim the operator seat to switch the pose source.";
    else if (this.mode() !== "idle") hint = "Set the mode to Idle to switch the pose source (the loop restarts).";
    else if (latched) hint = `Reset the latched ${this.state() === "estop" ? "E-stop" : "fault"} to switch the pose source.`;
    if ($("pose-source-hint").textContent !== hint) $("pose-source-hint").textContent = hint;
  }

  async switchTo(src) {
    this.switching = src;
    this.renderControls();
    // let the frame request in flight finish first: after the switch it would be refused
    this.halt = true;
    await this.pumping;
    this.halt = false;
    try {
      const r = await this.api.post("/api/pose_source", { pose_source: src });
      this.say(`pose source: ${r.pose_source.replace("_", " ")}${r.changed ? " (loop restarted)" : ""}`);
      this.after = 0;
      this.setSource(r.pose_source);
    } catch (e) {
      this.fail("pose source")(e);
      await this.refresh();
    } finally {
      this.switching = null;
      this.renderControls();
    }
  }

  /** Fetch frames back to back while fluoroscopy is the source and the tab is visible. */
  pump() {
    if (!this.running) this.pumping = this.frames();
    return this.pumping;
  }

  async frames() {
    this.running = true;
    try {
      while (this.source === "fluoroscopy" && !document.hidden && !this.halt) {
        let f;
        try {
          f = await this.api.get(`/api/fluoro/frame?after=${this.after}`);
        } catch (e) {
          if (e.status === 409) { await this.refresh(); if (this.source !== "fluoroscopy") break; }
          await new Promise((r) => setTimeout(r, 500));
          continue;
        }
        if (!f.views) continue;                       // no exposure yet
        if (f.index < this.after) this.after = 0;     // a new loop counts from 1 again
        if (f.index === this.after) continue;
        this.after = f.index;
        await this.show(f);
      }
    } finally {
      this.running = false;
    }
  }

  async show(f) {
    const canvases = [$("fluoro-ap"), $("fluoro-lat")];
    const imgs = await Promise.all(f.views.map((v) => loadImage(`data:image/png;base64,${v.png_base64}`)));
    f.views.forEach((v, k) => {
      drawView(canvases[k], imgs[k], v);
      canvases[k].dataset.index = String(f.index);
      const label = $(k === 0 ? "fluoro-ap-label" : "fluoro-lat-label");
      label.textContent = `${v.name} · ROI ${v.roi.size} px at (${v.roi.u0}, ${v.roi.v0}) of ${f.detector_px}`;
    });
    this.shown++;
    this.rateN++;
    const now = performance.now();
    if (now - this.rateT0 >= 1000) {
      $("fluoro-rate").textContent = `${(this.rateN * 1000 / (now - this.rateT0)).toFixed(1)} / ${f.frame_rate_hz} frames/s`;
      this.rateN = 0;
      this.rateT0 = now;
    }
    $("fluoro-status").textContent = f.valid ? `exposure ${f.index} · tip found`
      : `exposure ${f.index} · tip not found (${f.reason})`;
  }
}
