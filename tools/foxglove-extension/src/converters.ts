// Converters from harvest's protobuf messages (as Foxglove decodes them: protobufjs objects from the
// FileDescriptorSet in the MCAP file) to Foxglove's schemas, so the 3-D and Image panels draw them.
//
// harvest arrays are `harvest.core.Array {dtype, shape, data}`: raw little-endian buffers ("float32",
// "uint8", "int32", ...). A LabelledCloud is points (N,3) float32, colours (N,3) uint8, labels (N,) uint8,
// instances (N,) int32; an RgbdFrame has colour (H,W,3) uint8 RGB and depth (H,W) float32 metres; an
// ObstacleMap's cells (OccupiedCells) are centres (M,3) float64, sizes (M,) float64, labels (M,) uint8.

export type Time = { sec: number; nsec: number };

type HarvestArray = { dtype?: string; shape?: unknown[]; data?: Uint8Array };
type HarvestHeader = { stamp_ns?: unknown; stampNs?: unknown; frame_id?: string; frameId?: string };

// foxglove.NumericType
const UINT8 = 1;
const INT32 = 6;
const FLOAT32 = 7;

// The packed point layout of the converted cloud: x y z (float32), red green blue alpha (uint8),
// label (uint8) and three pad bytes, instance (int32): 24 bytes, every field aligned.
export const POINT_STRIDE = 24;
export const POINT_FIELDS = [
  { name: "x", offset: 0, type: FLOAT32 },
  { name: "y", offset: 4, type: FLOAT32 },
  { name: "z", offset: 8, type: FLOAT32 },
  { name: "red", offset: 12, type: UINT8 },
  { name: "green", offset: 13, type: UINT8 },
  { name: "blue", offset: 14, type: UINT8 },
  { name: "alpha", offset: 15, type: UINT8 },
  { name: "label", offset: 16, type: UINT8 },
  { name: "instance", offset: 20, type: INT32 },
];

/** A field by its proto name or by protobufjs's camelCase form of it. */
function field<T>(msg: Record<string, unknown>, snake: string): T | undefined {
  if (snake in msg) {
    return msg[snake] as T;
  }
  const camel = snake.replace(/_([a-zA-Z])/g, (_, c: string) => c.toUpperCase());
  return msg[camel] as T | undefined;
}

function bigNs(value: unknown): bigint {
  if (typeof value === "bigint") {
    return value;
  }
  if (typeof value === "number") {
    return BigInt(Math.round(value));
  }
  if (value != undefined) {
    return BigInt(String(value)); // protobufjs Long or a decimal string
  }
  return 0n;
}

export function stampToTime(header: HarvestHeader | undefined): Time {
  const ns = bigNs(header == undefined ? undefined : field(header as Record<string, unknown>, "stamp_ns"));
  return { sec: Number(ns / 1_000_000_000n), nsec: Number(ns % 1_000_000_000n) };
}

function frameId(header: HarvestHeader | undefined): string {
  return (header == undefined ? undefined : field<string>(header as Record<string, unknown>, "frame_id")) ?? "";
}

function bytes(array: HarvestArray | undefined, dtype: string, what: string): Uint8Array {
  if (array?.dtype !== dtype || array.data == undefined) {
    throw new Error(`harvest: ${what} must be a ${dtype} array, got ${array?.dtype ?? "nothing"}`);
  }
  return array.data;
}

function view(data: Uint8Array): DataView {
  return new DataView(data.buffer, data.byteOffset, data.byteLength);
}

/** harvest.perception.LabelledCloud → foxglove.PointCloud (colour by red/green/blue, or by label). */
export function labelledCloudToPointCloud(msg: Record<string, unknown>): Record<string, unknown> {
  const header = field<HarvestHeader>(msg, "header");
  const points = view(bytes(field(msg, "points"), "float32", "points"));
  const colours = bytes(field(msg, "colours"), "uint8", "colours");
  const labels = bytes(field(msg, "labels"), "uint8", "labels");
  const instances = view(bytes(field(msg, "instances"), "int32", "instances"));
  const n = labels.length;
  if (points.byteLength !== 12 * n || colours.length !== 3 * n || instances.byteLength !== 4 * n) {
    throw new Error(`harvest: cloud arrays disagree on the point count (${n} labels)`);
  }
  const data = new Uint8Array(POINT_STRIDE * n);
  const out = view(data);
  for (let i = 0; i < n; i++) {
    const o = POINT_STRIDE * i;
    out.setFloat32(o, points.getFloat32(12 * i, true), true);
    out.setFloat32(o + 4, points.getFloat32(12 * i + 4, true), true);
    out.setFloat32(o + 8, points.getFloat32(12 * i + 8, true), true);
    data[o + 12] = colours[3 * i]!;
    data[o + 13] = colours[3 * i + 1]!;
    data[o + 14] = colours[3 * i + 2]!;
    data[o + 15] = 255;
    data[o + 16] = labels[i]!;
    out.setInt32(o + 20, instances.getInt32(4 * i, true), true);
  }
  return {
    timestamp: stampToTime(header),
    frame_id: frameId(header),
    pose: { position: { x: 0, y: 0, z: 0 }, orientation: { x: 0, y: 0, z: 0, w: 1 } },
    point_stride: POINT_STRIDE,
    fields: POINT_FIELDS,
    data,
  };
}

/** harvest.perception.RgbdFrame → foxglove.RawImage of its colour image (rgb8), in the camera's frame. */
export function rgbdFrameToRawImage(msg: Record<string, unknown>): Record<string, unknown> {
  const header = field<HarvestHeader>(msg, "header");
  const colour = field<HarvestArray>(msg, "colour");
  const data = bytes(colour, "uint8", "colour");
  const shape = (colour?.shape ?? []).map((v) => Number(v));
  if (shape.length !== 3 || shape[2] !== 3 || data.length !== shape[0]! * shape[1]! * 3) {
    throw new Error(`harvest: colour must be an (H, W, 3) image, got shape [${shape.join(", ")}]`);
  }
  const [height, width] = shape as [number, number, number];
  return {
    timestamp: stampToTime(header),
    frame_id: frameId(header) || "camera",   // the frame of the camera pose the recorder writes
    width,
    height,
    encoding: "rgb8",
    step: 3 * width,
    data,
  };
}

// harvest.perception.Label values and the colour each class of occupied cell is drawn in (r, g, b, a).
// Stem, wire and fruit match the primitives of the recorded obstacle view (recordings/foxglove_views.py);
// leaves are soft obstacles, drawn translucent so the hard ones inside the canopy stay visible.
export const CELL_CLASSES = ["other", "fruit", "stem", "wire", "leaf"] as const;
export const CELL_COLOURS: readonly { r: number; g: number; b: number; a: number }[] = [
  { r: 0.6, g: 0.35, b: 0.85, a: 1.0 }, // other: purple
  { r: 0.9, g: 0.15, b: 0.1, a: 1.0 }, // fruit: red
  { r: 0.2, g: 0.7, b: 0.2, a: 1.0 }, // stem: green
  { r: 0.6, g: 0.6, b: 0.65, a: 1.0 }, // wire: grey
  { r: 0.75, g: 0.9, b: 0.3, a: 0.25 }, // leaf: translucent yellow-green
];
const LEAF = 4;
const IDENTITY = { x: 0, y: 0, z: 0, w: 1 };

function emptyEntity(timestamp: Time, frame_id: string, id: string): Record<string, unknown> & { cubes: unknown[] } {
  return {
    timestamp, frame_id, id, lifetime: { sec: 0, nsec: 0 }, frame_locked: false, metadata: [],
    arrows: [], cubes: [], spheres: [], cylinders: [], lines: [], triangles: [], texts: [], models: [],
  };
}

/** harvest.mapping.ObstacleMap → foxglove.SceneUpdate of its occupied cells (schema 1.1 `cells`), one cube
 * per cell at its centre and size, coloured by class. Two entities, because Foxglove draws an entity's cubes
 * as one instanced mesh and turns off depth writes for all of them when any is translucent: `cells` holds
 * the opaque classes (stem, wire, fruit, other), `cells/leaf` the translucent leaves. The primitives are
 * drawn by the recorded `<key>/foxglove` view; the cells are converted here so they are written only once. */
export function obstacleMapToSceneUpdate(msg: Record<string, unknown>): Record<string, unknown> {
  const header = field<HarvestHeader>(msg, "header");
  const timestamp = stampToTime(header);
  const frame_id = frameId(header) || "world";
  const solid = emptyEntity(timestamp, frame_id, "cells");
  const leaf = emptyEntity(timestamp, frame_id, "cells/leaf");
  const cells = field<Record<string, unknown>>(msg, "cells");
  const centresArray = cells == undefined ? undefined : field<HarvestArray>(cells, "centres");
  if (cells != undefined && (centresArray?.data?.length ?? 0) > 0) {
    const centres = view(bytes(centresArray, "float64", "cells.centres"));
    const sizes = view(bytes(field(cells, "sizes"), "float64", "cells.sizes"));
    const labels = bytes(field(cells, "labels"), "uint8", "cells.labels");
    const m = labels.length;
    if (centres.byteLength !== 24 * m || sizes.byteLength !== 8 * m) {
      throw new Error(`harvest: cell arrays disagree on the cell count (${m} labels)`);
    }
    const sizeObjects = new Map<number, { x: number; y: number; z: number }>(); // one object per leaf size
    for (let i = 0; i < m; i++) {
      const label = labels[i]!;
      const colour = CELL_COLOURS[label];
      if (colour == undefined) {
        throw new Error(`harvest: cell ${i} has an unknown label ${label}`);
      }
      const s = sizes.getFloat64(8 * i, true);
      let size = sizeObjects.get(s);
      if (size == undefined) {
        size = { x: s, y: s, z: s };
        sizeObjects.set(s, size);
      }
      const cube = {
        pose: {
          position: {
            x: centres.getFloat64(24 * i, true), y: centres.getFloat64(24 * i + 8, true),
            z: centres.getFloat64(24 * i + 16, true),
          },
          orientation: IDENTITY,
        },
        size,
        color: colour,
      };
      (label === LEAF ? leaf : solid).cubes.push(cube);
    }
  }
  return { deletions: [], entities: [solid, leaf] };
}

export const CONVERTERS = [
  { fromSchemaName: "harvest.perception.LabelledCloud", toSchemaName: "foxglove.PointCloud",
    converter: labelledCloudToPointCloud },
  { fromSchemaName: "harvest.perception.RgbdFrame", toSchemaName: "foxglove.RawImage",
    converter: rgbdFrameToRawImage },
  { fromSchemaName: "harvest.mapping.ObstacleMap", toSchemaName: "foxglove.SceneUpdate",
    converter: obstacleMapToSceneUpdate },
];
