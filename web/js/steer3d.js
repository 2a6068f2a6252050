// Pairing the 3D view with the operator's seat for click-to-steer (docs/architecture.md §7.8).
// A 3D viewer asks ("Steer from this view" shows a 4-digit code there); while we hold the seat
// this strip lists the waiting codes every 2 s and "Allow" pairs the one that matches the code
// in our own 3D view.  The seat token stays here: the 3D port only learns that it is paired.

export class Steer3d {
  /** @param {import("./net.js").Api} api
   *  @param {{isOperator: () => boolean, say: Function}} hooks  isOperator: we hold the seat and a 3D view runs */
  constructor(api, el, hooks) {
    this.api = api;
    this.el = el;
    this.hooks = hooks;
    this.shown = "";
  }

  start() { this.poll(); setInterval(() => this.poll(), 2000); }

  async poll() {
    if (!this.hooks.isOperator()) { this.render(null); return; }
    try { this.render(await this.api.get("/api/view3d/steer")); } catch { this.render(null); }
  }

  render(s) {
    const key = JSON.stringify(s && { p: s.pending.map((x) => x.code), q: s.paired && s.paired.code });
    if (key === this.shown) return;
    this.shown = key;
    this.el.replaceChildren();
    this.el.hidden = !s || (!s.pending.length && !s.paired);
    if (!s) return;
    if (s.paired) {
      const span = document.createElement("span");
      span.textContent = `3D steering: view ${s.paired.code} `;
      const stop = this.button("Stop", () => this.api.post("/api/view3d/steer/unpair"));
      this.el.append(span, stop);
    }
    for (const p of s.pending) {
      const span = document.createElement("span");
      span.textContent = `3D view ${p.code} asks to steer `;
      const ok = this.button("Allow", () => this.api.post("/api/view3d/steer/pair", { code: p.code }));
      ok.dataset.code = p.code;
      this.el.append(span, ok);
    }
  }

  button(label, act) {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "small";
    b.textContent = label;
    b.addEventListener("click", async () => {
      try { await act(); this.shown = ""; await this.poll(); } catch (e) { this.hooks.say(`3D steering: ${e.message}`, true); }
    });
    return b;
  }
}
