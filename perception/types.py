"""Messages at the perception boundary: camera models and frames in, labelled clouds out.

All poses are 4×4 float64 homogeneous transforms named ``a_T_b`` (maps points in frame b to frame a);
lengths in metres, stamps in integer nanoseconds.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from harvest.core.header import (
    Header,
    InvalidMessage,
    check_array,
    check_finite_scalar,
    check_pose,
    check_same_length,
    check_type,
)

__all__ = [
    "Header", "InvalidMessage", "Label", "CameraModel", "RgbdFrame", "StereoFrame", "LabelledCloud",
    "SensorCloud", "CaptureRequest", "CaptureReply",
]


class Label(IntEnum):
    """Per-point class. Hard obstacles (Bac 2015 §2.2.1): FRUIT, STEM, WIRE; soft: LEAF; OTHER: the rest."""

    OTHER = 0
    FRUIT = 1
    STEM = 2
    WIRE = 3
    LEAF = 4


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Pinhole intrinsics (pixels) and the camera pose ``world_T_camera`` (optical frame: z forward, x right, y down)."""

    header: Header
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_T_camera: np.ndarray  # (4, 4) float64

    def __post_init__(self):
        check_type(self, "header", Header)
        for f in ("width", "height"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise InvalidMessage("CameraModel", f, f"must be a positive integer, got {v!r}")
            object.__setattr__(self, f, int(v))
        for f in ("fx", "fy"):
            check_finite_scalar(self, f, positive=True)
        for f in ("cx", "cy"):
            check_finite_scalar(self, f)
        check_pose(self, "world_T_camera")

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True)
class RgbdFrame:
    """One registered colour + depth image. ``depth`` in metres, 0 where the sensor gave no return."""

    header: Header
    camera: CameraModel
    colour: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray   # (H, W) float32 m, 0 = no return

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "camera", CameraModel)
        h, w = self.camera.height, self.camera.width
        check_array(self, "colour", np.uint8, (h, w, 3))
        depth = check_array(self, "depth", np.float32, (h, w))
        if np.any(depth < 0):
            raise InvalidMessage("RgbdFrame", "depth", f"{int(np.count_nonzero(depth < 0))} negative depths")


@dataclass(frozen=True, slots=True)
class StereoFrame:
    """A synchronised stereo pair; each camera carries its pose, so the extrinsic from the left to the right
    camera is ``right_camera.world_T_camera⁻¹ · left_camera.world_T_camera``."""

    header: Header
    left_camera: CameraModel
    right_camera: CameraModel
    left: np.ndarray   # (H, W, 3) uint8 RGB
    right: np.ndarray  # (H, W, 3) uint8 RGB

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "left_camera", CameraModel)
        check_type(self, "right_camera", CameraModel)
        lc, rc = self.left_camera, self.right_camera
        if (lc.width, lc.height) != (rc.width, rc.height):
            raise InvalidMessage("StereoFrame", "right_camera",
                                 f"size {rc.width}×{rc.height} differs from left {lc.width}×{lc.height}")
        check_array(self, "left", np.uint8, (lc.height, lc.width, 3))
        check_array(self, "right", np.uint8, (rc.height, rc.width, 3))


@dataclass(frozen=True, slots=True)
class LabelledCloud:
    """Segmented points in ``header.frame_id`` with the sensor origin they were seen from (for ray insertion).

    ``free_beam_ends``: where beams that returned nothing stop being trusted as free (the sensor saw
    nothing nearer, see ``RgbdCloudConfig.no_return_free_m``); mapping clears space from the origin to
    each and marks nothing occupied. Empty when the sensor path gives none (schema 1.1).

    ``pixels``: each point's pixel (column u, row v) in the image it came from (the rectified left image for
    stereo),
    for features over its image neighbourhood, which depth errors do not mix (the learned segmenter's); empty
    when not known, for a cloud not made from an image or recorded before schema 1.2.
    """

    SCHEMA_VERSION = (1, 2)

    header: Header
    points: np.ndarray         # (N, 3) float32 m
    colours: np.ndarray        # (N, 3) uint8 RGB
    labels: np.ndarray         # (N,) uint8, values of Label
    instances: np.ndarray      # (N,) int32, -1 = no instance
    sensor_origin: np.ndarray  # (3,) float64 m, in header.frame_id
    free_beam_ends: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))  # (K, 3) float32 m
    pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.uint16))  # (N, 2) uint16 u, v, or (0, 2)

    def __post_init__(self):
        check_type(self, "header", Header)
        check_array(self, "points", np.float32, (None, 3))
        check_array(self, "colours", np.uint8, (None, 3))
        labels = check_array(self, "labels", np.uint8, (None,))
        instances = check_array(self, "instances", np.int32, (None,))
        check_array(self, "sensor_origin", np.float64, (3,))
        check_array(self, "free_beam_ends", np.float32, (None, 3))
        check_same_length(self, "points", "colours", "labels", "instances")
        pixels = check_array(self, "pixels", np.uint16, (None, 2))
        if len(pixels) and len(pixels) != len(self.points):
            raise InvalidMessage("LabelledCloud", "pixels", f"{len(pixels)} rows for {len(self.points)} points "
                                 f"(one per point, or none when not known)")
        if labels.size and labels.max() > max(Label):
            raise InvalidMessage("LabelledCloud", "labels", f"value {int(labels.max())} is not a Label")
        if instances.size and instances.min() < -1:
            raise InvalidMessage("LabelledCloud", "instances", f"value {int(instances.min())} < -1")

    def __len__(self) -> int:
        return len(self.points)

    def select(self, mask: np.ndarray) -> "LabelledCloud":
        """The sub-cloud where ``mask`` holds."""
        return LabelledCloud(self.header, self.points[mask], self.colours[mask], self.labels[mask],
                             self.instances[mask], self.sensor_origin, self.free_beam_ends,
                             self.pixels[mask] if len(self.pixels) else self.pixels)

    @property
    def has_pixels(self) -> bool:
        """Whether each point's pixel is known (``pixels`` has a row per point; a cloud of 0 points has)."""
        return len(self.pixels) == len(self.points)


@dataclass(frozen=True, slots=True)
class SensorCloud:
    """A sensor path's output: the (unsegmented) cloud, the image pixel of every point, and a reason.

    ``pixel_index`` is the flat row-major index (v·W + u) into the colour image (the left image for
    stereo) of each point, ascending; ``reason`` is "" for a normal frame and says why otherwise (an
    empty cloud is a valid result, e.g. "no valid depth in 307200 pixels"). ``image``: that colour image
    (the rectified left image for stereo), for a segmenter that looks at the picture too
    (``LearnedSegmenter.segment(cloud, image)``), or None.
    """

    cloud: LabelledCloud
    pixel_index: np.ndarray   # (N,) int64
    reason: str = ""
    image: np.ndarray | None = None    # (H, W, 3) uint8 RGB

    def __post_init__(self):
        check_type(self, "cloud", LabelledCloud)
        idx = check_array(self, "pixel_index", np.int64, (len(self.cloud),))
        if idx.size > 1 and np.any(np.diff(idx) <= 0):
            raise InvalidMessage("SensorCloud", "pixel_index", "must be strictly ascending (row-major order)")
        check_type(self, "reason", str)
        if self.image is not None:
            img = check_array(self, "image", np.uint8, (None, None, 3))
            if idx.size and idx[-1] >= img.shape[0] * img.shape[1]:
                raise InvalidMessage("SensorCloud", "image", f"{img.shape[1]}x{img.shape[0]} px has no pixel "
                                     f"{int(idx[-1])}")


@dataclass(frozen=True, slots=True)
class CaptureRequest:
    """Ask a triggered camera for one frame, taken where the commander expects the camera to stand
    (``camera_x``, world x in m); a camera that stands elsewhere refuses (CaptureReply.ok False)."""

    header: Header
    camera_x: float

    def __post_init__(self):
        check_type(self, "header", Header)
        check_finite_scalar(self, "camera_x")


#: Frames one capture request may give (one per camera of a rig): a bound a decoded reply must respect.
MAX_RIG_FRAMES = 16


@dataclass(frozen=True, slots=True)
class CaptureReply:
    """A triggered camera's answer: the stamp of the frame it published (on the frame key), or why not.

    A camera rig publishes one frame per camera for one request: ``frames`` of them, stamped
    ``frame_stamp_ns - frames + 1`` .. ``frame_stamp_ns`` (schema 1.1; a 1.0 reply reads as 0: one frame).
    """

    SCHEMA_VERSION = (1, 1)

    header: Header
    ok: bool
    frame_stamp_ns: int       # the (last) published frame's header stamp; 0 when not ok
    camera_x: float           # where the frame was taken (world x, m)
    reason: str
    frames: int = 1           # frames published for this request (0 read from a 1.0 reply: one)

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "ok", bool)
        v = self.frame_stamp_ns
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < 2**63:
            raise InvalidMessage("CaptureReply", "frame_stamp_ns", f"must be an integer in [0, 2**63), got {v!r}")
        object.__setattr__(self, "frame_stamp_ns", int(v))
        check_finite_scalar(self, "camera_x")
        check_type(self, "reason", str)
        n = self.frames
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= MAX_RIG_FRAMES:
            raise InvalidMessage("CaptureReply", "frames", f"must be an integer in [0, {MAX_RIG_FRAMES}], got {n!r}")
        object.__setattr__(self, "frames", int(n))
