// Reads a harvest MCAP session as Foxglove does (protobufjs from each channel's FileDescriptorSet,
// toObject with defaults), runs the built extension's converters on the first labelled cloud and RGB-D
// frame, checks the results against Foxglove's PointCloud and RawImage layouts and prints a JSON summary
// for the Python test to compare with its own decode.  Usage: node test/convert.test.mjs SESSION.mcap
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";
import { open } from "node:fs/promises";
import { createRequire } from "node:module";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const require = createRequire(import.meta.url);
const extension = require("../dist/extension.js");

function fail(message) {
  console.error(`convert.test: ${message}`);
  process.exit(1);
}

const converters = new Map();
extension.activate({
  registerMessageConverter: (c) => converters.set(c.fromSchemaName, c),
  registerPanel: () => fail("the extension registers no panels"),
  registerTopicAliases: () => undefined,
});
for (const [from, to] of [["harvest.perception.LabelledCloud", "foxglove.PointCloud"],
                          ["harvest.perception.RgbdFrame", "foxglove.RawImage"]]) {
  if (converters.get(from)?.toSchemaName !== to) fail(`no converter ${from} -> ${to}`);
}

const path = process.argv[2];
if (!path) fail("usage: node test/convert.test.mjs SESSION.mcap");
const handle = await open(path, "r");
const size = (await handle.stat()).size;
const readable = {
  size: async () => BigInt(size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await handle.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, decompressedSize) => decompress(data, new Uint8Array(Number(decompressedSize))) },
});

const decoders = new Map();
function decoderFor(channel) {
  if (!decoders.has(channel.id)) {
    const schema = reader.schemasById.get(channel.schemaId);
    if (channel.messageEncoding !== "protobuf" || schema?.encoding !== "protobuf") {
      decoders.set(channel.id, undefined);
    } else {
      const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
      root.resolveAll();
      const type = root.lookupType(schema.name);
      decoders.set(channel.id, { schema: schema.name, decode: (d) => type.toObject(type.decode(d), { defaults: true }) });
    }
  }
  return decoders.get(channel.id);
}

const out = {};
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  const dec = decoderFor(channel);
  if (!dec || !converters.has(dec.schema)) continue;
  const kind = dec.schema === "harvest.perception.LabelledCloud" ? "cloud" : "image";
  if (out[kind]) continue;
  const converted = converters.get(dec.schema).converter(dec.decode(message.data));
  if (kind === "cloud") {
    const { point_stride: stride, fields, data, frame_id, timestamp, pose } = converted;
    if (!(data instanceof Uint8Array) || data.length % stride !== 0) fail("cloud data is not whole points");
    const names = fields.map((f) => f.name);
    for (const n of ["x", "y", "z", "red", "green", "blue", "alpha"]) if (!names.includes(n)) fail(`no ${n} field`);
    for (const f of fields) if (f.offset + (f.type === 1 ? 1 : 4) > stride) fail(`${f.name} beyond the stride`);
    if (pose.orientation.w !== 1 || typeof timestamp.sec !== "number") fail("pose or timestamp malformed");
    const v = new DataView(data.buffer, data.byteOffset, data.byteLength);
    const count = data.length / stride;
    let labelSum = 0;
    for (let i = 0; i < count; i++) labelSum += data[i * stride + 16];
    out.cloud = { topic: channel.topic, count, stride, frame_id, stamp: [timestamp.sec, timestamp.nsec],
                  first: [v.getFloat32(0, true), v.getFloat32(4, true), v.getFloat32(8, true)],
                  first_rgb: [data[12], data[13], data[14]], label_sum: labelSum,
                  last_instance: v.getInt32((count - 1) * stride + 20, true) };
  } else {
    const { width, height, encoding, step, data, frame_id, timestamp } = converted;
    if (encoding !== "rgb8" || step !== 3 * width || data.length !== step * height) fail("image layout wrong");
    out.image = { topic: channel.topic, width, height, frame_id, stamp: [timestamp.sec, timestamp.nsec],
                  first_rgb: [data[0], data[1], data[2]], byte_sum: data.reduce((a, b) => a + b, 0) };
  }
  if (out.cloud && out.image) break;
}
await handle.close();
if (!out.cloud || !out.image) fail(`the session has no ${out.cloud ? "RGB-D frame" : "labelled cloud"}`);
console.log(JSON.stringify(out));
