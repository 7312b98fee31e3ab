// Reads an MCAP file the way Foxglove does and decodes every message with its channel's
// declared encoding and schema: @mcap/core's indexed reader (the summary, the chunk indexes, the
// chunks decompressed with fzstd / lz4js as Foxglove registers them), then for each channel
//   json + jsonschema: JSON.parse every message and validate it against the schema (ajv)
//   anything else:     undecodable (Foxglove shows "Unsupported encoding")
// Prints one JSON object: {messages, channels: {topic#id: {...}}, undecodable_channels, problems}.
//
//   node check_mcap.mjs FILE.mcap        (tests/test_mcap_node.py runs it)
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { decompress as zstdDecompress } from "fzstd";
import Ajv2020 from "ajv/dist/2020.js";

const path = process.argv[2];
if (!path) {
  console.error("usage: node check_mcap.mjs FILE.mcap");
  process.exit(2);
}

const fh = await open(path, "r");
const { size } = await fh.stat();
const readable = {
  size: async () => BigInt(size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    const { bytesRead } = await fh.read(buf, 0, Number(length), Number(offset));
    if (bytesRead !== Number(length)) throw new Error(`short read at ${offset}`);
    return buf;
  },
};

const decompressHandlers = {
  zstd: (buffer, decompressedSize) => {
    const out = zstdDecompress(buffer, new Uint8Array(Number(decompressedSize)));
    if (out.byteLength !== Number(decompressedSize)) throw new Error("zstd: wrong decompressed size");
    return out;
  },
};

const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const ajv = new Ajv2020({ strict: true, allErrors: false });
const textDecoder = new TextDecoder("utf-8", { fatal: true });

const channels = {};
const validators = new Map(); // channel id -> validate function, or null (undecodable)
const problems = [];
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  const key = `${ch.topic}#${id}`;
  const info = {
    topic: ch.topic,
    message_encoding: ch.messageEncoding,
    schema: schema ? schema.name : null,
    schema_encoding: schema ? schema.encoding : null,
    messages: 0,
    invalid: 0,
    first_error: null,
  };
  channels[key] = info;
  let validate = null;
  if (ch.messageEncoding === "json" && schema && schema.encoding === "jsonschema") {
    try {
      const text = textDecoder.decode(schema.data);
      validate = text.length ? ajv.compile(JSON.parse(text)) : () => true;
    } catch (e) {
      problems.push(`${key}: schema ${schema.name} does not compile: ${e.message}`);
    }
  }
  validators.set(id, validate);
  info.decodable = validate !== null;
}

let messages = 0;
for await (const msg of reader.readMessages()) {
  messages += 1;
  const ch = reader.channelsById.get(msg.channelId);
  const info = channels[`${ch.topic}#${msg.channelId}`];
  info.messages += 1;
  const validate = validators.get(msg.channelId);
  if (!validate) continue;
  let value;
  try {
    value = JSON.parse(textDecoder.decode(msg.data));
  } catch (e) {
    info.invalid += 1;
    info.first_error ??= `not JSON: ${e.message}`;
    continue;
  }
  if (!validate(value)) {
    info.invalid += 1;
    info.first_error ??= ajv.errorsText(validate.errors);
  }
}
await fh.close();

const summaryCount = reader.statistics ? Number(reader.statistics.messageCount) : null;
if (summaryCount !== null && summaryCount !== messages) {
  problems.push(`read ${messages} messages, the summary says ${summaryCount}`);
}
const undecodable = Object.entries(channels)
  .filter(([, c]) => !c.decodable || c.invalid > 0)
  .map(([k]) => k);
console.log(
  JSON.stringify({
    path,
    library: "@mcap/core",
    messages,
    summary_messages: summaryCount,
    chunks: reader.chunkIndexes.length,
    compression: [...new Set(reader.chunkIndexes.map((c) => c.compression))],
    channels,
    undecodable_channels: undecodable,
    problems,
  }),
);
