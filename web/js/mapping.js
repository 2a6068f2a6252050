// Input mapping: gamepad ("standard" mapping, docs/architecture.md §7.5) and keyboard fallback → operator command.
// Pure functions, no DOM: axes/buttons in, a command {enable, torque_norm [x, y], advancer_norm} out.
//
// Standard mapping indices (https://w3c.github.io/gamepad/#remapping):
//   axes[0] left stick x (right +), axes[1] left stick y (down +),
//   axes[2] right stick x, axes[3] right stick y (down +);
//   buttons[0] A, [1] B, [4] LB, [5] RB, [9] Start.

export const PAD = Object.freeze({
  AXIS_LX: 0,
  AXIS_LY: 1,
  AXIS_RY: 3,
  BTN_ENABLE: 5,   // RB held = deadman enable
  BTN_ESTOP: 1,    // B = E-STOP (edge-triggered)
});

/** Radial deadzone on a 2-D stick: |v| < dz → 0, else rescale (|v| − dz)/(1 − dz) along v, |out| ≤ 1. */
export function radialDeadzone(x, y, dz) {
  if (!Number.isFinite(x) || !Number.isFinite(y)) return [0, 0];
  const r = Math.hypot(x, y);
  if (r <= dz || r === 0) return [0, 0];
  const scaled = Math.min(1, (r - dz) / (1 - dz));
  return [(x / r) * scaled, (y / r) * scaled];
}

/** Scalar deadzone for one axis (the advancer): same rescaling as the radial one. */
export function axisDeadzone(v, dz) {
  if (!Number.isFinite(v)) return 0;
  const a = Math.abs(v);
  if (a <= dz) return 0;
  return Math.sign(v) * Math.min(1, (a - dz) / (1 - dz));
}

function pressed(b) {
  if (b == null) return false;
  if (typeof b === "object") return Boolean(b.pressed) || (b.value ?? 0) > 0.5;
  return b > 0.5;
}

/**
 * A gamepad snapshot → normalised command.
 * torque_norm: left stick, right → +τx, up → +τy (the stick's y axis is down-positive), radial
 * deadzone, times the sensitivity (0..1]; advancer_norm: right stick up → +1 (advance).
 * estop: the E-STOP button is down (the caller detects the edge).
 */
export function padToCommand(axes, buttons, { deadzone = 0.12, sensitivity = 1.0 } = {}) {
  const lx = axes?.[PAD.AXIS_LX] ?? 0;
  const ly = axes?.[PAD.AXIS_LY] ?? 0;
  const ry = axes?.[PAD.AXIS_RY] ?? 0;
  const [sx, sy] = radialDeadzone(lx, -ly, deadzone);
  return {
    enable: pressed(buttons?.[PAD.BTN_ENABLE]),
    estop: pressed(buttons?.[PAD.BTN_ESTOP]),
    torque_norm: [sx * sensitivity, sy * sensitivity],
    advancer_norm: axisDeadzone(-ry, deadzone),
    stick: [lx, ly, ry],
  };
}

// Keyboard fallback: Shift held = enable; W/S or ↑/↓ = +τy/−τy; D/A or →/← = +τx/−τx; R/F = advance/retract.
export const KEYS = Object.freeze({
  up: ["KeyW", "ArrowUp"],
  down: ["KeyS", "ArrowDown"],
  left: ["KeyA", "ArrowLeft"],
  right: ["KeyD", "ArrowRight"],
  advance: ["KeyR"],
  retract: ["KeyF"],
  enable: ["ShiftLeft", "ShiftRight"],
});

const any = (held, codes) => codes.some((c) => held.has(c));

/** Set of held KeyboardEvent.code values → normalised command (diagonals limited to the unit disc). */
export function keysToCommand(held, { sensitivity = 1.0 } = {}) {
  let x = (any(held, KEYS.right) ? 1 : 0) - (any(held, KEYS.left) ? 1 : 0);
  let y = (any(held, KEYS.up) ? 1 : 0) - (any(held, KEYS.down) ? 1 : 0);
  const r = Math.hypot(x, y);
  if (r > 1) { x /= r; y /= r; }
  const adv = (any(held, KEYS.advance) ? 1 : 0) - (any(held, KEYS.retract) ? 1 : 0);
  return {
    enable: any(held, KEYS.enable),
    estop: false,
    torque_norm: [x * sensitivity, y * sensitivity],
    advancer_norm: adv,
    stick: [x, -y, -adv],
  };
}

/** Normalised command → wire units: torque in N m (body x, y), advancer in mm/s. */
export function toWire(cmd, maxTorqueNm, maxAdvancerMmS) {
  if (!cmd.enable) return { enable: false, torque_body_nm: [0, 0], advancer_mm_s: 0 };
  return {
    enable: true,
    torque_body_nm: [cmd.torque_norm[0] * maxTorqueNm, cmd.torque_norm[1] * maxTorqueNm],
    advancer_mm_s: cmd.advancer_norm * maxAdvancerMmS,
  };
}
