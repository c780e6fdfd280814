"""The segmenter interface: a cloud with every label OTHER in, the same points labelled out.

Contract of ``Segmenter.segment(cloud) -> LabelledCloud`` (what the pipeline, mapping and the bench rely on):
- the same points, colours, order, header, ``sensor_origin``, ``free_beam_ends`` and ``pixels``; only ``labels``
  and ``instances`` change (a segmenter may need ``pixels``, as the learned one does, and refuse a cloud
  without them with ``InvalidMessage``);
- ``labels`` are ``Label`` values: FRUIT, STEM, WIRE (hard obstacles), LEAF (soft), OTHER;
- ``instances``: one id ≥ 0 per fruit among FRUIT points and one per stem among STEM points; WIRE
  points carry the id of the stem they twist round (or -1); LEAF and OTHER points -1;
- deterministic: the same cloud gives the same output (replay compares recorded outputs bit for bit);
- never reads ground truth; an empty cloud gives an empty cloud.

A learned model drops in by implementing ``segment``. Image-based models (Mask R-CNN as in Chen 2023
§2) predict on the colour image instead: the sensor paths return a ``SensorCloud`` whose ``pixel_index``
gives each point's pixel, and ``PixelMaskSegmenter`` turns per-pixel label and instance images into a
labelled cloud that honours this contract.
"""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import numpy as np

from harvest.core.header import InvalidMessage
from harvest.perception.types import Label, LabelledCloud, SensorCloud


@runtime_checkable
class Segmenter(Protocol):
    """Assigns a Label and an instance id to every point; keeps points, colours and order unchanged."""

    def segment(self, cloud: LabelledCloud) -> LabelledCloud: ...


#: An image model: colour image (H, W, 3) uint8 → (labels (H, W) uint8 Label, instances (H, W) int32).
ImageModel = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class PixelMaskSegmenter:
    """Adapter for image-space models: labels each point of a SensorCloud from the model's pixel masks."""

    def __init__(self, model: ImageModel):
        self.model = model

    def segment_image(self, colour: np.ndarray, sensor: SensorCloud) -> LabelledCloud:
        labels_img, inst_img = self.model(colour)
        h, w = colour.shape[:2]
        for name, img, dtype in (("labels", labels_img, np.uint8), ("instances", inst_img, np.int32)):
            if not isinstance(img, np.ndarray) or img.shape != (h, w) or img.dtype != dtype:
                raise InvalidMessage("PixelMaskSegmenter", name,
                                     f"model must return ({h}, {w}) {np.dtype(dtype)}, got "
                                     f"{getattr(img, 'shape', None)} {getattr(img, 'dtype', type(img).__name__)}")
        labels = labels_img.reshape(-1)[sensor.pixel_index].copy()
        instances = inst_img.reshape(-1)[sensor.pixel_index].copy()
        soft = (labels == Label.LEAF) | (labels == Label.OTHER)
        instances[soft] = -1
        c = sensor.cloud
        return LabelledCloud(c.header, c.points, c.colours, labels, instances, c.sensor_origin, c.free_beam_ends,
                             c.pixels)


def segment_sensor_cloud(segmenter: Segmenter, sensor: SensorCloud) -> LabelledCloud:
    """``segmenter.segment`` of a sensor path's cloud, with its colour image for a segmenter that looks at the
    picture too (``needs_image``: the learned one with its image network on)."""
    if getattr(segmenter, "needs_image", False):
        return segmenter.segment(sensor.cloud, image=sensor.image)
    return segmenter.segment(sensor.cloud)
