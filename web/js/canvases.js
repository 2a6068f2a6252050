// Small canvases: the stick visualisation (what the operator's hand does and what is sent) and
// the α–β target pad of the attitude mode.

function fitCanvas(cv) {
  const dpr = window.devicePixelRatio || 1;
  const w = cv.clientWidth;
  const h = cv.clientHeight;
  if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) {
    cv.width = Math.round(w * dpr);
    cv.height = Math.round(h * dpr);
  }
  const ctx = cv.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w, h };
}

/**
 * Left stick (raw position, deadzone ring, the torque actually sent) and the advancer bar.
 * @param {HTMLCanvasElement} cv
 * @param {{raw:[number,number], sent:[number,number], deadzone:number, enable:boolean, adv:number}} s
 *   raw: stick in [-1,1]² (x right, y up); sent: torque as a fraction of the maximum; adv in [-1,1];
 *   overlay (optional): (ctx, cx, cy, R) → draws on the stick's polar plot (the torque headroom).
 */
export function drawStick(cv, s) {
  const { ctx, w, h } = fitCanvas(cv);
  ctx.clearRect(0, 0, w, h);
  const barW = 18;
  const R = Math.min(w - barW - 24, h) / 2 - 6;
  const cx = R + 8;
  const cy = h / 2;
  ctx.lineWidth = 1;
  ctx.strokeStyle = "#546e7a";
  ctx.beginPath(); ctx.arc(cx, cy, R, 0, 2 * Math.PI); ctx.stroke();
  ctx.setLineDash([3, 3]);
  ctx.beginPath(); ctx.arc(cx, cy, R * s.deadzone, 0, 2 * Math.PI); ctx.stroke();
  ctx.setLineDash([]);
  ctx.strokeStyle = "#37474f";
  ctx.beginPath(); ctx.moveTo(cx - R, cy); ctx.lineTo(cx + R, cy); ctx.moveTo(cx, cy - R); ctx.lineTo(cx, cy + R); ctx.stroke();
  ctx.fillStyle = "#90a4ae";
  ctx.font = "10px system-ui, sans-serif";
  ctx.fillText("+τy", cx + 3, cy - R + 10);
  ctx.fillText("+τx", cx + R - 20, cy - 3);
  if (s.overlay) { ctx.save(); s.overlay(ctx, cx, cy, R); ctx.restore(); }
  // sent torque vector
  const sx = cx + s.sent[0] * R;
  const sy = cy - s.sent[1] * R;
  ctx.strokeStyle = s.enable ? "#00e676" : "#616161";
  ctx.lineWidth = 3;
  ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(sx, sy); ctx.stroke();
  // raw stick
  ctx.fillStyle = s.enable ? "#00e676" : "#eceff1";
  ctx.beginPath(); ctx.arc(cx + s.raw[0] * R, cy - s.raw[1] * R, 6, 0, 2 * Math.PI); ctx.fill();
  // advancer bar
  const bx = w - barW - 4;
  ctx.strokeStyle = "#546e7a";
  ctx.lineWidth = 1;
  ctx.strokeRect(bx, cy - R, barW, 2 * R);
  ctx.fillStyle = s.enable ? "#40c4ff" : "#616161";
  const a = Math.max(-1, Math.min(1, s.adv));
  if (a >= 0) ctx.fillRect(bx + 1, cy - a * R, barW - 2, a * R);
  else ctx.fillRect(bx + 1, cy, barW - 2, -a * R);
  ctx.fillStyle = "#90a4ae";
  ctx.fillText("adv", bx - 1, cy - R - 2 < 8 ? 8 : cy - R - 2);
}

/**
 * α–β pad: crosshair, the setpoint (ring; red and crossed out when `setpointClass` is
 * "unreachable"), the reference (cross) and the tip (dot); `underlay(ctx, w, h)` draws first.
 */
export function drawAttitudePad(cv, { rangeDeg, setpoint, ref, tip, setpointClass, underlay }) {
  const { ctx, w, h } = fitCanvas(cv);
  ctx.clearRect(0, 0, w, h);
  if (underlay) { ctx.save(); underlay(ctx, w, h); ctx.restore(); }
  const toPx = (b, a) => [w / 2 + (b / rangeDeg) * (w / 2 - 8), h / 2 - (a / rangeDeg) * (h / 2 - 8)];
  ctx.strokeStyle = "#37474f";
  ctx.lineWidth = 1;
  for (const f of [-1, -0.5, 0.5, 1]) {
    const [x] = toPx(f * rangeDeg, 0);
    const [, y] = toPx(0, f * rangeDeg);
    ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, h); ctx.moveTo(0, y); ctx.lineTo(w, y); ctx.stroke();
  }
  ctx.strokeStyle = "#607d8b";
  ctx.beginPath(); ctx.moveTo(w / 2, 0); ctx.lineTo(w / 2, h); ctx.moveTo(0, h / 2); ctx.lineTo(w, h / 2); ctx.stroke();
  ctx.fillStyle = "#90a4ae";
  ctx.font = "10px system-ui, sans-serif";
  ctx.fillText(`α +${rangeDeg}°`, w / 2 + 4, 11);
  ctx.fillText(`β +${rangeDeg}°`, w - 40, h / 2 - 4);
  if (ref && Number.isFinite(ref[0]) && Number.isFinite(ref[1])) {
    const [x, y] = toPx(ref[1], ref[0]);
    ctx.strokeStyle = "#bdbdbd";
    ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(x - 6, y); ctx.lineTo(x + 6, y); ctx.moveTo(x, y - 6); ctx.lineTo(x, y + 6); ctx.stroke();
  }
  if (setpoint) {
    const [x, y] = toPx(setpoint[1], setpoint[0]);
    const bad = setpointClass === "unreachable";
    ctx.strokeStyle = bad ? "#ff5252" : setpointClass === "constrained" ? "#ffab40" : "#ffd740";
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(x, y, 8, 0, 2 * Math.PI); ctx.stroke();
    if (bad) {
      ctx.beginPath(); ctx.moveTo(x - 6, y - 6); ctx.lineTo(x + 6, y + 6); ctx.moveTo(x + 6, y - 6); ctx.lineTo(x - 6, y + 6);
      ctx.stroke();
      ctx.fillStyle = "#ff5252";
      ctx.fillText("unreachable", Math.min(x + 11, w - 62), Math.max(y - 9, 10));
    }
  }
  if (tip && Number.isFinite(tip[0]) && Number.isFinite(tip[1])) {
    const [x, y] = toPx(tip[1], tip[0]);
    ctx.fillStyle = "#4fc3f7";
    ctx.beginPath(); ctx.arc(x, y, 4.5, 0, 2 * Math.PI); ctx.fill();
  }
}

/** Pixel offset inside the pad → [alpha_deg, beta_deg], clamped to the range. */
export function padToAngles(cv, offsetX, offsetY, rangeDeg) {
  const w = cv.clientWidth;
  const h = cv.clientHeight;
  const clamp = (v) => Math.max(-rangeDeg, Math.min(rangeDeg, v));
  const beta = ((offsetX - w / 2) / (w / 2 - 8)) * rangeDeg;
  const alpha = (-(offsetY - h / 2) / (h / 2 - 8)) * rangeDeg;
  return [clamp(alpha), clamp(beta)];
}
