// The older Foxglove WebSocket client (`@foxglove/ws-protocol` 0.8, subprotocol
// foxglove.websocket.v1) against the live view: connect, read the server's greeting and
// channels, subscribe to TOPIC, and print one JSON line with what came. Exit 1 on a timeout.
// Usage: node foxglove_client.js ws://HOST:PORT TOPIC TIMEOUT_S   (NODE_PATH: target/npm/node_modules)
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, topic, timeoutS] = process.argv.slice(2);
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const seen = { server: null, protocol: null, channels: [], messages: 0, first: null, error: null };
let subscription = null;

function done(code) {
  process.stdout.write(JSON.stringify(seen) + "\n");
  client.close();
  process.exit(code);
}

client.on("open", () => {
  seen.protocol = ws.protocol;
});
client.on("error", (e) => {
  seen.error = String(e && e.message ? e.message : e);
  done(1);
});
client.on("serverInfo", (info) => {
  seen.server = info.name;
});
client.on("advertise", (channels) => {
  for (const c of channels) {
    seen.channels.push(c.topic);
    if (c.topic === topic && subscription === null) {
      subscription = client.subscribe(c.id);
    }
  }
});
client.on("message", ({ subscriptionId, data }) => {
  if (subscriptionId !== subscription) return;
  seen.messages += 1;
  if (seen.first === null) {
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    seen.first = JSON.parse(new TextDecoder().decode(bytes));
  }
  if (seen.messages >= 3) done(0);
});
setTimeout(() => {
  seen.error = `timed out after ${timeoutS} s`;
  done(1);
}, Number(timeoutS) * 1000);
