// A Foxglove WebSocket client (Foxglove's own @foxglove/ws-protocol over `ws`), as the Foxglove
// app and Lichtblick connect to a live source. It offers the subprotocols foxglove.sdk.v1 (what
// foxglove-sdk's server accepts: foxglove.websocket.v1 under its new name, the same messages)
// and foxglove.websocket.v1, as Lichtblick does since its PR #819 (SUBPROTOCOLS below overrides
// them, to show an old client's refusal). It waits for the
// server's advertise, subscribes to the channels whose topic matches a pattern, receives the
// binary message data, parses each message as JSON and validates it against the channel's
// advertised JSON Schema (ajv). Prints one JSON object. tests/test_foxglove_live.py runs it.
//
//   node foxglove_client.mjs ws://127.0.0.1:8765 '/out/1$' COUNT TIMEOUT_S
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: its named exports are on the default one
const { FoxgloveClient } = wsProtocol;
import { WebSocket } from "ws";
import Ajv2020 from "ajv/dist/2020.js";

const [url, pattern, countArg, timeoutArg] = process.argv.slice(2);
const want = Number(countArg ?? 20);
const deadline = Date.now() + 1000 * Number(timeoutArg ?? 60);
const re = new RegExp(pattern ?? "/out/1$");
const ajv = new Ajv2020({ strict: true });
const decoder = new TextDecoder("utf-8", { fatal: true });
const protocols = process.env.SUBPROTOCOLS ? process.env.SUBPROTOCOLS.split(",")
                                           : ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];

const result = { url, server: null, subprotocol: null, advertised: [], subscribed: [], received: 0,
                 invalid: 0, first_error: null, messages: [], connect_attempts: 0 };

function finish(code) {
  console.log(JSON.stringify(result));
  process.exit(code);
}

function connect() {
  result.connect_attempts += 1;
  const ws = new WebSocket(url, protocols);
  const client = new FoxgloveClient({ ws });
  const channels = new Map(); // subscription id -> {channel, validate}
  client.on("open", () => { result.subprotocol = ws.protocol; });
  client.on("serverInfo", (info) => { result.server = info.name; });
  client.on("advertise", (list) => {
    for (const ch of list) {
      result.advertised.push({ topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName,
                               schemaEncoding: ch.schemaEncoding });
      if (!re.test(ch.topic)) continue;
      const validate = ch.schemaEncoding === "jsonschema" ? ajv.compile(JSON.parse(ch.schema)) : null;
      const sub = client.subscribe(ch.id);
      channels.set(sub, { channel: ch, validate });
      result.subscribed.push(ch.topic);
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const c = channels.get(subscriptionId);
    if (!c) return;
    result.received += 1;
    try {
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      const value = JSON.parse(decoder.decode(bytes));
      if (c.validate && !c.validate(value)) {
        result.invalid += 1;
        result.first_error ??= ajv.errorsText(c.validate.errors);
      }
      if (result.messages.length < want) {
        result.messages.push({ topic: c.channel.topic, log_time: timestamp.toString(), k: value.k, x: value.x,
                               kind: value.kind });
      }
    } catch (e) {
      result.invalid += 1;
      result.first_error ??= String(e);
    }
    if (result.received >= want) {
      client.close();
      finish(0);
    }
  });
  client.on("error", (e) => {
    const msg = String(e.message ?? e);
    result.last_error = msg;
    // every distinct error: once the run ends the retries see ECONNREFUSED, after the real answer
    result.errors ??= [];
    if (!result.errors.includes(msg)) result.errors.push(msg);
  });
  client.on("close", () => {
    if (Date.now() > deadline) finish(1);
    if (result.received < want) setTimeout(connect, 200); // not up yet, or the run ended: try again
  });
}

setTimeout(() => finish(1), Math.max(0, deadline - Date.now()));
connect();
