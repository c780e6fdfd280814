"""Train the image network (``perception.image_network``) on rendered images and their truth labels (JAX,
optax), and export it to ONNX with its card.

Called by `harvest train segmenter` on the stereo left images of the same randomised renders the point
network learns from. Each image's truth is taken at the centre pixel of every 4×4 output cell. The loss is
the cross-entropy weighted by the inverse square root of each class's share of the cells (the void beyond
the row is nine cells in ten; wires one in 250), Adam with a cosine-decayed learning rate, images mirrored
left-right at random. A tenth of the images are held out for the card's per-class IoU.

Reproducible: the network and the batches draw from ``seed``; XLA's CPU kernels give the same numbers for
the same inputs, so the same seed and library versions give the same model (the suite checks it).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

#: Classes the net scores, in output order: ``Label`` values 0..4.
CLASSES = 5


@dataclass(frozen=True, slots=True)
class ImageTrainConfig:
    """What the shipped image network was trained with (the defaults)."""

    seed: int = 1
    width: int = 16              # channels of the first layer (the deeper ones have twice as many)
    epochs: int = 30
    batch_size: int = 8
    learning_rate: float = 0.003
    holdout_fraction: float = 0.1


def layers(width: int) -> list[tuple[str, int, int, int, int, int]]:
    """(name, in channels, out channels, kernel, stride, dilation) of each convolution, in order."""
    c = width
    return [("c1", 3, c, 3, 1, 1), ("c2", c, 2 * c, 3, 2, 1), ("c3", 2 * c, 2 * c, 3, 2, 1),
            ("c4", 2 * c, 2 * c, 3, 1, 2), ("c5", 2 * c, 2 * c, 3, 1, 4), ("d1", 4 * c, 2 * c, 1, 1, 1),
            ("head", 2 * c, CLASSES, 1, 1, 1)]


def cell_labels(labels: np.ndarray) -> np.ndarray:
    """(H/4, W/4) truth of each output cell: the label at its centre pixel."""
    from harvest.perception.image_network import OUTPUT_CELL_PX

    half = OUTPUT_CELL_PX // 2
    return np.ascontiguousarray(labels[half::OUTPUT_CELL_PX, half::OUTPUT_CELL_PX])


def _forward(params, x, width):
    import jax
    import jax.numpy as jnp

    spec = {name: (s, d) for name, _, _, _, s, d in layers(width)}

    def conv(h, name):
        p = params[name]
        k = p["w"].shape[-1]
        s, d = spec[name]
        pad = d * (k // 2)
        y = jax.lax.conv_general_dilated(h, p["w"], (s, s), [(pad, pad), (pad, pad)], rhs_dilation=(d, d),
                                         dimension_numbers=("NCHW", "OIHW", "NCHW"))
        return y + p["b"][None, :, None, None]

    relu = jax.nn.relu
    h1 = relu(conv(x, "c1"))
    h2 = relu(conv(h1, "c2"))
    h5 = relu(conv(relu(conv(relu(conv(h2, "c3")), "c4")), "c5"))
    up = jnp.repeat(jnp.repeat(h5, 2, axis=2), 2, axis=3)
    return conv(relu(conv(jnp.concatenate([up, h2], axis=1), "d1")), "head")


def train_image_network(images: list[np.ndarray], labels: list[np.ndarray], cfg: ImageTrainConfig, out: Path,
                        progress=None) -> dict:
    """Train on ``images`` ((H, W, 3) uint8) with truth ``labels`` ((H, W) Label values), write ``out`` (.onnx)
    and its card (.json); returns the card. ``progress(epoch, epochs)`` after each epoch."""
    import jax
    import jax.numpy as jnp
    import optax

    from harvest.perception.image_network import CARD_FORMAT, INPUT_SPEC, image_input

    t0 = time.perf_counter()
    x_all = np.stack([image_input(im) for im in images])
    y_all = np.stack([cell_labels(lab) for lab in labels]).astype(np.int32)
    if x_all.shape[2:] != (y_all.shape[1] * 2, y_all.shape[2] * 2):
        raise ValueError(f"images of {x_all.shape[2] * 2}x{x_all.shape[3] * 2} px and labels of "
                         f"{labels[0].shape} do not match")
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(len(x_all))
    n_held = int(round(cfg.holdout_fraction * len(order))) if len(order) > 1 else 0
    held, train = order[:n_held], order[n_held:]
    freq = np.bincount(y_all[train].ravel(), minlength=CLASSES).astype(np.float64)
    weights = np.sqrt(freq.sum() / np.maximum(freq, 1.0))
    weights = jnp.asarray(weights / weights.mean(), jnp.float32)
    key = jax.random.PRNGKey(cfg.seed)
    params = {}
    for name, cin, cout, k, _, _ in layers(cfg.width):
        key, sub = jax.random.split(key)
        params[name] = {"w": jax.random.normal(sub, (cout, cin, k, k), jnp.float32) * np.sqrt(2.0 / (cin * k * k)),
                        "b": jnp.zeros(cout, jnp.float32)}
    steps = max(1, cfg.epochs * -(-len(train) // cfg.batch_size))
    optimiser = optax.adam(optax.cosine_decay_schedule(cfg.learning_rate, steps))
    state = optimiser.init(params)

    def loss(p, x, y):
        logp = jax.nn.log_softmax(_forward(p, x, cfg.width), axis=1)
        w = weights[y]
        return -(jnp.sum(logp * jax.nn.one_hot(y, CLASSES, axis=1), axis=1) * w).sum() / w.sum()

    @jax.jit
    def step(p, s, x, y):
        value, grads = jax.value_and_grad(loss)(p, x, y)
        updates, s = optimiser.update(grads, s, p)
        return optax.apply_updates(p, updates), s, value

    for epoch in range(cfg.epochs):
        perm = rng.permutation(train)
        for b in range(0, len(perm), cfg.batch_size):
            idx = perm[b:b + cfg.batch_size]
            flip = rng.random(len(idx)) < 0.5
            x = np.where(flip[:, None, None, None], x_all[idx][..., ::-1], x_all[idx])
            y = np.where(flip[:, None, None], y_all[idx][..., ::-1], y_all[idx])
            params, state, _ = step(params, state, jnp.asarray(x), jnp.asarray(y))
        if progress:
            progress(epoch + 1, cfg.epochs)
    fit_s = time.perf_counter() - t0
    iou = {}
    if len(held):
        predict = jax.jit(lambda p, x: jnp.argmax(_forward(p, x, cfg.width), axis=1))
        pred = np.concatenate([np.asarray(predict(params, jnp.asarray(x_all[i:i + 1]))) for i in held])
        truth = y_all[held]
        for c in range(CLASSES):
            union = np.count_nonzero((pred == c) | (truth == c))
            if union:
                iou[str(c)] = float(np.count_nonzero((pred == c) & (truth == c)) / union)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(export_onnx(params, cfg.width))
    card = {"format_version": CARD_FORMAT, "model": out.name, "classes": list(range(CLASSES)), "input": INPUT_SPEC,
            "train": {**asdict(cfg), "images": len(images), "heldout_images": int(len(held)),
                      "heldout_cell_iou": iou, "train_s": round(fit_s, 1)}}
    out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    return card


def export_onnx(params: dict, width: int) -> bytes:
    """The trained net as an ONNX graph (opset 17): the layers of ``layers``, ReLUs, a nearest ×2 Resize and a
    Concat, input ``image`` (1, 3, rows, columns), output ``logits`` (1, 5, rows/2, columns/2)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    spec = {name: (k, s, d) for name, _, _, k, s, d in layers(width)}
    nodes, weights = [], []
    for name in spec:
        weights.append(numpy_helper.from_array(np.asarray(params[name]["w"], np.float32), name + "_w"))
        weights.append(numpy_helper.from_array(np.asarray(params[name]["b"], np.float32), name + "_b"))

    def conv(name, x, y, relu=True):
        k, s, d = spec[name]
        pad = d * (k // 2)
        nodes.append(helper.make_node("Conv", [x, name + "_w", name + "_b"], [y + "_linear" if relu else y],
                                      kernel_shape=[k, k], strides=[s, s], dilations=[d, d], pads=[pad] * 4))
        if relu:
            nodes.append(helper.make_node("Relu", [y + "_linear"], [y]))

    conv("c1", "image", "h1")
    conv("c2", "h1", "h2")
    conv("c3", "h2", "h3")
    conv("c4", "h3", "h4")
    conv("c5", "h4", "h5")
    weights.append(numpy_helper.from_array(np.array([1, 1, 2, 2], np.float32), "up_scales"))
    nodes.append(helper.make_node("Resize", ["h5", "", "up_scales"], ["up"], mode="nearest"))
    nodes.append(helper.make_node("Concat", ["up", "h2"], ["joined"], axis=1))
    conv("d1", "joined", "d1")
    conv("head", "d1", "logits", relu=False)
    graph = helper.make_graph(
        nodes, "harvest-image-network",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "rows", "columns"])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, CLASSES, "cell_rows", "cell_columns"])],
        weights)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="harvest")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model.SerializeToString()
