// Converters from harvest's protobuf messages (as Foxglove decodes them: protobufjs objects from the
// FileDescriptorSet in the MCAP file) to Foxglove's schemas, so the 3-D and Image panels draw them.
//
// harvest arrays are `harvest.core.Array {dtype, shape, data}`: raw little-endian buffers ("float32",
// "uint8", "int32", ...). A LabelledCloud is points (N,3) float32, colours (N,3) uint8, labels (N,) uint8,
// instances (N,) int32; an RgbdFrame has colour (H,W,3) uint8 RGB and depth (H,W) float32 metres.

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

export const CONVERTERS = [
  { fromSchemaName: "harvest.perception.LabelledCloud", toSchemaName: "foxglove.PointCloud",
    converter: labelledCloudToPointCloud },
  { fromSchemaName: "harvest.perception.RgbdFrame", toSchemaName: "foxglove.RawImage",
    converter: rgbdFrameToRawImage },
];
