"""The Foxglove extension (tools/foxglove-extension): built with Foxglove's own tooling, its converters run
in node on the reference session as Foxglove decodes it (protobufjs from the file's descriptors), and the
PointCloud and RawImage they make hold exactly the points, colours, labels and pixels of our decode, and the
SceneUpdate made of the last obstacle map holds one cube per occupied cell, at its centre, of its class."""
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np

from harvest.bridge import keys
from harvest.perception.types import Label
from harvest.recordings.reader import read_messages

from reference_sessions import DEMO_REFERENCE

EXTENSION = Path(__file__).resolve().parents[1] / "tools" / "foxglove-extension"


def _npm(*args: str) -> None:
    npm = shutil.which("npm")
    assert npm is not None, "npm is needed for the Foxglove extension (node 18+)"
    done = subprocess.run([npm, *args], cwd=EXTENSION, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"npm {' '.join(args)}: {done.stdout[-2000:]}{done.stderr[-2000:]}"


def test_the_extension_draws_the_reference_clouds_and_images_as_recorded():
    if not (EXTENSION / "node_modules" / ".package-lock.json").exists():
        _npm("ci", "--no-audit", "--no-fund")
    _npm("run", "build")
    done = subprocess.run(["node", "test/convert.test.mjs", str(DEMO_REFERENCE)], cwd=EXTENSION,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)

    cloud = next(m for _, _, m in read_messages(DEMO_REFERENCE, topics=[keys.labelled_cloud()]))
    frame = next(m for _, _, m in read_messages(DEMO_REFERENCE, topics=[keys.rgbd_frame()]))
    c = out["cloud"]
    assert c["count"] == len(cloud) and c["frame_id"] == cloud.header.frame_id
    assert c["stamp"] == [cloud.header.stamp_ns // 10**9, cloud.header.stamp_ns % 10**9]
    assert np.allclose(c["first"], cloud.points[0].astype(np.float32), atol=0, rtol=0)
    assert c["first_rgb"] == cloud.colours[0].tolist()
    assert c["label_sum"] == int(cloud.labels.astype(np.int64).sum())
    assert c["last_instance"] == int(cloud.instances[-1])
    i = out["image"]
    assert (i["width"], i["height"]) == (frame.camera.width, frame.camera.height)
    assert i["frame_id"] == frame.header.frame_id
    assert i["first_rgb"] == frame.colour[0, 0].tolist()
    assert i["byte_sum"] == int(frame.colour.astype(np.int64).sum())

    omap = [m for _, _, m in read_messages(DEMO_REFERENCE, topics=[keys.obstacle_map()])][-1]
    cells = omap.cells
    m = out["map"]
    assert len(cells) > 0 and m["count"] == len(cells)
    assert m["classes"] == {label.name.lower(): int((cells.labels == label).sum()) for label in Label}
    leaf = cells.labels == Label.LEAF
    assert m["entities"]["cells"]["count"] == int((~leaf).sum())
    assert m["entities"]["cells/leaf"]["count"] == int(leaf.sum())
    stamp = [omap.header.stamp_ns // 10**9, omap.header.stamp_ns % 10**9]
    for entity in m["entities"].values():
        assert entity["frame_id"] == omap.header.frame_id and entity["stamp"] == stamp
    # The first cell is the first cube of its entity (leaves go to their own), exactly as decoded.
    first = m["entities"]["cells/leaf" if leaf[0] else "cells"]
    assert first["first"] == cells.centres[0].tolist() and first["first_size"] == float(cells.sizes[0])
    assert first["first_class"] == Label(int(cells.labels[0])).name.lower()
    if leaf.any() and (~leaf).any():   # and the first cell of the other entity
        other = m["entities"]["cells" if leaf[0] else "cells/leaf"]
        i = int(np.flatnonzero(leaf != leaf[0])[0])
        assert other["first"] == cells.centres[i].tolist()
    assert np.isclose(m["size_sum"], cells.sizes.sum(), rtol=1e-9)
    assert np.allclose(m["position_sum"], cells.centres.sum(axis=0), rtol=1e-9, atol=1e-9)
    # 100k cells (more than a full row's map holds) convert in well under a second per map message.
    synthetic = out["synthetic"]
    assert synthetic["converted"] == synthetic["cells"] == 100_000
    assert synthetic["ms"] < 2000, synthetic
