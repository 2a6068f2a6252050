// α–β pad drag-to-steer (issue 18 item 3; docs/architecture.md §7.5): while the operator holds
// the seat and the deadman, a press or drag on the pad sets the attitude setpoint continuously.
// Setpoints the headroom cannot hold are shown as unreachable (never clipped): the rule of
// control/reachability.py, mirrored here -- holding torque τ_now + φ_B / K inside the polygon
// of the headroom points (constrained and pinv).

import { bodyRotation, nFromAngles, headroomFraction } from "./headroom.js";

const D2R = Math.PI / 180;

/** τ_now + φ_B / K from the body rotation r (rows) to the setpoint direction m (both in W). */
function holdFrom(r, m, tauNow, kRadPerNm) {
  const n0 = r[0][2], n1 = r[1][2], n2 = r[2][2];
  const ax0 = n1 * m[2] - n2 * m[1], ax1 = n2 * m[0] - n0 * m[2], ax2 = n0 * m[1] - n1 * m[0];
  const s = Math.hypot(ax0, ax1, ax2);
  const theta = Math.atan2(s, n0 * m[0] + n1 * m[1] + n2 * m[2]);
  const g = s === 0 ? 0 : theta / s / kRadPerNm;
  // φ_B = R_WBᵀ (θ axis / s): body x and y components
  const bx = ax0 * r[0][0] + ax1 * r[1][0] + ax2 * r[2][0];
  const by = ax0 * r[0][1] + ax1 * r[1][1] + ax2 * r[2][1];
  return [tauNow[0] + g * bx, tauNow[1] + g * by];
}

/** τ_now + φ_B / K (N m, body x, y): the torque that holds (α_SP, β_SP) (angles in rad). */
export function holdingTorqueBody(alpha, beta, alphaSp, betaSp, rWH, tauNow, kRadPerNm) {
  return holdFrom(bodyRotation(alpha, beta, rWH), nFromAngles(alphaSp, betaSp, rWH), tauNow, kRadPerNm);
}

/**
 * The rule at the frame's estimated angles with its headroom `hb` (headroomBody) and the torque
 * that holds the present pose `tauNow` (N m, body; the console's average of the realised torque):
 * a function (α_SP, β_SP in degrees) → {torque (N m), fraction, fractionPinv, reach}, reach
 * "pinv" | "constrained" | "unreachable"; null without a pose, a headroom or a plant gain.
 * The body rotation is computed once (the pad's shading classifies a grid with it).
 */
export function reachClassifier(frame, hb, rWH, kRadPerNm, tauNow) {
  const tip = frame?.tip;
  if (!hb || !tip || !(kRadPerNm > 0) || !Number.isFinite(tip.alpha_deg) || !Number.isFinite(tip.beta_deg)) return null;
  const r = bodyRotation(tip.alpha_deg * D2R, tip.beta_deg * D2R, rWH);
  return (alphaSpDeg, betaSpDeg) => {
    const torque = holdFrom(r, nFromAngles(alphaSpDeg * D2R, betaSpDeg * D2R, rWH), tauNow, kRadPerNm);
    const fraction = headroomFraction(torque, hb.angles, hb.rc);
    const fractionPinv = headroomFraction(torque, hb.angles, hb.rp);
    const reach = fractionPinv <= 1 ? "pinv" : fraction <= 1 ? "constrained" : "unreachable";
    return { torque, fraction, fractionPinv, reach };
  };
}

/** One setpoint (degrees) by reachClassifier; null when the rule has no inputs yet. */
export function setpointReach(frame, hb, rWH, kRadPerNm, alphaSpDeg, betaSpDeg, tauNow) {
  return reachClassifier(frame, hb, rWH, kRadPerNm, tauNow)?.(alphaSpDeg, betaSpDeg) ?? null;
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
  const paths = { constrained: new Path2D(), unreachable: new Path2D() };
  for (let y = 0; y < h; y += cell) {
    const alpha = (-(y + cell / 2 - h / 2) / (h / 2 - 8)) * rangeDeg;
    for (let x = 0; x < w; x += cell) {
      const c = classify(alpha, ((x + cell / 2 - w / 2) / (w / 2 - 8)) * rangeDeg);
      if (paths[c]) paths[c].rect(x, y, cell, cell);
    }
  }
  for (const c of Object.keys(paths)) { ctx.fillStyle = fill[c]; ctx.fill(paths[c]); }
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
