// A Foxglove WebSocket client for the viewer tests: the protocol library the Foxglove app uses
// (@foxglove/ws-protocol) and its ROS 2 CDR decoder (@foxglove/rosmsg2-serialization).
//
//   node client.mjs URL --out FILE [--timeout S] [--linger S] [--abuse]
//
// It subscribes to every channel the server advertises, decodes each message with the schema its
// channel advertised (ros2msg + cdr, or jsonschema + json) and writes one JSON line per message to
// FILE: {topic, schema, log_time (ns, string), bytes, message}, or {topic, error} when a message
// does not decode. It stops once every advertised channel has delivered a message and `--linger`
// more seconds have passed (or after `--timeout` seconds, or when the server closes), then prints
// a JSON summary on stdout: channels, counts, bytes received, the wall time it listened.
// --abuse: once this client has received its first ABUSE_AFTER messages (early in the run, so the
// rest of the run shows whether it is still served), a second connection sends garbage,
// subscribes to channels that do not exist and is dropped without a close handshake; the summary
// then holds the status messages the server sent it and how many messages this client received
// after the abuse.
// --stall: once the first message arrives, stop reading from the socket (a client that hangs with
// every channel subscribed); it then waits, reading nothing, until --timeout or until it is killed.
import { writeFileSync } from "node:fs";

import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;   // a CommonJS module

// foxglove-sdk's server speaks this subprotocol (it refuses foxglove.websocket.v1)
const SUBPROTOCOL = "foxglove.sdk.v1";

function option(name, fallback) {
  const i = process.argv.indexOf(name);
  return i > 0 && i + 1 < process.argv.length ? process.argv[i + 1] : fallback;
}
const url = process.argv[2];
const out = option("--out", null);
const timeout = Number(option("--timeout", "60")) * 1000;
const linger = Number(option("--linger", "0")) * 1000;
const abuse = process.argv.includes("--abuse");
const stall = process.argv.includes("--stall");

function plain(value) {
  // BigInt and typed arrays as JSON: uint64 as a decimal string, arrays as lists
  return JSON.parse(JSON.stringify(value, (_k, v) => {
    if (typeof v === "bigint") return v.toString();
    if (ArrayBuffer.isView(v) && !(v instanceof DataView)) return Array.from(v, (x) => (typeof x === "bigint" ? x.toString() : x));
    return v;
  }));
}

function decoderFor(channel) {
  if (channel.encoding === "cdr" && channel.schemaEncoding === "ros2msg") {
    const reader = new MessageReader(parse(channel.schema, { ros2: true }));
    return (bytes) => reader.readMessage(bytes);
  }
  if (channel.encoding === "json") {
    const text = new TextDecoder();
    return (bytes) => JSON.parse(text.decode(bytes));
  }
  throw new Error(`no decoder for ${channel.encoding} / ${channel.schemaEncoding}`);
}

const channels = new Map();      // channel id -> {channel, decode, count, bytes}
const bySubscription = new Map();
const lines = [];
let bytesReceived = 0;
let firstMessageWall = null;
let allSeenWall = null;
let afterAbuse = 0;
let abuseReport = null;
let received = 0;
const ABUSE_AFTER = 100;
let serverTimes = 0;
let lastServerTime = null;
const started = Date.now();

const ws = new WebSocket(url, [SUBPROTOCOL]);
ws.on("message", (data, isBinary) => {
  bytesReceived += data.byteLength ?? Buffer.byteLength(data);
});
const client = new FoxgloveClient({ ws });

function summary(reason) {
  const wall = (Date.now() - (firstMessageWall ?? started)) / 1000;
  return {
    reason,
    subprotocol: ws.protocol,
    channels: [...channels.values()].map((c) => ({
      topic: c.channel.topic, schema: c.channel.schemaName, schemaEncoding: c.channel.schemaEncoding,
      encoding: c.channel.encoding, count: c.count, bytes: c.bytes, errors: c.errors,
    })),
    bytes_received: bytesReceived,
    listen_wall_s: wall,
    server_time_messages: serverTimes,
    last_server_time: lastServerTime,
    after_abuse: afterAbuse,
    abuse: abuseReport,
  };
}

let finished = false;
function finish(reason) {
  if (finished) return;
  finished = true;
  if (out) writeFileSync(out, lines.join("\n") + (lines.length ? "\n" : ""));
  process.stdout.write(JSON.stringify(summary(reason)) + "\n");
  try { ws.close(); } catch { /* already closed */ }
  process.exit(0);
}
setTimeout(() => finish("timeout"), timeout);

client.on("advertise", (advertised) => {
  for (const channel of advertised) {
    let decode;
    try {
      decode = decoderFor(channel);
    } catch (err) {
      decode = () => { throw err; };
    }
    channels.set(channel.id, { channel, decode, count: 0, bytes: 0, errors: 0 });
    bySubscription.set(client.subscribe(channel.id), channel.id);
  }
});
client.on("time", (event) => {
  serverTimes += 1;
  lastServerTime = event.timestamp.toString();
});
client.on("message", (event) => {
  const entry = channels.get(bySubscription.get(event.subscriptionId));
  if (!entry) return;
  if (firstMessageWall === null && stall) {
    ws._socket.pause();                // TCP back-pressure: the server's queue for this client fills
    client.off("close", onClose);
  }
  firstMessageWall ??= Date.now();
  const bytes = new Uint8Array(event.data.buffer, event.data.byteOffset, event.data.byteLength);
  entry.count += 1;
  entry.bytes += bytes.byteLength;
  if (abuseReport) afterAbuse += 1;
  received += 1;
  if (abuse && received === ABUSE_AFTER) misbehave();
  try {
    const message = entry.decode(bytes);
    lines.push(JSON.stringify({ topic: entry.channel.topic, schema: entry.channel.schemaName,
      log_time: event.timestamp.toString(), bytes: bytes.byteLength, message: plain(message) }));
  } catch (err) {
    entry.errors += 1;
    lines.push(JSON.stringify({ topic: entry.channel.topic, error: String(err) }));
  }
  if (allSeenWall === null && channels.size > 0 && [...channels.values()].every((c) => c.count > 0)) {
    allSeenWall = Date.now();
    setTimeout(() => finish("all channels"), linger);
  }
});
function onClose() { finish("server closed"); }
client.on("close", onClose);
client.on("error", (err) => lines.push(JSON.stringify({ topic: null, error: String(err) })));

function misbehave() {
  // a second client that breaks the protocol, then vanishes without a close handshake
  const bad = new WebSocket(url, [SUBPROTOCOL]);
  const statuses = [];
  bad.on("message", (data, isBinary) => {
    if (isBinary) return;
    const msg = JSON.parse(data.toString());
    if (msg.op === "status") statuses.push({ level: msg.level, message: msg.message });
  });
  bad.on("open", () => {
    bad.send("this is not json");
    bad.send(JSON.stringify({ op: "no such operation" }));
    bad.send(Buffer.from([0xff, 0x00, 0x13, 0x37]));
    bad.send(JSON.stringify({ op: "subscribe", subscriptions: [{ id: 1, channelId: 987654321 }] }));
    bad.send(JSON.stringify({ op: "subscribe", subscriptions: "garbage" }));
    bad.send(JSON.stringify({ op: "unsubscribe", subscriptionIds: [424242] }));
    setTimeout(() => {
      abuseReport = { statuses, open_before_drop: bad.readyState === WebSocket.OPEN };
      bad.terminate();                 // no close frame: the TCP connection just ends
    }, 1500);
  });
  bad.on("error", () => { /* the server may close it first: that is what the protocol allows */ });
}
