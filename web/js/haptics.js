// Haptic warning on the gamepad (issue 18 item 2; docs/architecture.md §7.5): a "dual-rumble"
// that grows as the torque commanded now approaches the headroom in its direction, and a distinct
// pattern (three strong, short pulses) when the system enters a fault or an e-stop.  Pads without a
// vibration actuator get nothing; the settings line says so.

export const WARN_FROM = 0.5;        // fraction of the headroom where the rumble starts
export const STRONG_FROM = 0.8;      // ... and where the strong motor joins
export const WARN_PERIOD_MS = 100;   // the warning is re-issued this often while it lasts
export const PULSES = Object.freeze({ count: 3, on_ms: 150, gap_ms: 120 });

const clamp01 = (v) => Math.max(0, Math.min(1, v));

/**
 * Rumble for a headroom fraction f = |τ_cmd| / ρ(τ_cmd direction): none below WARN_FROM; the weak
 * motor rises linearly to 1 at f = 1, the strong one from STRONG_FROM to 1 at f = 1; beyond the
 * headroom (f > 1) both at full.  Returns null for no rumble.
 */
export function rumbleFor(f) {
  if (!Number.isFinite(f) && f !== Infinity) return null;
  if (!(f > WARN_FROM)) return null;
  return {
    weakMagnitude: clamp01((f - WARN_FROM) / (1 - WARN_FROM)),
    strongMagnitude: clamp01((f - STRONG_FROM) / (1 - STRONG_FROM)),
    duration: WARN_PERIOD_MS + 30,
    startDelay: 0,
  };
}

/** The pad's actuator if it can play "dual-rumble", else null. */
export function dualRumbleActuator(gp) {
  const va = gp?.vibrationActuator;
  if (!va || typeof va.playEffect !== "function") return null;
  const types = va.effects ?? (va.type ? [va.type] : null);
  if (Array.isArray(types) && !types.includes("dual-rumble")) return null;
  return va;
}

export class Haptics {
  /** getPad() → the connected Gamepad or null. */
  constructor(getPad) {
    this.getPad = getPad;
    this.enabled = true;
    this.lastState = null;
    this.patternUntil = 0;
    this.lastWarn = 0;
    this.plays = 0;
    this.updates = 0;
  }

  /** What the settings line shows. */
  status() {
    const gp = this.getPad();
    if (!gp) return "no gamepad — no rumble";
    if (!dualRumbleActuator(gp)) return "this pad has no vibration actuator — no rumble";
    return this.enabled ? "dual-rumble: warns near the torque headroom, pulses on fault / e-stop" : "rumble off";
  }

  play(va, effect) {
    this.plays++;
    const p = va.playEffect("dual-rumble", effect);
    if (p && typeof p.catch === "function") p.catch(() => { /* preempted or not supported */ });
  }

  /**
   * Called at ~10 Hz: state (the frame's), fraction (of the command, or null when nothing is
   * commanded), warn (this page drives: seat held and the deadman down).
   */
  update({ state, fraction, warn, now = performance.now() }) {
    this.updates++;
    const entered = (state === "fault" || state === "estop") && this.lastState !== state && this.lastState !== null;
    this.lastState = state ?? this.lastState;
    const gp = this.getPad();
    const va = this.enabled ? dualRumbleActuator(gp) : null;
    if (!va) return;
    if (entered) {
      const { count, on_ms: on, gap_ms: gap } = PULSES;
      for (let k = 0; k < count; k++) {
        // one effect at a time (a new playEffect preempts the running one): pulse k after k periods
        setTimeout(() => this.play(va, { startDelay: 0, duration: on, strongMagnitude: 1.0, weakMagnitude: 0.0 }),
          k * (on + gap));
      }
      this.patternUntil = now + count * (on + gap);
      return;
    }
    if (now < this.patternUntil || !warn || state === "fault" || state === "estop") return;
    const effect = rumbleFor(fraction);
    if (effect && now - this.lastWarn >= WARN_PERIOD_MS - 5) {
      this.lastWarn = now;
      this.play(va, effect);
    }
  }
}
