// A second MCAP reader for the test suite: @mcap/core (Foxglove's own library),
// streaming and indexed, CRCs validated, and every ros1msg schema parsed and its
// messages decoded by Foxglove's ROS 1 parser and deserializer.
//
//   node tests/js/check_mcap.mjs FILE...   -> one JSON line per file on stdout
//
// Packages (installed by .ci/run with npm, never with a lock file):
// @mcap/core @foxglove/rosmsg @foxglove/rosmsg-serialization fzstd
import { open } from "node:fs/promises";
import { readFileSync } from "node:fs";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg-serialization";
import { decompress as zstdDecompress } from "fzstd";

const decompressHandlers = {
  zstd: (data, size) => zstdDecompress(data, new Uint8Array(Number(size))),
};

function decoderFor(schema) {
  if (schema.encoding !== "ros1msg") return null;
  const text = new TextDecoder().decode(schema.data);
  const defs = parse(text, { ros2: false });
  return new MessageReader(defs);
}

function plain(v) {
  if (typeof v === "bigint") return v.toString();
  if (v && typeof v === "object" && !Array.isArray(v)) {
    const o = {};
    for (const [k, x] of Object.entries(v)) o[k] = plain(x);
    return o;
  }
  if (typeof v === "number" && !Number.isFinite(v)) return String(v);
  return v;
}

function streaming(path) {
  const reader = new McapStreamReader({ validateCrcs: true, decompressHandlers });
  reader.append(readFileSync(path));
  const schemas = new Map(), channels = new Map(), counts = {}, first = {}, last = {};
  let statistics = null, attachments = 0, metadata = 0;
  for (let rec; (rec = reader.nextRecord()); ) {
    if (rec.type === "Schema") schemas.set(rec.id, rec);
    else if (rec.type === "Channel") {
      if (!schemas.has(rec.schemaId)) throw new Error(`channel ${rec.topic} before its schema`);
      channels.set(rec.id, { ...rec, decoder: decoderFor(schemas.get(rec.schemaId)) });
    } else if (rec.type === "Message") {
      const ch = channels.get(rec.channelId);
      if (!ch) throw new Error(`message on channel ${rec.channelId} without prior channel record`);
      counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
      if (ch.decoder) {
        const m = ch.decoder.readMessage(rec.data);
        if (!(ch.topic in first)) first[ch.topic] = plain(m);
        last[ch.topic] = plain(m);
      }
    } else if (rec.type === "Statistics") statistics = rec;
    else if (rec.type === "Attachment") attachments++;
    else if (rec.type === "Metadata") metadata++;
  }
  if (!reader.done()) throw new Error("the stream reader did not reach the end magic");
  const summary = {};
  for (const [id, n] of statistics.channelMessageCounts) summary[channels.get(id).topic] = Number(n);
  const schemaNames = {};
  for (const ch of channels.values()) schemaNames[ch.topic] = schemas.get(ch.schemaId).name;
  return { counts, summary, first, last, attachments, metadata, schemaNames };
}

async function indexed(path) {
  const fh = await open(path, "r");
  const size = (await fh.stat()).size;
  const readable = {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buf = new Uint8Array(Number(length));
      await fh.read(buf, 0, Number(length), Number(offset));
      return buf;
    },
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const counts = {};
  let lastTime = -1n;
  for await (const m of reader.readMessages({ validateCrcs: true })) {
    const topic = reader.channelsById.get(m.channelId).topic;
    counts[topic] = (counts[topic] ?? 0) + 1;
    if (m.logTime < lastTime) throw new Error("indexed reader: messages out of log-time order");
    lastTime = m.logTime;
  }
  const names = [];
  for await (const a of reader.readAttachments?.() ?? []) names.push(a.name);
  await fh.close();
  return { counts, attachments: reader.attachmentIndexes.length, metadata: reader.metadataIndexes.length };
}

for (const path of process.argv.slice(2)) {
  const s = streaming(path);
  const i = await indexed(path);
  console.log(JSON.stringify({ path, streaming: s, indexed: i }));
}
