// α–β pad drag-to-steer (issue 18 item 3; docs/architecture.md §7.5): while the operator holds
// the seat and the deadman, a press or drag on the pad sets the attitude setpoint continuously.
// Setpoints the headroom cannot hold are shown as unreachable (never clipped): the rule of
// control/reachability.py, mirrored here -- holding torque τ_now + φ_B / K inside the polygon
// of the headroom points (constrained and pinv).

import { bodyRotation, nFromAngles, headroomFraction } from "./headroom.js";

const D2R = Math.PI / 180;

/** τ_now + φ_B / K (N m, body x, y): the torque that holds (α_SP, β_SP) (angles in rad). */
export function holdingTorqueBody(alpha, beta, alphaSp, betaSp, rWH, tauNow, kRadPerNm) {
  const r = bodyRotation(alpha, beta, rWH);
  const n = [r[0][2], r[1][2], r[2][2]];
  const m = nFromAngles(alphaSp, betaSp, rWH);
  const ax = [n[1] * m[2] - n[2] * m[1], n[2] * m[0] - n[0] * m[2], n[0] * m[1] - n[1] * m[0]];
  const s = Math.hypot(ax[0], ax[1], ax[2]);
  const theta = Math.atan2(s, n[0] * m[0] + n[1] * m[1] + n[2] * m[2]);
  const g = s === 0 ? 0 : theta / s / kRadPerNm;
  // φ_B = R_WBᵀ (θ axis / s): body x and y components
  const bx = ax[0] * r[0][0] + ax[1] * r[1][0] + ax[2] * r[2][0];
  const by = ax[0] * r[0][1] + ax[1] * r[1][1] + ax[2] * r[2][1];
  return [tauNow[0] + g * bx, tauNow[1] + g * by];
}

/**
 * Classify a setpoint (degrees) at the frame's estimated angles with its headroom `hb`
 * (headroomBody) and the torque that holds the present pose `tauNow` (N m, body; the console's
 * average of the realised torque): {torque (N m), fraction, fractionPinv, reach} with reach
 * "pinv" | "constrained" | "unreachable"; null without a pose, a headroom or a plant gain.
 */
export function setpointReach(frame, hb, rWH, kRadPerNm, alphaSpDeg, betaSpDeg, tauNow) {
  const tip = frame?.tip;
  if (!hb || !tip || !(kRadPerNm > 0) || !Number.isFinite(tip.alpha_deg) || !Number.isFinite(tip.beta_deg)) return null;
  const torque = holdingTorqueBody(tip.alpha_deg * D2R, tip.beta_deg * D2R, alphaSpDeg * D2R, betaSpDeg * D2R,
    rWH, tauNow, kRadPerNm);
  const fraction = headroomFraction(torque, hb.angles, hb.rc);
  const fractionPinv = headroomFraction(torque, hb.angles, hb.rp);
  const reach = fractionPinv <= 1 ? "pinv" : fraction <= 1 ? "constrained" : "unreachable";
  return { torque, fraction, fractionPinv, reach };
}

export const REACH_TEXT = Object.freeze({
  pinv: "reachable",
  constrained: "reachable with constrained allocation only",
  unreachable: "UNREACHABLE — beyond the torque headroom",
});

/**
 * Shade the pad where setpoints are beyond the headroom (red) or need the nullspace (amber):
 * a coarse grid of the rule, drawn under the markers.  `classify(αdeg, βdeg)` → reach class.
 */
export function shadeReach(ctx, w, h, rangeDeg, classify, cell = 8) {
  const fill = { constrained: "rgba(255,171,64,0.16)", unreachable: "rgba(255,82,82,0.22)" };
  for (let y = 0; y < h; y += cell) {
    for (let x = 0; x < w; x += cell) {
      const beta = ((x + cell / 2 - w / 2) / (w / 2 - 8)) * rangeDeg;
      const alpha = (-(y + cell / 2 - h / 2) / (h / 2 - 8)) * rangeDeg;
      const c = classify(alpha, beta);
      if (c && fill[c]) { ctx.fillStyle = fill[c]; ctx.fillRect(x, y, cell, cell); }
    }
  }
}

/**
 * Pointer steering on the pad canvas.  deps: isOperator(), deadmanHeld(), toAngles(x, y) →
 * [α, β] deg, set(α, β, final) (sets and sends the setpoint), say(text, isError).
 * A press without the seat or the deadman changes nothing and says why; releasing the
 * deadman mid-drag ends the drag.
 */
export class PadSteer {
  constructor(canvas, deps) {
    this.cv = canvas;
    this.d = deps;
    this.dragging = false;
    this.moves = 0;          // setpoints set by this drag (diagnostics for the tests)
    this.refused = 0;        // presses refused (no seat / no deadman)
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.move(e));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    canvas.addEventListener("pointercancel", () => { this.dragging = false; });
    canvas.addEventListener("lostpointercapture", () => { this.dragging = false; });
  }

  allowed() {
    if (!this.d.isOperator()) { this.d.say("claim the operator seat first", true); return false; }
    if (!this.d.deadmanHeld()) { this.d.say("hold the deadman (RB / Shift) to steer on the pad", true); return false; }
    return true;
  }

  apply(e, final) {
    const [a, b] = this.d.toAngles(e.offsetX, e.offsetY);
    this.d.set(Math.round(a * 10) / 10, Math.round(b * 10) / 10, final);
    this.moves++;
  }

  down(e) {
    if (e.button !== 0) return;
    if (!this.allowed()) { this.refused++; return; }
    this.dragging = true;
    this.moves = 0;
    this.cv.setPointerCapture?.(e.pointerId);
    this.apply(e, false);
  }

  move(e) {
    if (!this.dragging) return;
    if (!this.d.isOperator() || !this.d.deadmanHeld()) { this.dragging = false; return; }
    this.apply(e, false);
  }

  up(e) {
    if (!this.dragging) return;
    this.dragging = false;
    if (this.d.isOperator() && this.d.deadmanHeld()) this.apply(e, true);
  }
}
