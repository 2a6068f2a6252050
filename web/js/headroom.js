// Torque headroom in the body frame (issue 18 item 1; docs/architecture.md §7.4, §7.5): the
// telemetry's `headroom` (36 directions ⟂ n in W, the largest torque along each with constrained
// and with pinv allocation) turned into polar angles of the body plane (e_Bx, e_By) -- the frame
// of the stick's torque (τx, τy) -- and the polygon through those points (control/reachability.py,
// whose Python twin the browser tests compare this with).  Pure functions plus one drawing helper.

/** R_WB = R_WH R_y(α) R_x(β) (rows), docs/architecture.md §2; angles in rad, rWH 3×3 rows. */
export function bodyRotation(alphaRad, betaRad, rWH) {
  const ca = Math.cos(alphaRad), sa = Math.sin(alphaRad), cb = Math.cos(betaRad), sb = Math.sin(betaRad);
  // R_y(α) R_x(β)
  const m = [[ca, sa * sb, sa * cb], [0, cb, -sb], [-sa, ca * sb, ca * cb]];
  return rWH.map((row) => [0, 1, 2].map((j) => row[0] * m[0][j] + row[1] * m[1][j] + row[2] * m[2][j]));
}

/** n_W(α, β) = R_WH [sin α cos β, −sin β, cos α cos β] (rad). */
export function nFromAngles(alphaRad, betaRad, rWH) {
  const h = [Math.sin(alphaRad) * Math.cos(betaRad), -Math.sin(betaRad), Math.cos(alphaRad) * Math.cos(betaRad)];
  return rWH.map((row) => row[0] * h[0] + row[1] * h[1] + row[2] * h[2]);
}

const TWO_PI = 2 * Math.PI;
const mod2pi = (a) => ((a % TWO_PI) + TWO_PI) % TWO_PI;

/**
 * The frame's headroom in the body plane: {angles (rad, sorted in [0, 2π)), rc, rp (N m)} of the
 * constrained and pinv outlines; null without a headroom or an estimated pose.  The body axes come
 * from the frame's estimated tip angles and the holder rotation rWH (what the loop used, §2).
 */
export function headroomBody(frame, rWH) {
  const h = frame?.headroom;
  const tip = frame?.tip;
  if (!h || !rWH || !tip || !Number.isFinite(tip.alpha_deg) || !Number.isFinite(tip.beta_deg)) return null;
  const d = h.directions_w, rc = h.torque_max_nm, rp = h.torque_max_pinv_nm;
  if (!Array.isArray(d) || d.length < 3 || rc?.length !== d.length || rp?.length !== d.length) return null;
  const r = bodyRotation((tip.alpha_deg * Math.PI) / 180, (tip.beta_deg * Math.PI) / 180, rWH);
  const pts = d.map((v, j) => {
    const x = v[0] * r[0][0] + v[1] * r[1][0] + v[2] * r[2][0];
    const y = v[0] * r[0][1] + v[1] * r[1][1] + v[2] * r[2][1];
    return { a: mod2pi(Math.atan2(y, x)), c: Math.max(0, rc[j] ?? 0), p: Math.max(0, rp[j] ?? 0) };
  }).sort((u, v) => u.a - v.a);
  return { angles: pts.map((p) => p.a), rc: pts.map((p) => p.c), rp: pts.map((p) => p.p), t: h.t };
}

/**
 * Radial function (N m) along the angle q of the closed polygon through r_j (cos θ_j, sin θ_j)
 * (angles sorted in [0, 2π)): on the bracketing edge P_j P_k, s = (P_j × P_k) / (u × (P_k − P_j)).
 */
export function polygonRadius(angles, radii, q) {
  const n = angles.length;
  const qq = mod2pi(q);
  let k = 0;
  while (k < n && angles[k] <= qq) k++;
  const j = (k - 1 + n) % n;
  k %= n;
  const pjx = radii[j] * Math.cos(angles[j]), pjy = radii[j] * Math.sin(angles[j]);
  const pkx = radii[k] * Math.cos(angles[k]), pky = radii[k] * Math.sin(angles[k]);
  const ux = Math.cos(qq), uy = Math.sin(qq);
  const ex = pkx - pjx, ey = pky - pjy;
  const den = ux * ey - uy * ex;
  if (Math.abs(den) <= 1e-300) return Math.min(radii[j], radii[k]);
  return Math.max(0, (pjx * pky - pjy * pkx) / den);
}

/** |τ| / ρ_poly(τ/|τ|): 0 for τ = 0, Infinity where the headroom is 0 (τ in N m, body x, y). */
export function headroomFraction(tau, angles, radii) {
  const mag = Math.hypot(tau[0], tau[1]);
  if (mag === 0) return 0;
  const rho = polygonRadius(angles, radii, Math.atan2(tau[1], tau[0]));
  return rho <= 0 ? Infinity : mag / rho;
}

/** τ scaled back radially onto the polygon where beyond it (what a saturated command realises). */
export function clipToHeadroom(tau, angles, radii) {
  const f = headroomFraction(tau, angles, radii);
  if (f <= 1) return [tau[0], tau[1]];
  return f === Infinity ? [0, 0] : [tau[0] / f, tau[1] / f];
}

/** Time constant (s) of the console's average of the realised torque (control/reachability.py). */
export const HOLD_AVERAGE_S = 0.25;

export const HEADROOM_COLORS = Object.freeze({ constrained: "#ffd740", pinv: "#ff7043" });

/**
 * Draw both outlines on a polar plot centred at (cx, cy) where R px is `fullNm` N m, the command
 * `cmd` (N m, body) as a dot inside them, and a unit label.  Outlines beyond R are drawn clipped
 * to the canvas (the stick's circle is the command limit, not the headroom's).
 */
export function drawHeadroom(ctx, cx, cy, R, fullNm, hb, cmd) {
  const px = R / fullNm;
  const outline = (radii, color, dash) => {
    ctx.strokeStyle = color;
    ctx.lineWidth = 2;
    ctx.setLineDash(dash);
    ctx.beginPath();
    hb.angles.forEach((a, j) => {
      const x = cx + radii[j] * px * Math.cos(a);
      const y = cy - radii[j] * px * Math.sin(a);
      if (j === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
    });
    ctx.closePath();
    ctx.stroke();
    ctx.setLineDash([]);
  };
  outline(hb.rc, HEADROOM_COLORS.constrained, []);
  outline(hb.rp, HEADROOM_COLORS.pinv, [4, 3]);   // on top: where the two coincide, pinv shows dashed
  // the least headroom of each, in µN m (the outline's scale is the stick's: circle = fullNm)
  const least = (r) => (Math.min(...r) * 1e6).toFixed(2);
  ctx.font = "9px system-ui, sans-serif";
  const y = 2 * cy - 3;           // the canvas's bottom edge (the stick is centred vertically)
  const t1 = `min ${least(hb.rc)}`;
  ctx.fillStyle = HEADROOM_COLORS.constrained;
  ctx.fillText(t1, 2, y);
  ctx.fillStyle = HEADROOM_COLORS.pinv;
  ctx.fillText(`/ ${least(hb.rp)} µN m`, 5 + ctx.measureText(t1).width, y);
  if (cmd && (cmd[0] !== 0 || cmd[1] !== 0)) {
    const f = headroomFraction(cmd, hb.angles, hb.rc);
    ctx.fillStyle = f > 1 ? "#ff5252" : f > 0.8 ? "#ffab40" : "#ffffff";
    ctx.beginPath(); ctx.arc(cx + cmd[0] * px, cy - cmd[1] * px, 3.5, 0, 2 * Math.PI); ctx.fill();
  }
}
