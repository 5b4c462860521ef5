// A Foxglove WebSocket client, made of Foxglove's own packages: @foxglove/ws-protocol for the
// protocol, @foxglove/rosmsg to parse each channel's ros2msg schema, and
// @foxglove/rosmsg2-serialization to decode its CDR messages, as the Foxglove app does.
//
//   node client.mjs OUT.json SECONDS URL [URL...]
//
// Connects to every URL, subscribes to every channel advertised, decodes every message for
// SECONDS, then writes per server and topic: the schema, the count, decode errors, log times
// that went backwards, the last message, and for arrays of numbers (Float64MultiArray's
// `data`) their min, max and non-finite count. Exits 1 if a server could not be reached.

import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import { writeFileSync } from "node:fs";
import WebSocket from "ws";

// CommonJS packages: their exports through the default import
const { FoxgloveClient } = wsProtocol;
const { parse } = rosmsg;
const { MessageReader } = rosmsg2;

const [out, seconds, ...urls] = process.argv.slice(2);
if (!out || !seconds || urls.length === 0) {
  console.error("usage: node client.mjs OUT.json SECONDS URL [URL...]");
  process.exit(2);
}

// JSON-able: typed arrays as arrays, bigints as numbers, non-finite numbers as strings
function plain(v) {
  if (typeof v === "bigint") return Number(v);
  if (typeof v === "number") return Number.isFinite(v) ? v : String(v);
  if (ArrayBuffer.isView(v)) return Array.from(v, plain);
  if (Array.isArray(v)) return v.map(plain);
  if (v && typeof v === "object") {
    return Object.fromEntries(Object.entries(v).map(([k, x]) => [k, plain(x)]));
  }
  return v;
}

function watch(url, result) {
  const server = { url, name: null, topics: {}, errors: [] };
  result.servers.push(server);
  // the SDK's server speaks foxglove.sdk.v1; the npm client's own name is the older one
  const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const subs = new Map(); // subscription id -> { topic, reader }
  client.on("serverInfo", (info) => {
    server.name = info.name;
    server.capabilities = info.capabilities;
  });
  client.on("error", (e) => server.errors.push(String(e?.message ?? e)));
  client.on("close", () => server.closed = true);
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      const t = (server.topics[ch.topic] = {
        schemaName: ch.schemaName,
        encoding: ch.encoding,
        schemaEncoding: ch.schemaEncoding,
        count: 0,
        decodeErrors: 0,
        backwards: 0,
        lastLogTime: null,
        last: null,
      });
      let reader;
      try {
        reader = new MessageReader(parse(ch.schema, { ros2: true }));
      } catch (e) {
        t.schemaError = String(e?.message ?? e);
        continue;
      }
      const id = client.subscribe(ch.id);
      subs.set(id, { t, reader });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const s = subs.get(subscriptionId);
    if (!s) return;
    const { t, reader } = s;
    let msg;
    try {
      msg = reader.readMessage(data);
    } catch (e) {
      t.decodeErrors += 1;
      t.lastDecodeError = String(e?.message ?? e);
      return;
    }
    t.count += 1;
    const ts = Number(timestamp);
    if (t.lastLogTime !== null && ts < t.lastLogTime) t.backwards += 1;
    t.lastLogTime = ts;
    t.last = plain(msg);
    if (msg.data && ArrayBuffer.isView(msg.data)) {
      for (const x of msg.data) {
        if (!Number.isFinite(x)) {
          t.nonFinite = (t.nonFinite ?? 0) + 1;
          continue;
        }
        t.min = t.min === undefined ? x : Math.min(t.min, x);
        t.max = t.max === undefined ? x : Math.max(t.max, x);
      }
    }
  });
  return ws;
}

const result = { servers: [] };
const sockets = urls.map((u) => watch(u, result));
setTimeout(() => {
  for (const ws of sockets) ws.close();
  writeFileSync(out, JSON.stringify(result, null, 1));
  const reached = result.servers.every((s) => s.name !== null);
  for (const s of result.servers) {
    const counts = Object.entries(s.topics).map(([k, t]) => `${k}=${t.count}`);
    console.log(`${s.url} (${s.name}): ${counts.join(" ")}${s.errors.length ? " errors: " + s.errors.join("; ") : ""}`);
  }
  process.exit(reached ? 0 : 1);
}, Number(seconds) * 1000);
