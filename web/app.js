// eMNS operator console: wires the status bar, modes, teleoperation (gamepad / keyboard), live
// plots, 3D view and trials to the server (docs/architecture.md §7.3–§7.5).
//
// Safety by construction: torque and advancer commands are sent only while the deadman is held
// (50 Hz); releasing sends one explicit zero; a hidden tab, a lost window focus or a
// disconnected pad sends zero once and stops.  The server's own deadman covers everything else.

import { padToCommand, keysToCommand, toWire, KEYS } from "./js/mapping.js";
import { Api, TelemetryClient, OperatorClient } from "./js/net.js";
import { LivePlots } from "./js/plots.js";
import { drawStick, drawAttitudePad, padToAngles } from "./js/canvases.js";
import { Trials } from "./js/trials.js";
import { Tune } from "./js/tune.js";
import { headroomBody, headroomFraction, drawHeadroom, clipToHeadroom, HOLD_AVERAGE_S } from "./js/headroom.js";
import { Haptics } from "./js/haptics.js";
import { PadSteer, setpointReach, reachClassifier, shadeReach, REACH_TEXT } from "./js/steer.js";
import { Timeline } from "./js/timeline.js";
import { disturbanceText } from "./js/disturbance.js";
import { FluoroPanel } from "./js/fluoro.js";
import { Steer3d } from "./js/steer3d.js";

const $ = (id) => document.getElementById(id);
const COMMAND_PERIOD_MS = 20;   // 50 Hz while enabled
const LIVE_FRAME_MS = 500;      // a telemetry frame this recent: the loop is up (it publishes at >= 20 Hz)
const STATES = ["idle", "running", "hold", "fault", "estop"];
const MODE_DESC = {
  idle: "Idle — coil currents are zero; nothing is commanded. Stick input is ignored.",
  manual: "Manual — hold the deadman (RB / Shift): the left stick commands the body torque (τx, τy) "
    + "directly and the allocator turns it into coil currents. Release = zero torque (hold).",
  attitude: "Attitude — the reduced-attitude controller holds the tip at the setpoint (α, β): use the sliders, "
    + "or hold the deadman and drag on the pad (shaded: beyond the torque headroom). Hold the deadman to run; "
    + "the stick's torque is not used, the advancer follows the right stick.",
  field_alignment: "Field alignment — conventional control: a field of the set magnitude points along the "
    + "setpoint (α, β) and the tip aligns with it; needs more current than torque control. Hold the deadman to run.",
};

const api = new Api();
const S = {
  config: null,
  maxTorqueNm: 10e-6,
  maxAdvancerMmS: 5.0,
  frame: null,
  frameDirty: false,
  isOperator: false,
  op: null,            // OperatorClient while we hold the seat
  keys: new Set(),
  padIndex: null,
  padEstopDown: false,
  lastCmd: { enable: false, torque_norm: [0, 0], advancer_norm: 0, stick: [0, 0, 0] },
  lastWire: { enable: false, torque_body_nm: [0, 0], advancer_mm_s: 0 },
  sending: false,      // the last command we sent had enable: true
  pendingMode: null,   // { mode, until }: a switch in flight; the radios ignore older frames until it shows
  setpoint: [0, 0],
  settings: loadSettings(),
  telCount: 0,
  telRate: 0,
  drawCount: 0,
  drawRate: 0,
  commandTimer: null,
  lastPing: 0,
  health: null,
  holderName: null,
  rWH: null,           // holder rotation (rows), config holder.world_from_holder
  plantK: null,        // identified static gain K (rad/N m) of the run's plant (controllers.plants)
  hb: null,            // the newest frame's headroom in the body frame (js/headroom.js)
  hbFrame: null,
  tauHold: [0, 0],     // average of the realised torque (N m, body): what holds the present pose
  tauHoldT: null,
};

// Diagnostics for the browser tests and the status line (read-only views of the state).
window.__emns = {
  get frames() { return tel.frames; },
  get renders() { return plots.renders; },
  get drawMs() { return plots.drawMs; },
  get samples() { return plots.length; },
  get sent() { return S.op ? S.op.sent : 0; },
  get rttMs() { return S.op ? S.op.rttMs : NaN; },
  get lastWire() { return { ...S.lastWire }; },
  get maxTorqueNm() { return S.maxTorqueNm; },
  get telRate() { return S.telRate; },
  get drawRate() { return S.drawRate; },
  get headroom() { return S.hb; },
  get headroomFrame() { return S.hbFrame; },
  get plantK() { return S.plantK; },
  get setpoint() { return [...S.setpoint]; },
  get tauHold() { return [...S.tauHold]; },
  get setpointReach() { return reachOf(S.setpoint[0], S.setpoint[1]); },
  get steer() { return { moves: steer.moves, refused: steer.refused, dragging: steer.dragging }; },
  get rumblePlays() { return haptics.plays; },
  get hapticUpdates() { return haptics.updates; },
  get padDrawMs() { return [...padDrawMs]; },
  // a mode or setpoint request not yet answered (or the setpoint's waiting to be sent)
  get modePending() { return modeUnanswered > 0; },
  get setpointPending() { return spInFlight || spAgain || spTimer !== null; },
};

function loadSettings() {
  const d = { sensitivity: 1.0, deadzone: 0.12 };
  try {
    const s = JSON.parse(localStorage.getItem("emns.settings") || "{}");
    if (s.sensitivity >= 0.1 && s.sensitivity <= 1) d.sensitivity = s.sensitivity;
    if (s.deadzone >= 0 && s.deadzone <= 0.4) d.deadzone = s.deadzone;
  } catch { /* defaults */ }
  return d;
}
const saveSettings = () => localStorage.setItem("emns.settings", JSON.stringify(S.settings));

// ---------------------------------------------------------------- messages
let msgTimer = null;
function say(text, isError = false) {
  const el = $("msg");
  el.textContent = text;
  el.classList.toggle("err", isError);
  el.title = text;
  clearTimeout(msgTimer);
  msgTimer = setTimeout(() => { el.textContent = ""; }, isError ? 8000 : 4000);
}
const fail = (what) => (e) => say(`${what}: ${e.detail ?? e.message ?? e}`, true);

// ---------------------------------------------------------------- config
/** Find the first numeric leaf whose key matches `re` (the config layout is the server's). */
function findNumber(obj, re, depth = 0) {
  if (!obj || typeof obj !== "object" || depth > 5) return undefined;
  for (const [k, v] of Object.entries(obj)) if (typeof v === "number" && re.test(k)) return v;
  for (const v of Object.values(obj)) {
    const r = findNumber(v, re, depth + 1);
    if (r !== undefined) return r;
  }
  return undefined;
}

async function loadConfig() {
  const cfg = await api.get("/api/config");
  S.config = cfg;
  const tmax = cfg?.controllers?.manual?.max_torque_nm ?? findNumber(cfg, /^max_torque(_body)?_nm$/);
  if (tmax > 0) S.maxTorqueNm = tmax;
  const amax = cfg?.twin?.advancer?.max_speed_mm_s ?? findNumber(cfg?.advancer ?? cfg?.twin ?? {}, /^max_speed_mm_s$/);
  if (amax > 0) S.maxAdvancerMmS = amax;
  const fmt = cfg?.controllers?.field_alignment?.field_mt;
  if (fmt > 0) {
    $("field-mt").value = String(fmt);
    $("field-out").textContent = `${fmt.toFixed(1)} mT`;
  }
  const rep = cfg?.controllers?.repetitive?.enabled;
  if (typeof rep === "boolean") $("repetitive").checked = rep;
  $("t-max").textContent = (S.maxTorqueNm * 1e6).toFixed(2);
  const rot = cfg?.holder?.world_from_holder?.rotation;
  if (Array.isArray(rot) && rot.length === 3) S.rWH = rot;
  // the plant the gains were designed from (control/controllers/resolve.py plant_name)
  const pname = cfg?.controllers?.plant ?? cfg?.twin?.guidewire?.preset;
  const k = cfg?.controllers?.plants?.[pname]?.K_rad_per_nm;
  if (k > 0) S.plantK = k;
}

/** The newest frame's headroom in the body frame, recomputed when a frame brings a new one. */
function currentHeadroom() {
  const f = S.frame;
  if (f !== S.hbFrame) {
    S.hbFrame = f;
    S.hb = headroomBody(f, S.rWH);
  }
  return S.hb;
}

/** Per frame: the realised torque (the command clipped to the headroom), averaged over HOLD_AVERAGE_S. */
function updateHoldingTorque(f) {
  const hb = currentHeadroom();
  const tau = f?.torque?.cmd_body_nm;
  if (!hb || !tau || !Number.isFinite(f.t)) { S.tauHold = [0, 0]; S.tauHoldT = null; return; }
  const r = clipToHeadroom(tau, hb.angles, hb.rc);
  const w = S.tauHoldT == null ? 1 : 1 - Math.exp(-Math.max(0, f.t - S.tauHoldT) / HOLD_AVERAGE_S);
  S.tauHold = [S.tauHold[0] + w * (r[0] - S.tauHold[0]), S.tauHold[1] + w * (r[1] - S.tauHold[1])];
  S.tauHoldT = f.t;
}

/** A setpoint's reach class by the rule of control/reachability.py (null when unknown). */
function reachOf(a, b) {
  return setpointReach(S.frame, currentHeadroom(), S.rWH, S.plantK, a, b, S.tauHold);
}

let viserUrl;
let viserShown;
function setupViser(url) {
  const show = $("view3d").checked;
  if (url === viserUrl && show === viserShown) return;
  viserUrl = url;
  viserShown = show;
  $("viser-none").textContent = url ? "3D view hidden." : "3D view not available.";
  $("viser").hidden = !(url && show);
  $("viser-none").hidden = Boolean(url && show);
  $("viser-link").hidden = !url;
  if (!url) { $("viser").removeAttribute("src"); return; }
  // the server publishes the URL it bound (e.g. http://127.0.0.1:8080): keep the page's host
  const u = new URL(url, location.href);
  if (["127.0.0.1", "localhost", "0.0.0.0"].includes(u.hostname)) u.hostname = location.hostname;
  $("viser-link").href = u.href;
  if (show) { if ($("viser").src !== u.href) $("viser").src = u.href; } else $("viser").removeAttribute("src");
}

/** /api/health every 2 s: who holds the seat, the viser URL, whether the loop is alive. */
async function pollHealth() {
  try {
    const h = await api.get("/api/health");
    S.health = h;
    setupViser(h.viser_url ?? null);
    $("apikey").hidden = !(h.operator?.api_key_required && !S.isOperator);
    S.holderName = h.operator?.claimed ? h.operator.name : null;
    if (!h.loop?.alive) {
      setText("state-reason", h.reason ?? "loop process not running");
    }
  } catch { /* the connection pill shows it */ }
}

// ---------------------------------------------------------------- status bar
let lastStatusKey = "";
function setText(id, text) {
  const el = $(id);
  if (el.textContent !== text) el.textContent = text;
}

function faultText(f) {
  if (typeof f === "string") return [f, ""];
  return [f.code ?? f.name ?? f.kind ?? "fault", f.reason ?? f.message ?? f.detail ?? ""];
}

function renderStatus(f) {
  const state = STATES.includes(f.state) ? f.state : "unknown";
  const st = $("state");
  const cls = `state state-${state}`;
  if (st.className !== cls) st.className = cls;
  setText("state", state === "unknown" ? String(f.state ?? "—") : state === "estop" ? "E-stop" : state);
  setText("mode-now", (f.mode ?? "—").replace("_", " "));
  const tm = f.timing ?? {};
  setText("loop-period", Number.isFinite(tm.period_ms) ? tm.period_ms.toFixed(2) : "—");
  setText("loop-compute", Number.isFinite(tm.compute_ms) ? tm.compute_ms.toFixed(2) : "—");
  setText("loop-overruns", tm.overruns != null ? String(tm.overruns) : "—");
  $("loop").classList.toggle("bad", Number.isFinite(tm.compute_ms) && tm.compute_ms > (tm.period_ms ?? 10));
  // faults
  const faults = Array.isArray(f.faults) ? f.faults : [];
  const key = JSON.stringify(faults);
  if (key !== lastStatusKey) {
    lastStatusKey = key;
    const ul = $("fault-list");
    ul.replaceChildren();
    if (faults.length === 0) {
      const li = document.createElement("li");
      li.className = "none";
      li.textContent = "none";
      ul.append(li);
    }
    for (const item of faults) {
      const [code, reason] = faultText(item);
      const li = document.createElement("li");
      const b = document.createElement("b");
      b.textContent = code;
      li.append(b, document.createTextNode(reason));
      ul.append(li);
    }
  }
  const latched = state === "fault" || state === "estop" || faults.length > 0;
  $("faultbar").classList.toggle("active", latched);
  $("btn-reset").disabled = !(latched && S.isOperator);
  $("btn-reset").title = S.isOperator ? "clear latched faults and E-STOP (mode returns to idle)"
    : "claim the operator seat to reset";
  // the setpoint controls start from the server's reference
  if (!S.setpointSynced && f.ref && Number.isFinite(f.ref.alpha_deg) && Number.isFinite(f.ref.beta_deg)) {
    S.setpointSynced = true;
    setSetpoint(f.ref.alpha_deg, f.ref.beta_deg, false);
  }
  // mode radios follow the server, except while a switch is in flight: until a frame shows the
  // requested mode (or 3 s pass), frames from before the switch must not undo the operator's click
  if (S.pendingMode && (f.mode === S.pendingMode.mode || performance.now() > S.pendingMode.until)) {
    S.pendingMode = null;
  }
  if (!S.pendingMode && f.mode) {
    const r = document.querySelector(`input[name=mode][value="${f.mode}"]`);
    if (r && !r.checked) { r.checked = true; showModePanels(f.mode); }
  }
  // who owns the currents: operator (us or someone else) | trial | nobody
  renderHolder(f.owner ?? null, S.holderName ?? null);
  setText("state-reason", state === "hold" ? (f.hold_reason || "") : "");
  // repetitive control on estimated periods: the cardiac and respiratory periods it locked to
  // and whether each learner compensates
  setText("disturbance", disturbanceText(f.controller));
  const applied = f.torque?.cmd_body_nm;
  setText("t-applied", Array.isArray(applied)
    ? `${(applied[0] * 1e6).toFixed(2)}, ${(applied[1] * 1e6).toFixed(2)}` : "—");
}

function renderHolder(owner, name = null) {
  const el = $("holder");
  let text;
  if (S.isOperator) text = `operator: you (${$("op-name").value || "operator"})`;
  else if (owner === "operator") text = `operator: ${name ?? "someone else"} (read-only)`;
  else if (owner === "trial") text = "trial in control (read-only)";
  else text = "operator: free";
  setText("holder", text);
  el.classList.toggle("me", S.isOperator);
  // a seat held by someone else (or a trial) cannot be claimed: no doomed request
  $("btn-claim").disabled = S.isOperator || owner === "operator" || owner === "trial";
}

function renderConn(ok) {
  const el = $("conn");
  el.className = `pill ${ok ? "pill-on" : "pill-bad"}`;
  el.textContent = ok ? "connected" : "disconnected";
}

// ---------------------------------------------------------------- operator seat
function setOperator(on) {
  S.isOperator = on;
  $("op-name").hidden = on;
  $("btn-claim").disabled = on;
  $("btn-release").disabled = !on;
  for (const r of document.querySelectorAll("input[name=mode]")) r.disabled = !on;
  for (const id of ["alpha-sp", "beta-sp", "field-mt", "repetitive"]) $(id).disabled = !on;
  $("mode-lock").hidden = on;
  renderHolder(S.frame?.owner ?? null);
}

function openOperator(token) {
  S.op?.stop();
  const op = new OperatorClient({
    token,
    onStatus: (st, ev) => {
      if (st === "closed" && ev && (ev.code === 4401 || ev.code === 4403 || ev.code === 1008)) {
        say(`operator seat lost: ${ev.reason || "token rejected"}`, true);
        dropSeat();
      }
    },
    onError: (m) => say(`server: ${m.detail ?? m.error ?? m.message ?? JSON.stringify(m)}`, true),
  });
  S.op = op;
  op.start();
}

function dropSeat() {
  S.op?.stop();
  S.op = null;
  S.sending = false;
  api.setToken(null);
  setOperator(false);
}

async function claim() {
  const name = ($("op-name").value || "operator").trim().slice(0, 60) || "operator";
  localStorage.setItem("emns.name", name);
  const headers = {};
  const key = $("apikey").value.trim();
  try {
    const res = await fetch("/api/operator/claim", {
      method: "POST",
      headers: { "Content-Type": "application/json", ...(key ? { "X-API-Key": key } : {}), ...headers },
      body: JSON.stringify({ name }),
    });
    const r = await res.json().catch(() => ({}));
    if (!res.ok) throw new Error(typeof r.detail === "string" ? r.detail : res.statusText);
    api.setToken(r.token);
    setOperator(true);
    openOperator(r.token);
    say(`operator seat claimed as ${r.name}`);
  } catch (e) { fail("claim")(e); }
}

async function release() {
  zeroOnce();
  // the seat first: a poll sent while the release is in flight would carry a token the server
  // is about to end (and be refused)
  const token = api.token;
  dropSeat();
  try {
    await api.call("POST", "/api/operator/release", undefined, { token });
  } catch (e) { if (e.status !== 401) fail("release")(e); }
  say("operator seat released");
}

// ---------------------------------------------------------------- E-STOP / reset
async function estop(source) {
  zeroOnce();
  // Both paths: the operator channel (fast, if open) and REST (needs no token).
  if (S.op?.open) S.op.send({ type: "estop", reason: `operator e-stop (${source})` });
  try {
    await api.call("POST", "/api/estop", { reason: `operator e-stop (${source})` }, { auth: false });
    say(`E-STOP (${source})`, true);
  } catch (e) { fail("E-STOP")(e); }
}

async function reset() {
  try { await api.post("/api/reset"); say("reset sent"); } catch (e) { fail("reset")(e); }
}

// ---------------------------------------------------------------- modes
function showModePanels(mode) {
  $("mode-desc").textContent = MODE_DESC[mode] ?? "";
  $("attitude-panel").hidden = !(mode === "attitude" || mode === "field_alignment");
  $("field-panel").hidden = mode !== "field_alignment";
}

// Mode PUTs go one after the other, in the order clicked: two in flight at once travel on two
// connections and can reach the server in either order, leaving it in the mode clicked first.
let modeChain = Promise.resolve();
let modeUnanswered = 0;
async function setMode(mode) {
  const pending = { mode, until: performance.now() + 3000 };
  S.pendingMode = pending;
  showModePanels(mode);
  modeUnanswered++;
  const put = modeChain.then(() => {
    pending.until = performance.now() + 3000;   // the 3 s count from when it is sent
    return api.put("/api/mode", { mode });
  });
  modeChain = put.catch(() => {});
  try {
    await put;
    if (mode === "attitude" || mode === "field_alignment") sendSetpoint(true);
  } catch (e) {
    fail(`mode ${mode}`)(e);
    if (S.pendingMode === pending) S.pendingMode = null;   // refused: show the server's mode again
    if (S.frame && !S.pendingMode) {
      const r = document.querySelector(`input[name=mode][value="${S.frame.mode}"]`);
      if (r) { r.checked = true; showModePanels(S.frame.mode); }
    }
  } finally {
    modeUnanswered--;
  }
}

// Setpoint PUTs: at most every 100 ms and one at a time, the newest value next.  Two in flight at
// once (a drag, a slow round trip) can reach the server in either order and leave it at an older
// setpoint than the one the page shows.
let spTimer = null;
let spLastSent = 0;
let spInFlight = false;
let spAgain = false;
function sendSetpoint(now = false) {
  if (!S.isOperator) return;
  const go = async () => {
    if (spInFlight) { spAgain = true; return; }
    spInFlight = true;
    spLastSent = performance.now();
    const [a, b] = S.setpoint;
    try {
      await api.put("/api/setpoint", { alpha_deg: a, beta_deg: b });
    } catch (e) { fail("setpoint")(e); } finally { spInFlight = false; }
    if (spAgain) { spAgain = false; go(); }   // asked for meanwhile: the newest setpoint
  };
  clearTimeout(spTimer);
  spTimer = null;
  const wait = 100 - (performance.now() - spLastSent);
  if (now || wait <= 0) go(); else spTimer = setTimeout(() => { spTimer = null; go(); }, wait);
}

function setSetpoint(a, b, send = true) {
  S.setpoint = [a, b];
  $("alpha-sp").value = String(a);
  $("beta-sp").value = String(b);
  $("alpha-out").textContent = `${a.toFixed(1)}°`;
  $("beta-out").textContent = `${b.toFixed(1)}°`;
  if (send) sendSetpoint();
}

function sendOp(msg) {
  if (!S.op || !S.op.send(msg)) { say("operator channel not open", true); return false; }
  return true;
}

// ---------------------------------------------------------------- teleoperation
function readInput() {
  const opts = { deadzone: S.settings.deadzone, sensitivity: S.settings.sensitivity };
  if (S.padIndex != null) {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    const gp = pads[S.padIndex];
    if (gp && gp.connected) return { source: "gamepad", cmd: padToCommand(gp.axes, gp.buttons, opts), gp };
  }
  return { source: "keyboard", cmd: keysToCommand(S.keys, opts) };
}

const ZERO = () => ({ type: "command", enable: false, torque_body_nm: [0, 0], advancer_mm_s: 0 });

/** Send one explicit zero if the last command was enabled. */
function zeroOnce() {
  if (S.sending && S.op) S.op.send(ZERO());
  S.sending = false;
  S.lastWire = { enable: false, torque_body_nm: [0, 0], advancer_mm_s: 0 };
}

function commandTick() {
  const { source, cmd } = readInput();
  S.lastCmd = cmd;
  // pad E-STOP on the press edge
  if (source === "gamepad") {
    if (cmd.estop && !S.padEstopDown) estop("gamepad");
    S.padEstopDown = cmd.estop;
  }
  if (!S.isOperator || !S.op || !S.op.open) {
    S.sending = false;
    S.lastWire = { enable: false, torque_body_nm: [0, 0], advancer_mm_s: 0 };
    return;
  }
  if (cmd.enable) {
    const wire = toWire(cmd, S.maxTorqueNm, S.maxAdvancerMmS);
    const msg = { type: "command", ...wire };
    if (S.frame?.mode === "field_alignment") msg.field_mt = Number($("field-mt").value);
    if (S.op.send(msg)) { S.sending = true; S.lastWire = wire; }
  } else if (S.sending) {
    zeroOnce();
  }
}

function startCommands() {
  if (S.commandTimer == null) S.commandTimer = setInterval(commandTick, COMMAND_PERIOD_MS);
}
function stopCommands() {
  zeroOnce();
  S.keys.clear();   // key-ups are not seen while hidden: never resume on a stale key
  clearInterval(S.commandTimer);
  S.commandTimer = null;
}

let lastStickKey = "";
function renderTeleop() {
  const cmd = S.lastCmd;
  const w = S.lastWire;
  const padTxt = S.padIndex != null ? padLabel() : "no gamepad — keyboard";
  setText("pad-status", padTxt);
  $("pad-status").className = `pill ${S.padIndex != null ? "pill-on" : "pill-off"}`;
  const dm = $("deadman");
  const live = w.enable;
  const latched = S.frame && (S.frame.state === "estop" || S.frame.state === "fault");
  let dmText = "released";
  if (live) dmText = latched ? `ignored — ${S.frame.state === "estop" ? "E-stop" : "fault"}` : "enabled";
  else if (cmd.enable) dmText = !S.isOperator ? "held — claim first" : S.op?.open ? "held" : "held — no link";
  else if (S.isOperator && !S.op?.open) dmText = "no operator link";
  setText("deadman", dmText);
  dm.classList.toggle("on", live && !latched);
  dm.classList.toggle("warn", (live && latched) || (cmd.enable && !live) || (S.isOperator && !S.op?.open));
  setText("tx-sent", (w.torque_body_nm[0] * 1e6).toFixed(2));
  setText("ty-sent", (w.torque_body_nm[1] * 1e6).toFixed(2));
  setText("adv-sent", w.advancer_mm_s.toFixed(1));
  const raw = cmd.stick ? [cmd.stick[0], -cmd.stick[1]] : [0, 0];
  const st = {
    raw, deadzone: S.padIndex != null ? S.settings.deadzone : 0,
    sent: [w.torque_body_nm[0] / S.maxTorqueNm, w.torque_body_nm[1] / S.maxTorqueNm],
    enable: live, adv: S.maxAdvancerMmS > 0 ? w.advancer_mm_s / S.maxAdvancerMmS : 0,
  };
  const hb = currentHeadroom();
  const tau = S.frame?.torque?.cmd_body_nm ?? [0, 0];
  if (hb) st.overlay = (ctx, cx, cy, R) => drawHeadroom(ctx, cx, cy, R, S.maxTorqueNm, hb, tau);
  const key = `${raw[0].toFixed(3)},${raw[1].toFixed(3)},${st.sent[0].toFixed(3)},${st.sent[1].toFixed(3)},`
    + `${st.deadzone},${live},${st.adv.toFixed(3)},${hb?.t},${tau[0]},${tau[1]}`;
  if (key !== lastStickKey) {
    lastStickKey = key;
    drawStick($("stick"), st);
    const frac = hb ? headroomFraction(tau, hb.angles, hb.rc) : NaN;
    setText("t-headroom", !hb ? "—" : Number.isFinite(frac) ? `${Math.round(frac * 100)} %` : "none");
    $("t-headroom").classList.toggle("warn", frac > 0.8);
  }
}

function padLabel() {
  const gp = (navigator.getGamepads ? navigator.getGamepads() : [])[S.padIndex];
  if (!gp) return "gamepad";
  const name = (gp.id || "gamepad").replace(/\s*\(.*\)\s*$/, "").slice(0, 28);
  return `${name} · ${gp.mapping === "standard" ? "standard" : "non-standard mapping!"}`;
}

// ---------------------------------------------------------------- rendering loop
const plots = new LivePlots({
  angles: $("plot-angles"), currents: $("plot-currents"), residual: $("plot-residual"), field: $("plot-field"),
});

let lastPadDraw = 0;
const padDrawMs = [];   // the α–β pad's last redraw times (ms), reach shading included
let lastFrameKey = "";
let lastStatusDraw = 0;
function frameLoop(now) {
  if (S.frameDirty && S.frame) {
    // state, mode, owner and faults show at once; the numbers (loop timing, torque) at 5 Hz
    const f = S.frame;
    const key = `${f.state}|${f.mode}|${f.owner}|${f.hold_reason}|${(f.faults ?? []).length}`;
    if (key !== lastFrameKey || now - lastStatusDraw > 200) {
      lastFrameKey = key;
      lastStatusDraw = now;
      S.frameDirty = false;
      renderStatus(f);
    }
  }
  if (plots.draw()) S.drawCount++;
  renderTeleop();
  if (!$("attitude-panel").hidden && now - lastPadDraw > 50) {
    lastPadDraw = now;
    const f = S.frame;
    // the rule is torque control's: field alignment prescribes |b| instead (no reach shown there)
    const torqueMode = f?.mode === "attitude";
    const sp = torqueMode ? reachOf(S.setpoint[0], S.setpoint[1]) : null;
    const t0 = performance.now();
    drawAttitudePad($("att-pad"), {
      rangeDeg: 30, setpoint: S.setpoint, setpointClass: sp?.reach,
      ref: f?.ref ? [f.ref.alpha_deg, f.ref.beta_deg] : null,
      tip: f?.tip ? [f.tip.alpha_deg, f.tip.beta_deg] : null,
      underlay: sp ? (ctx, w, h) => {
        const classify = reachClassifier(S.frame, currentHeadroom(), S.rWH, S.plantK, S.tauHold);
        shadeReach(ctx, w, h, 30, (a, b) => classify(a, b).reach);
      } : null,
    });
    padDrawMs.push(performance.now() - t0);
    if (padDrawMs.length > 100) padDrawMs.shift();
    const el = $("sp-reach");
    setText("sp-reach", sp ? `setpoint ${REACH_TEXT[sp.reach]}: needs ${(Math.hypot(...sp.torque) * 1e6).toFixed(2)} µN m,`
      + ` ${Math.round(sp.fraction * 100)} % of the headroom`
      : torqueMode ? "setpoint reach: — (no pose or headroom yet)" : "setpoint reach: shown in attitude mode");
    el.dataset.reach = sp?.reach ?? "";
  }
  requestAnimationFrame(frameLoop);
}

const timeline = new Timeline(api, { strip: $("tl-strip"), detail: $("tl-detail"), windowSel: $("tl-window"),
  axis: $("tl-axis") });

const tel = new TelemetryClient({
  onFrame: (f) => {
    timeline.serverTime(f.server_t);
    S.frame = f;
    S.frameMs = performance.now();
    S.frameDirty = true;
    updateHoldingTorque(f);
    S.telCount++;
    plots.push(f);
  },
  onStatus: (st) => renderConn(st === "open"),
});

setInterval(() => {
  S.telRate = S.telCount;
  S.drawRate = S.drawCount;
  S.telCount = 0;
  S.drawCount = 0;
  setText("tel-rate", String(S.telRate));
  setText("fps", String(S.drawRate));
  if (S.isOperator && S.op?.open && !S.sending && !document.hidden && performance.now() - S.lastPing > 2000) {
    // keeps the claim alive (the server releases it after claim_timeout_s of silence); pong → RTT
    S.lastPing = performance.now();
    S.op.send({ type: "ping" });
  }
  const rtt = S.op?.rttMs;
  setText("rtt", Number.isFinite(rtt) ? rtt.toFixed(1) : "—");
}, 1000);

// ---------------------------------------------------------------- events
function isTextField(el) {
  if (!el) return false;
  if (el.tagName === "TEXTAREA" || el.tagName === "SELECT") return true;
  return el.tagName === "INPUT" && !["range", "checkbox", "radio", "button", "file"].includes(el.type);
}
const DRIVE_CODES = new Set(Object.values(KEYS).flat());

window.addEventListener("keydown", (ev) => {
  if (ev.code === "Space" && !isTextField(ev.target)) {
    ev.preventDefault();
    if (!ev.repeat) estop("Space");
    return;
  }
  if (isTextField(ev.target)) return;
  if (DRIVE_CODES.has(ev.code)) {
    const onControl = ev.target?.type === "range" || ev.target?.type === "radio" || ev.target?.tagName === "SELECT";
    if (ev.code.startsWith("Arrow") && onControl) return;   // arrows move the focused slider / radio
    S.keys.add(ev.code);
    if (ev.code.startsWith("Arrow")) ev.preventDefault();   // no page scrolling while driving
  }
});
window.addEventListener("keyup", (ev) => { S.keys.delete(ev.code); });
window.addEventListener("blur", () => { S.keys.clear(); });

window.addEventListener("gamepadconnected", (ev) => {
  if (S.padIndex == null) S.padIndex = ev.gamepad.index;
  say(`gamepad connected: ${ev.gamepad.id}${ev.gamepad.mapping === "standard" ? "" : " (non-standard mapping)"}`);
});
window.addEventListener("gamepaddisconnected", (ev) => {
  if (S.padIndex !== ev.gamepad.index) return;
  S.padIndex = null;
  S.padEstopDown = false;
  zeroOnce();
  say("gamepad disconnected — torque zeroed", true);
});

document.addEventListener("visibilitychange", () => {
  if (document.hidden) stopCommands(); else startCommands();
});

$("btn-estop").addEventListener("click", () => estop("button"));
$("btn-reset").addEventListener("click", reset);
$("btn-claim").addEventListener("click", claim);
$("btn-release").addEventListener("click", release);
for (const r of document.querySelectorAll("input[name=mode]")) {
  r.addEventListener("change", () => { if (r.checked) setMode(r.value); });
}
$("alpha-sp").addEventListener("input", (e) => setSetpoint(Number(e.target.value), S.setpoint[1]));
$("beta-sp").addEventListener("input", (e) => setSetpoint(S.setpoint[0], Number(e.target.value)));
// drag-to-steer: only with the seat and the deadman held (js/steer.js)
const steer = new PadSteer($("att-pad"), {
  isOperator: () => S.isOperator,
  deadmanHeld: () => Boolean(S.lastCmd.enable),
  toAngles: (x, y) => padToAngles($("att-pad"), x, y, 30),
  set: (a, b, final) => { setSetpoint(a, b, false); sendSetpoint(final); },
  say,
});
const haptics = new Haptics(() => {
  const gp = S.padIndex != null && navigator.getGamepads ? navigator.getGamepads()[S.padIndex] : null;
  return gp && gp.connected ? gp : null;
});
haptics.enabled = localStorage.getItem("emns.rumble") !== "off";
$("rumble").checked = haptics.enabled;
$("rumble").addEventListener("change", (e) => {
  haptics.enabled = e.target.checked;
  localStorage.setItem("emns.rumble", e.target.checked ? "on" : "off");
});
setInterval(() => {
  const f = S.frame;
  const hb = currentHeadroom();
  const tau = f?.torque?.cmd_body_nm;
  haptics.update({
    state: f?.state ?? null,
    fraction: hb && tau ? headroomFraction(tau, hb.angles, hb.rc) : null,
    warn: S.isOperator && Boolean(S.lastWire.enable),
  });
  setText("haptics-status", haptics.status());
}, 100);
$("field-mt").addEventListener("input", (e) => { $("field-out").textContent = `${Number(e.target.value).toFixed(1)} mT`; });
$("repetitive").addEventListener("change", (e) => {
  if (!sendOp({ type: "repetitive", enabled: e.target.checked })) e.target.checked = !e.target.checked;
});
// Layout option: the 3D view in the large middle tile, the plots in the side column.
function setLayout3d(large) {
  document.querySelector("main.grid").classList.toggle("layout-3d", large);
}
$("view3d-large").checked = localStorage.getItem("emns.layout3d") === "large";
setLayout3d($("view3d-large").checked);
$("view3d-large").addEventListener("change", (e) => {
  localStorage.setItem("emns.layout3d", e.target.checked ? "large" : "small");
  setLayout3d(e.target.checked);
});
// The embedded 3D view must not keep the keyboard: a click in it (to orbit) moves the focus into
// the iframe, where Space (E-STOP) and the drive keys would go to viser's own camera keys. Take the
// focus straight back; the mouse still orbits, pans and clicks the view's buttons.
window.addEventListener("blur", () => {
  setTimeout(() => {
    if (document.activeElement === $("viser")) { $("viser").blur(); window.focus(); }
  }, 0);
});
$("view3d").checked = localStorage.getItem("emns.view3d") !== "off";
$("view3d").addEventListener("change", (e) => {
  localStorage.setItem("emns.view3d", e.target.checked ? "on" : "off");
  setupViser(viserUrl);
});
$("sensitivity").value = String(Math.round(S.settings.sensitivity * 100));
$("deadzone").value = String(Math.round(S.settings.deadzone * 100));
$("sens-out").textContent = `${$("sensitivity").value} %`;
$("dz-out").textContent = `${$("deadzone").value} %`;
$("sensitivity").addEventListener("input", (e) => {
  S.settings.sensitivity = Number(e.target.value) / 100;
  $("sens-out").textContent = `${e.target.value} %`;
  saveSettings();
});
$("deadzone").addEventListener("input", (e) => {
  S.settings.deadzone = Number(e.target.value) / 100;
  $("dz-out").textContent = `${e.target.value} %`;
  saveSettings();
});

// ---------------------------------------------------------------- start
async function main() {
  setOperator(false);
  showModePanels("idle");
  renderConn(false);
  // a pad that was connected before the page loaded shows up on the first poll
  for (const gp of navigator.getGamepads ? navigator.getGamepads() : []) {
    if (gp && gp.connected) { S.padIndex = gp.index; break; }
  }
  try { await loadConfig(); } catch (e) { fail("config")(e); }
  await pollHealth();
  if (api.token) { setOperator(true); openOperator(api.token); }
  $("op-name").value = localStorage.getItem("emns.name") || "operator";
  setInterval(pollHealth, 2000);
  tel.start();
  startCommands();
  requestAnimationFrame(frameLoop);
  new Trials(api, { say, fail, isOperator: () => S.isOperator }).start();
  const fluoro = new FluoroPanel(api, { say, fail, isOperator: () => S.isOperator, mode: () => S.frame?.mode,
    state: () => S.frame?.state });
  // the tune panel asks the loop for its gains only while the loop is up: not during a pose-source
  // switch this page asked for (the loop restarts), nor when telemetry has stopped
  new Tune(api, { say, fail, isOperator: () => S.isOperator,
    loopLive: () => !fluoro.switching && S.health?.loop?.alive !== false &&
      performance.now() - (S.frameMs ?? -1e9) < LIVE_FRAME_MS }).start();
  timeline.start();
  fluoro.start();
  new Steer3d(api, $("steer3d"), { say, isOperator: () => S.isOperator && Boolean(viserUrl) }).start();
}

main();
