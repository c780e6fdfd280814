// An independent check of harvest's MCAP files with the TypeScript MCAP implementation (@mcap/core, the
// reader Foxglove uses), not the Python `mcap` package the stack writes and reads with.
//
// Each file is read whole twice:
//  1. McapStreamReader over the byte stream, record by record (validateCrcs: the chunk CRCs), zstd chunks
//     decompressed with fzstd; this script checks the data-section CRC (DataEnd) and the summary CRC
//     (Footer) over the same bytes, counts every Message record and requires the Footer and trailing magic;
//  2. McapIndexedReader (summary CRC at open), every message read through the chunk indexes with
//     validateCrcs: true.
// The two readings must agree on every channel's count, and with the Statistics record when there is one.
//
// Usage: node test/mcap-check.mjs FILE...   One JSON line per file:
//   {"file", "ok", "messages", "channels": {topic: count}, "chunks", "crcs": {...}, "error"}
// Exit status 1 if any file fails, 2 on a usage error.
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { decompress } from "fzstd";
import { readFile } from "node:fs/promises";
import zlib from "node:zlib";

const MAGIC = new Uint8Array([0x89, 0x4d, 0x43, 0x41, 0x50, 0x30, 0x0d, 0x0a]); // "\x89MCAP0\r\n"
const OP_DATA_END = 0x0f;
const OP_FOOTER = 0x02;
const FOOTER_PREFIX = 1 + 8 + 8 + 8; // opcode, length, summary_start, summary_offset_start

// CRC-32 (the zlib/IEEE polynomial MCAP uses): node's zlib.crc32 where it exists (node 20.15+), else a table.
let TABLE;
function crc32(data, value = 0) {
  if (typeof zlib.crc32 === "function") return zlib.crc32(data, value);
  if (!TABLE) {
    TABLE = new Uint32Array(256);
    for (let n = 0; n < 256; n++) {
      let c = n;
      for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
      TABLE[n] = c >>> 0;
    }
  }
  let c = (value ^ 0xffffffff) >>> 0;
  for (let i = 0; i < data.length; i++) c = TABLE[(c ^ data[i]) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

const decompressHandlers = {
  zstd: (data, size) => decompress(data, new Uint8Array(Number(size))),
};

class CheckError extends Error {}

function countTopics(counts, channels) {
  const out = {};
  for (const [id, n] of counts) {
    const topic = channels.get(id)?.topic ?? `<channel ${id}>`;
    out[topic] = (out[topic] ?? 0) + n;
  }
  return Object.fromEntries(Object.entries(out).sort(([a], [b]) => (a < b ? -1 : a > b ? 1 : 0)));
}

/** Reading 1: the whole byte stream through McapStreamReader, one top-level record at a time. */
function streamRead(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  if (bytes.length < MAGIC.length || MAGIC.some((b, i) => bytes[i] !== b)) {
    throw new CheckError("no MCAP magic at the start");
  }
  const reader = new McapStreamReader({ includeChunks: true, decompressHandlers, validateCrcs: true });
  const channels = new Map();
  const counts = new Map();
  const crcs = { chunks: 0, chunks_without_crc: 0, data_section: false, summary: false };
  let messages = 0;
  let chunks = 0;
  let footer;
  let dataEnd; // offset of the DataEnd record
  const drain = () => {
    for (let record; (record = reader.nextRecord()); ) {
      switch (record.type) {
        case "Channel":
          channels.set(record.id, record);
          break;
        case "Message":
          messages += 1;
          counts.set(record.channelId, (counts.get(record.channelId) ?? 0) + 1);
          break;
        case "Chunk":
          chunks += 1;
          if (record.uncompressedCrc !== 0) crcs.chunks += 1; // checked by the reader as it is unpacked
          else crcs.chunks_without_crc += 1;
          break;
        case "Footer":
          footer = record;
          break;
      }
    }
  };
  reader.append(bytes.subarray(0, MAGIC.length));
  drain();
  let offset = MAGIC.length;
  let footerAt;
  while (footerAt === undefined) {
    if (offset + 9 > bytes.length) {
      throw new CheckError(`truncated: the file ends at byte ${bytes.length} inside the record header at ${offset}, before a Footer`);
    }
    const opcode = bytes[offset];
    const length = view.getBigUint64(offset + 1, true);
    const end = offset + 9 + Number(length);
    if (end > bytes.length) {
      throw new CheckError(`truncated: record 0x${opcode.toString(16)} at byte ${offset} needs ${length} bytes, the file ends at ${bytes.length}`);
    }
    if (opcode === OP_DATA_END) {
      if (dataEnd !== undefined) throw new CheckError(`a second DataEnd record at byte ${offset}`);
      dataEnd = offset;
      const expected = view.getUint32(offset + 9, true);
      if (expected !== 0) {
        const actual = crc32(bytes.subarray(0, offset));
        if (actual !== expected) throw new CheckError(`incorrect data section CRC ${actual} (expected ${expected})`);
        crcs.data_section = true;
      }
    }
    if (opcode === OP_FOOTER) {
      if (dataEnd === undefined) throw new CheckError(`Footer at byte ${offset} without a DataEnd record before it`);
      const expected = view.getUint32(offset + FOOTER_PREFIX, true);
      if (expected !== 0) {
        const summaryStart = dataEnd + 9 + 4;
        let actual = crc32(bytes.subarray(summaryStart, offset));
        actual = crc32(bytes.subarray(offset, offset + FOOTER_PREFIX), actual);
        if (actual !== expected) throw new CheckError(`incorrect summary CRC ${actual} (expected ${expected})`);
        crcs.summary = true;
      }
      footerAt = offset;
    }
    reader.append(bytes.subarray(offset, end));
    drain();
    offset = end;
  }
  if (bytes.length - offset < MAGIC.length) throw new CheckError("no trailing magic after the Footer");
  reader.append(bytes.subarray(offset)); // the trailing magic: the reader yields the Footer once it has it
  drain();
  if (footer === undefined || !reader.done()) {
    throw new CheckError(`the stream reader did not finish at the Footer (byte ${footerAt}) and trailing magic`);
  }
  return { messages, channels, counts, chunks, crcs };
}

/** Reading 2: every message through the summary's chunk indexes with McapIndexedReader. */
async function indexedRead(bytes) {
  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const counts = new Map();
  let messages = 0;
  for await (const message of reader.readMessages({ validateCrcs: true })) {
    messages += 1;
    counts.set(message.channelId, (counts.get(message.channelId) ?? 0) + 1);
  }
  return { messages, counts, channels: reader.channelsById, chunks: reader.chunkIndexes.length,
           statistics: reader.statistics };
}

function sameCounts(a, b) {
  return a.size === b.size && [...a].every(([k, v]) => b.get(k) === v);
}

async function check(file) {
  const result = { file, ok: false, messages: 0, channels: {}, chunks: 0, crcs: null, error: null };
  try {
    const bytes = new Uint8Array(await readFile(file));
    const stream = streamRead(bytes);
    Object.assign(result, { messages: stream.messages, channels: countTopics(stream.counts, stream.channels),
                            chunks: stream.chunks, crcs: stream.crcs });
    const indexed = await indexedRead(bytes);
    if (indexed.chunks !== stream.chunks) {
      throw new CheckError(`the summary indexes ${indexed.chunks} chunks, the stream holds ${stream.chunks}`);
    }
    if (indexed.messages !== stream.messages || !sameCounts(indexed.counts, stream.counts)) {
      throw new CheckError(`read through the index ${indexed.messages} messages ${JSON.stringify(countTopics(indexed.counts, indexed.channels))}, `
                           + `the stream holds ${stream.messages}`);
    }
    const stats = indexed.statistics;
    if (stats !== undefined) {
      if (Number(stats.messageCount) !== stream.messages || Number(stats.chunkCount) !== stream.chunks) {
        throw new CheckError(`Statistics say ${stats.messageCount} messages in ${stats.chunkCount} chunks, `
                             + `the stream holds ${stream.messages} in ${stream.chunks}`);
      }
      const statCounts = new Map([...stats.channelMessageCounts].map(([k, v]) => [k, Number(v)]));
      for (const [k, v] of [...statCounts]) if (v === 0) statCounts.delete(k);
      if (!sameCounts(statCounts, stream.counts)) throw new CheckError("Statistics per-channel counts disagree with the stream");
    }
    result.ok = true;
  } catch (error) {
    result.ok = false;
    result.error = error instanceof Error ? error.message : String(error);
  }
  return result;
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node test/mcap-check.mjs FILE.mcap...");
  process.exit(2);
}
let failed = 0;
for (const file of files) {
  const result = await check(file);
  if (!result.ok) failed += 1;
  console.log(JSON.stringify(result));
}
process.exit(failed ? 1 : 0);
