// The live-view test's client (tests/live.rs): Foxglove's own WebSocket-protocol client,
// `@foxglove/ws-protocol`, on the `ws` socket opened with the SDK server's subprotocol.
//
//   node live_client.js URL OUT.jsonl read    subscribe to every channel, write each message
//                                             as {"topic", "t", "b64"} until the server closes
//   node live_client.js URL OUT.jsonl stuck   subscribe to every channel, then stop reading
//                                             until stdin closes; then read what is left and
//                                             write it the same way
//
// It prints "subscribed N" once it subscribed to N channels.
"use strict";
const fs = require("fs");
const WebSocket = require("ws");
const { FoxgloveClient } = require("@foxglove/ws-protocol");

const [url, outPath, mode] = process.argv.slice(2);
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const topics = new Map();
const out = fs.openSync(outPath, "w");

client.on("advertise", (channels) => {
  for (const ch of channels) {
    topics.set(client.subscribe(ch.id), ch.topic);
  }
  process.stdout.write(`subscribed ${topics.size}\n`);
  if (mode === "stuck") {
    ws.pause();
    process.stdin.resume();
    process.stdin.on("end", () => ws.resume());
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const bytes = Buffer.from(data.buffer, data.byteOffset, data.byteLength);
  const line = { topic: topics.get(subscriptionId), t: timestamp.toString(), b64: bytes.toString("base64") };
  fs.writeSync(out, JSON.stringify(line) + "\n");
});
client.on("error", (e) => process.stderr.write(`client error: ${e && e.message}\n`));
client.on("close", () => {
  fs.closeSync(out);
  process.exit(0);
});
