// Foxglove's own client (@foxglove/ws-protocol) against `emns serve --foxglove-port`:
// subscribes to every advertised channel for DURATION_MS from the first advertisement and prints one JSON summary line
// ({serverInfo, channels: [{topic, schemaName, encoding, messages, firstBytes}]}).
// Usage: node subscribe.js ws://127.0.0.1:PORT DURATION_MS
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { WebSocket } = require("ws");

const url = process.argv[2];
const durationMs = Number(process.argv[3] || 3000);
// foxglove-sdk 0.30 names the protocol foxglove.sdk.v1; the client speaks it when offered.
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const channels = new Map();
const bySub = new Map();
let serverInfo = null;
const errors = [];

client.on("error", (e) => errors.push(String(e && e.message ? e.message : e)));
client.on("serverInfo", (info) => { serverInfo = { name: info.name, capabilities: info.capabilities }; });
let timer = null;
const finish = () => {
  process.stdout.write(JSON.stringify({ serverInfo, protocol: ws.protocol, errors, channels: [...channels.values()] }) + "\n");
  ws.close();
  process.exit(0);
};
client.on("advertise", (chs) => {
  // the window starts once subscribed: start-up and connecting (seconds on a loaded machine) are not in it
  if (timer === null) timer = setTimeout(finish, durationMs);
  for (const c of chs) {
    const rec = { topic: c.topic, schemaName: c.schemaName, encoding: c.encoding, messages: 0, firstBytes: 0 };
    channels.set(c.id, rec);
    bySub.set(client.subscribe(c.id), rec);
  }
});
client.on("message", (m) => {
  const rec = bySub.get(m.subscriptionId);
  if (!rec) return;
  rec.messages += 1;
  if (!rec.firstBytes) rec.firstBytes = m.data.byteLength;
  if (rec.encoding === "json" && !rec.sample) rec.sample = JSON.parse(Buffer.from(m.data.buffer, m.data.byteOffset, m.data.byteLength).toString());
});
setTimeout(finish, durationMs + 50000);   // never advertised: report what there is
