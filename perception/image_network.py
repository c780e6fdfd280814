"""The image network: a small fully convolutional net that scores every class over the colour image, so that a
point's label can draw on the shape of what surrounds it in the picture (a green tomato is a shaded disc, a
stem a long strip), which stereo's noisy depth hides from the per-point network.

Input (``image_input``): the image at half resolution (2×2 means), each channel over its mean on the lit
pixels (exposure and white balance cancel, as the point features' ratio to the median does), less 1. Output:
class scores per 4×4 pixel cell; a point takes its pixel's cell (``ImageNetwork.at_pixels``). Layers: a 3×3
convolution at half resolution, two stride-2 ones, two dilated (2, 4), the last upsampled and joined with
the quarter-resolution features, then two 1×1 convolutions: about 57 half-resolution pixels of context (a
fruit at 0.5 m is 40–60 full-resolution pixels across). Trained by `harvest train segmenter` on the stereo
left images of its randomised renders (``harvest.experiments.train_image_network``), shipped as ONNX with a
JSON card, run by onnxruntime on one thread. Chen 2023 §2 segmented with Mask R-CNN on the image; this is a
CPU-sized fully convolutional net in its place.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.perception.learned_segmenter import ModelError, _session, read_card

#: Input cells are this many pixels square (the net's first layer runs at half the image's resolution).
INPUT_CELL_PX = 2
#: Output cells are this many pixels square (two stride-2 layers after the first).
OUTPUT_CELL_PX = 4
#: The input is padded to a multiple of this many pixels so that every stride-2 layer halves it exactly
#: (three halvings of the full resolution).
SIDE_MULTIPLE_PX = 8
#: Grey level from which a pixel is lit, and its colour counts in the channel means: the stereo path's
#: ``StereoCloudConfig.min_intensity`` (below it lies the unlit void beyond the row).
LIT_GREY = 30
#: Fewer lit pixels than this and every pixel counts in the means (a frame of void only).
MIN_LIT_PIXELS = 100
#: Card format written and read (its major part must match).
CARD_FORMAT = "1.0"
#: What the card's ``input`` must say for this code to draw the input the net was trained on.
INPUT_SPEC = {"channels": 3, "input_cell_px": INPUT_CELL_PX, "output_cell_px": OUTPUT_CELL_PX,
              "normalisation": "channel over lit mean - 1", "lit_grey": LIT_GREY}


class ImageModelError(ModelError):
    """An image network that cannot be used: missing, unreadable, or made for another input."""


def image_model_path(point_model: Path) -> Path:
    """Where the image network trained beside a point network is: ``segmenter.onnx`` → ``segmenter_image.onnx``."""
    point_model = Path(point_model)
    return point_model.with_name(point_model.stem + "_image.onnx")


def image_input(image: np.ndarray) -> np.ndarray:
    """(3, rows, columns) float32 net input of an (H, W, 3) uint8 RGB image (see the module docstring),
    padded with zeros (the reference colour) to a multiple of ``SIDE_MULTIPLE_PX``."""
    import cv2

    image = np.ascontiguousarray(image, np.uint8)
    lit = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) >= LIT_GREY      # the stereo path's own gate
    if np.count_nonzero(lit) >= MIN_LIT_PIXELS:
        ref = np.asarray(cv2.mean(image, mask=lit.view(np.uint8))[:3], np.float32)
    else:
        ref = np.asarray(cv2.mean(image)[:3], np.float32)
    h, w = image.shape[:2]
    ph, pw = -(-h // SIDE_MULTIPLE_PX) * SIDE_MULTIPLE_PX, -(-w // SIDE_MULTIPLE_PX) * SIDE_MULTIPLE_PX
    x = image.astype(np.float32)
    if (ph, pw) != (h, w):       # padded with the reference colour, which becomes 0
        x = cv2.copyMakeBorder(x, 0, ph - h, 0, pw - w, cv2.BORDER_CONSTANT, value=ref.tolist())
    # The 2x2 means (area interpolation at an exact factor of 2), then the ratio to the reference, less 1.
    x = cv2.resize(x, (pw // INPUT_CELL_PX, ph // INPUT_CELL_PX), interpolation=cv2.INTER_AREA)
    x = x / np.maximum(ref, np.float32(1.0)) - np.float32(1.0)
    return np.ascontiguousarray(x.transpose(2, 0, 1), np.float32)


def load_image_card(model_path: Path) -> dict:
    """The image network's card, checked: format major version, input, classes."""
    card, card_file = read_card(model_path, "image network", int(CARD_FORMAT.split(".")[0]), ImageModelError)
    if card.get("input") != INPUT_SPEC:
        raise ImageModelError(f"image network card {card_file}: made for input {card.get('input')}, this code "
                              f"draws {INPUT_SPEC}; retrain with `harvest train segmenter`")
    if not isinstance(card.get("classes"), list):
        raise ImageModelError(f"image network card {card_file}: malformed (no class list)")
    return card


class ImageNetwork:
    """The image network's class scores over an image, and at the pixels of a cloud's points."""

    def __init__(self, model_path: Path, threads: int = 1):
        self.card = load_image_card(model_path)
        self.classes = np.asarray(self.card["classes"], np.uint8)
        self._session = _session(Path(model_path), threads)
        self._input = self._session.get_inputs()[0].name
        self._output = self._session.get_outputs()[0].name

    def scores(self, image: np.ndarray) -> np.ndarray:
        """(classes, rows, columns) float32 softmax scores per ``OUTPUT_CELL_PX`` cell of ``image``."""
        logits = self._session.run([self._output], {self._input: image_input(image)[None]})[0][0]
        logits = logits - logits.max(axis=0, keepdims=True)
        e = np.exp(logits)
        return e / e.sum(axis=0, keepdims=True)

    @staticmethod
    def at_pixels(scores: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(N, classes) float64 scores of the cells of ``pixels`` (N, 2) (column u, row v)."""
        px = np.asarray(pixels, np.int64)
        return scores[:, px[:, 1] // OUTPUT_CELL_PX, px[:, 0] // OUTPUT_CELL_PX].T.astype(np.float64)
