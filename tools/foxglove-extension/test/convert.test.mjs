// Reads a harvest MCAP session as Foxglove does (protobufjs from each channel's FileDescriptorSet,
// toObject with defaults), runs the built extension's converters on the first labelled cloud and RGB-D
// frame and on the last obstacle map, checks the results against Foxglove's PointCloud, RawImage and
// SceneUpdate layouts and prints a JSON summary for the Python test to compare with its own decode; then
// times the map converter on a synthetic map of many cells.  Usage: node test/convert.test.mjs SESSION.mcap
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
const KINDS = new Map([["harvest.perception.LabelledCloud", "cloud"], ["harvest.perception.RgbdFrame", "image"],
                       ["harvest.mapping.ObstacleMap", "map"]]);
for (const [from, to] of [["harvest.perception.LabelledCloud", "foxglove.PointCloud"],
                          ["harvest.perception.RgbdFrame", "foxglove.RawImage"],
                          ["harvest.mapping.ObstacleMap", "foxglove.SceneUpdate"]]) {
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

// The class of a converted cell, from its colour: the palette of src/converters.ts (CELL_COLOURS), by
// harvest.perception.Label value; leaves alone are translucent.
const PALETTE = ["other", "fruit", "stem", "wire", "leaf"];
const COLOURS = [[0.6, 0.35, 0.85, 1], [0.9, 0.15, 0.1, 1], [0.2, 0.7, 0.2, 1], [0.6, 0.6, 0.65, 1], [0.75, 0.9, 0.3, 0.25]];
const paletteKey = (c) => [c.r, c.g, c.b, c.a].join(",");
const paletteClass = new Map(COLOURS.map(([r, g, b, a], i) => [paletteKey({ r, g, b, a }), PALETTE[i]]));

/** Checks a converted SceneUpdate of cells and summarises it: per entity its cube count and first cube. */
function summariseCells(converted) {
  const { deletions, entities } = converted;
  if (!Array.isArray(deletions) || !Array.isArray(entities)) fail("SceneUpdate needs deletions and entities");
  const ids = entities.map((e) => e.id);
  if (ids.join() !== "cells,cells/leaf") fail(`cell entities are ${ids.join()}`);
  const classes = Object.fromEntries(PALETTE.map((c) => [c, 0]));
  const summary = { entities: {}, classes, size_sum: 0, position_sum: [0, 0, 0] };
  for (const e of entities) {
    for (const k of ["arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models", "metadata"]) {
      if (!Array.isArray(e[k])) fail(`entity ${e.id} has no ${k} list`);
    }
    if (typeof e.timestamp?.sec !== "number" || e.lifetime?.sec !== 0 || typeof e.frame_id !== "string") {
      fail(`entity ${e.id}: timestamp, lifetime or frame malformed`);
    }
    let transparent = false;
    for (const cube of e.cubes) {
      const { position: p, orientation: q } = cube.pose;
      if (q.x !== 0 || q.y !== 0 || q.z !== 0 || q.w !== 1) fail("a cell cube is rotated");
      if (!(cube.size.x > 0) || cube.size.x !== cube.size.y || cube.size.y !== cube.size.z) fail("a cell is not a cube");
      const cls = paletteClass.get(paletteKey(cube.color));
      if (cls === undefined) fail(`a cell has a colour outside the palette: ${paletteKey(cube.color)}`);
      if ((cls === "leaf") !== (e.id === "cells/leaf")) fail(`a ${cls} cell in entity ${e.id}`);
      transparent ||= cube.color.a < 1;
      classes[cls] += 1;
      summary.size_sum += cube.size.x;
      summary.position_sum[0] += p.x; summary.position_sum[1] += p.y; summary.position_sum[2] += p.z;
    }
    if (transparent !== (e.id === "cells/leaf") && e.cubes.length > 0) fail(`entity ${e.id} mixes opacity`);
    const first = e.cubes[0];
    summary.entities[e.id] = {
      count: e.cubes.length, frame_id: e.frame_id, stamp: [e.timestamp.sec, e.timestamp.nsec],
      first: first ? [first.pose.position.x, first.pose.position.y, first.pose.position.z] : null,
      first_size: first ? first.size.x : null, first_class: first ? paletteClass.get(paletteKey(first.color)) : null,
    };
  }
  summary.count = entities.reduce((n, e) => n + e.cubes.length, 0);
  return summary;
}

const out = {};
let lastMap;
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  const dec = decoderFor(channel);
  if (!dec || !converters.has(dec.schema)) continue;
  const kind = KINDS.get(dec.schema);
  if (kind === "map") {
    lastMap = { topic: channel.topic, decoded: dec.decode(message.data) };
    continue;
  }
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
}
await handle.close();
if (!out.cloud || !out.image) fail(`the session has no ${out.cloud ? "RGB-D frame" : "labelled cloud"}`);
if (!lastMap) fail("the session has no obstacle map");
const mapConverter = converters.get("harvest.mapping.ObstacleMap").converter;
out.map = { topic: lastMap.topic, ...summariseCells(mapConverter(lastMap.decoded)) };

// A synthetic map of many cells (the last map's fields, its cells replaced): how long Foxglove's converter
// takes per message at the sizes a full row reaches.
const M = 100_000;
const centres = new Float64Array(3 * M), sizes = new Float64Array(M).fill(0.01), labels = new Uint8Array(M);
for (let i = 0; i < M; i++) {
  centres[3 * i] = (i % 100) * 0.01; centres[3 * i + 1] = (Math.floor(i / 100) % 100) * 0.01;
  centres[3 * i + 2] = Math.floor(i / 10_000) * 0.01; labels[i] = i % 5;
}
const arr = (dtype, shape, typed) => ({ dtype, shape, data: new Uint8Array(typed.buffer) });
const synthetic = { ...lastMap.decoded, cells: { ...lastMap.decoded.cells, centres: arr("float64", [M, 3], centres),
                    sizes: arr("float64", [M], sizes), labels: arr("uint8", [M], labels) } };
const t0 = performance.now();
const converted = mapConverter(synthetic);
const ms = performance.now() - t0;
const big = summariseCells(converted);
out.synthetic = { cells: M, converted: big.count, ms: Math.round(ms), classes: big.classes };
console.log(JSON.stringify(out));
