// Decode every message of MCAP files with the TypeScript libraries Foxglove and Lichtblick use:
// @mcap/core's indexed reader (chunk CRCs, indexes), @mcap/support's zstd/lz4 handlers,
// @foxglove/rosmsg + @foxglove/rosmsg2-serialization for ros2msg/cdr, protobufjs (through
// @mcap/support's descriptor loader) for protobuf, JSON.parse for json.
//
// usage: node decode_mcap.mjs FILE.mcap [...]   -> one JSON object on stdout, keyed by file
//        node decode_mcap.mjs --stream FILE [...] -> per topic, the messages McapStreamReader
//          reads from the start of a file without using its index or summary (a file cut off
//          by a kill: the messages of its complete chunks)
//
// Per topic it reports the message count, decode errors, the sum of log times, and per field
// path ("a.b[]" for arrays) the number of numeric values, the sum of their float64 bit patterns
// mod 2^64 (an exact, order-independent checksum) and the distinct string values. The Python
// side (tests/adapters/sinks/test_mcap_js_readers.py) computes the same from the Python readers.
import { open, readFile } from "node:fs/promises";

import { parse as parseMessageDefinition } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";

class FileReadable {
  constructor(handle, size) {
    this.handle = handle;
    this.bytes = size;
  }
  async size() {
    return BigInt(this.bytes);
  }
  async read(offset, length) {
    const buf = new Uint8Array(Number(length));
    const { bytesRead } = await this.handle.read(buf, 0, Number(length), Number(offset));
    if (bytesRead !== Number(length)) throw new Error(`short read at ${offset}`);
    return buf;
  }
}

const TWO32 = 4294967296;
const scratch = new DataView(new ArrayBuffer(8));

function addNumber(acc, path, x) {
  let f = acc.fields[path];
  if (f === undefined) f = acc.fields[path] = { n: 0, lo: 0, hi: 0, sum: 0 };
  if (Number.isNaN(x)) x = NaN; // one canonical NaN on both sides
  scratch.setFloat64(0, x, true);
  f.lo += scratch.getUint32(0, true);
  if (f.lo >= TWO32) {
    f.lo -= TWO32;
    f.hi += 1;
  }
  f.hi = (f.hi + scratch.getUint32(4, true)) % TWO32;
  f.n += 1;
  f.sum += x;
}

function walk(v, path, acc) {
  if (v === null || v === undefined) return;
  switch (typeof v) {
    case "number":
      return addNumber(acc, path, v);
    case "bigint":
      return addNumber(acc, path, Number(v));
    case "boolean":
      return addNumber(acc, path, v ? 1 : 0);
    case "string": {
      const s = (acc.strings[path] ??= new Set());
      s.add(v);
      return;
    }
    case "object":
      if (ArrayBuffer.isView(v) || Array.isArray(v)) {
        for (const x of v) walk(x, `${path}[]`, acc);
        return;
      }
      for (const [k, x] of Object.entries(v)) walk(x, path ? `${path}.${k}` : k, acc);
      return;
    default:
      throw new Error(`unexpected ${typeof v} at ${path}`);
  }
}

function deserializerFor(channel, schema) {
  if (channel.messageEncoding === "cdr") {
    if (schema?.encoding !== "ros2msg") throw new Error(`cdr channel with schema encoding ${schema?.encoding}`);
    const text = new TextDecoder().decode(schema.data);
    const reader = new MessageReader(parseMessageDefinition(text, { ros2: true }));
    return (data) => {
      const msg = reader.readMessage(data);
      if (reader.lastReadHadTrailingBytes()) throw new Error("trailing bytes after the CDR message");
      return msg;
    };
  }
  if (channel.messageEncoding === "protobuf") {
    if (schema?.encoding !== "protobuf") throw new Error(`protobuf channel with schema encoding ${schema?.encoding}`);
    const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
    return (data) => type.toObject(type.decode(data), { longs: Number, enums: Number, defaults: true });
  }
  if (channel.messageEncoding === "json") {
    const decoder = new TextDecoder("utf-8", { fatal: true });
    return (data) => JSON.parse(decoder.decode(data));
  }
  throw new Error(`unsupported message encoding ${channel.messageEncoding}`);
}

async function decodeFile(path) {
  const handle = await open(path, "r");
  try {
    const { size } = await handle.stat();
    const reader = await McapIndexedReader.Initialize({
      readable: new FileReadable(handle, size),
      decompressHandlers: await loadDecompressHandlers(),
    });
    const topics = {};
    const decoders = new Map();
    for (const [id, channel] of reader.channelsById) {
      const schema = reader.schemasById.get(channel.schemaId);
      const acc = {
        schema: schema?.name ?? "",
        schema_encoding: schema?.encoding ?? "",
        message_encoding: channel.messageEncoding,
        count: 0,
        errors: 0,
        first_error: null,
        log_time_sum: 0n,
        fields: {},
        strings: {},
      };
      topics[channel.topic] = acc;
      try {
        decoders.set(id, deserializerFor(channel, schema));
      } catch (err) {
        acc.first_error = `schema: ${err.message}`;
        decoders.set(id, null);
      }
    }
    for await (const message of reader.readMessages()) {
      const channel = reader.channelsById.get(message.channelId);
      const acc = topics[channel.topic];
      acc.count += 1;
      acc.log_time_sum += message.logTime;
      const decode = decoders.get(message.channelId);
      if (decode === null) {
        acc.errors += 1;
        continue;
      }
      try {
        walk(decode(message.data), "", acc);
      } catch (err) {
        acc.errors += 1;
        acc.first_error ??= err.message;
      }
    }
    for (const acc of Object.values(topics)) {
      acc.log_time_sum = acc.log_time_sum.toString();
      for (const f of Object.values(acc.fields)) {
        f.bits = ((BigInt(f.hi) << 32n) + BigInt(f.lo)).toString(16);
        delete f.lo;
        delete f.hi;
      }
      for (const [k, s] of Object.entries(acc.strings)) acc.strings[k] = [...s].sort();
    }
    const metadata = [];
    for (const index of reader.metadataIndexes) {
      metadata.push(index.name);
    }
    return {
      profile: reader.header.profile,
      library: reader.header.library,
      message_count: Number(reader.statistics?.messageCount ?? -1n),
      chunks: reader.chunkIndexes.length,
      metadata,
      topics,
    };
  } finally {
    await handle.close();
  }
}

async function streamFile(path) {
  const reader = new McapStreamReader({ decompressHandlers: await loadDecompressHandlers(), validateCrcs: true });
  reader.append(await readFile(path));
  const channels = new Map();
  const topics = {};
  let messages = 0;
  let error = null;
  try {
    for (let rec = reader.nextRecord(); rec !== undefined; rec = reader.nextRecord()) {
      if (rec.type === "Channel") {
        channels.set(rec.id, rec.topic);
        topics[rec.topic] ??= 0;
      } else if (rec.type === "Message") {
        topics[channels.get(rec.channelId)] += 1;
        messages += 1;
      }
    }
  } catch (err) {
    error = err.message;
  }
  return { messages, topics, done: reader.done(), error };
}

const args = process.argv.slice(2);
const stream = args[0] === "--stream";
const out = {};
for (const path of stream ? args.slice(1) : args) {
  try {
    out[path] = stream ? await streamFile(path) : await decodeFile(path);
  } catch (err) {
    out[path] = { open_error: err.message };
  }
}
process.stdout.write(JSON.stringify(out));
