// Network: REST calls (bearer token), the telemetry WebSocket (credit flow control: the client
// grants frames, the server sends at most that many and always the newest) and the operator
// WebSocket (commands with seq; acks carry seq → round-trip latency).

export class ApiError extends Error {
  constructor(status, detail) {
    super(`${status}: ${detail}`);
    this.status = status;
    this.detail = detail;
  }
}

function detailText(body) {
  if (body == null) return "";
  if (typeof body === "string") return body;
  const d = body.detail ?? body.error ?? body.message ?? body;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) return d.map((e) => `${(e.loc ?? []).join(".")}: ${e.msg ?? JSON.stringify(e)}`).join("; ");
  return JSON.stringify(d);
}

export class Api {
  constructor() {
    this.token = sessionStorage.getItem("emns.token") || null;
  }

  setToken(token) {
    this.token = token;
    if (token) sessionStorage.setItem("emns.token", token);
    else sessionStorage.removeItem("emns.token");
  }

  async call(method, path, body, { auth = true, raw = false, token = this.token } = {}) {
    const headers = {};
    if (body !== undefined) headers["Content-Type"] = "application/json";
    if (auth && token) headers.Authorization = `Bearer ${token}`;
    const res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    if (raw) return res;
    const text = await res.text();
    let data = null;
    if (text) {
      try { data = JSON.parse(text); } catch { data = text; }
    }
    if (!res.ok) throw new ApiError(res.status, detailText(data) || res.statusText);
    return data;
  }

  get(path) { return this.call("GET", path); }
  post(path, body) { return this.call("POST", path, body); }
  put(path, body) { return this.call("PUT", path, body); }
}

const wsUrl = (path) => `${location.protocol === "https:" ? "wss:" : "ws:"}//${location.host}${path}`;

/**
 * Telemetry stream with credit-based flow control.  `onFrame(frame)` per frame; the client
 * tops its credit up to `batch` whenever it drops to half, so at most `batch` frames are ever in
 * flight (8 frames = 133 ms at 60 Hz: the worst-case lag of a slow page) and the server always
 * sends the newest.  The window also bounds the rate to ~batch/2 per round trip, so it must not
 * be much smaller: 4–8 frames per ~50 ms round trip on a loaded machine still passes 60 Hz.
 */
export class TelemetryClient {
  constructor({ onFrame, onStatus, batch = 8 }) {
    this.onFrame = onFrame;
    this.onStatus = onStatus;
    this.batch = batch;
    this.credit = 0;
    this.ws = null;
    this.closed = false;
    this.backoffMs = 250;
    this.frames = 0;
  }

  start() {
    this.closed = false;
    // credit=0: the server starts with none, so the local count is exact
    const ws = new WebSocket(wsUrl("/ws/telemetry?credit=0"));
    this.ws = ws;
    ws.onopen = () => {
      this.backoffMs = 250;
      this.credit = 0;
      this.grant();
      this.onStatus?.("open");
    };
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      if (msg && msg.type && msg.type !== "telemetry" && msg.seq === undefined) return;  // control message
      this.credit = Math.max(0, this.credit - 1);
      this.frames++;
      this.onFrame(msg);
      if (this.credit <= this.batch / 2) this.grant();
    };
    ws.onclose = () => {
      this.ws = null;
      this.onStatus?.("closed");
      if (!this.closed) {
        setTimeout(() => { if (!this.closed) this.start(); }, this.backoffMs);
        this.backoffMs = Math.min(4000, this.backoffMs * 2);
      }
    };
    ws.onerror = () => {};  // onclose follows; no console noise
  }

  grant() {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return;
    const n = this.batch - this.credit;
    if (n <= 0) return;
    this.credit += n;
    this.ws.send(JSON.stringify({ type: "credit", n }));
  }

  stop() {
    this.closed = true;
    this.ws?.close();
  }
}

/**
 * Operator channel.  `send(msg)` stamps a seq on commands and remembers the send time;
 * acks {seq} give the round-trip latency (exponential average in `rttMs`).
 */
export class OperatorClient {
  constructor({ token, onStatus, onAck, onError }) {
    this.token = token;
    this.onStatus = onStatus;
    this.onAck = onAck;
    this.onError = onError;
    this.seq = 0;
    this.pending = new Map();   // seq → performance.now() at send
    this.rttMs = NaN;
    this.ws = null;
    this.closed = false;
    this.backoffMs = 250;
    this.acks = 0;
    this.sent = 0;
  }

  get open() { return this.ws != null && this.ws.readyState === WebSocket.OPEN; }

  start() {
    this.closed = false;
    const ws = new WebSocket(wsUrl(`/ws/operator?token=${encodeURIComponent(this.token)}`));
    this.ws = ws;
    ws.onopen = () => { this.backoffMs = 250; this.onStatus?.("open"); };
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      if (msg.type === "hello") { this.hello = msg; }
      if (msg.type === "error" || msg.ok === false) { this.onError?.(msg); }
      if (typeof msg.seq === "number" && this.pending.has(msg.seq)) {
        const dt = performance.now() - this.pending.get(msg.seq);
        this.pending.delete(msg.seq);
        this.rttMs = Number.isFinite(this.rttMs) ? 0.9 * this.rttMs + 0.1 * dt : dt;
        this.acks++;
      }
      this.onAck?.(msg);
    };
    ws.onclose = (ev) => {
      this.ws = null;
      this.pending.clear();
      this.onStatus?.("closed", ev);
      // 4401/4403/1008: the token is no longer valid; the app decides (no reconnect loop).
      if (!this.closed && ev.code !== 4401 && ev.code !== 4403 && ev.code !== 1008) {
        setTimeout(() => { if (!this.closed) this.start(); }, this.backoffMs);
        this.backoffMs = Math.min(4000, this.backoffMs * 2);
      }
    };
    ws.onerror = () => {};
  }

  /** Send one message; commands get the next seq.  Returns false if the socket is not open. */
  send(msg) {
    if (!this.open) return false;
    if (msg.type === "command" || msg.type === "ping") {
      msg.seq = ++this.seq;
      const now = performance.now();
      this.pending.set(msg.seq, now);
      if (this.pending.size > 200) {
        for (const [k, t0] of this.pending) if (now - t0 > 2000) this.pending.delete(k);
      }
    }
    this.ws.send(JSON.stringify(msg));
    this.sent++;
    return true;
  }

  stop() {
    this.closed = true;
    this.ws?.close();
    this.ws = null;
  }
}
